"""Listing and reading the input images of a build, from a local folder or an fsspec URL.

Every candidate is an :class:`InputItem`; things that look like images but cannot be read
(a directory named ``x.jpg``, a symlink loop, a dangling link) are still listed, with a
``problem``, so that they become rows of ``failures.parquet`` instead of disappearing.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..hashing import sha256_stream, stat_stamp

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".gif")
#: what follows the printable form of a file name that is not UTF-8 in the tables
NOT_UTF8 = "(name not UTF-8)"


@dataclass(frozen=True)
class InputItem:
    rel: str  # path relative to the image root, POSIX separators
    url: str  # absolute local path or fsspec URL
    problem: str | None = None  # why it cannot be read, found while listing
    #: what the listing saw of the file (:func:`local_stamp`, :func:`store_stamp`): the same
    #: stamp on a later listing means the same bytes, so their hash can be reused; None: unknown
    stamp: str | None = None
    #: when the file last changed as far as the stamp tells (epoch seconds), None when the
    #: stamp holds a content version (an ETag) and no time is needed to trust it
    modified: float | None = None


#: URL schemes that name this machine's own files: read as plain paths (fsspec's ``local://``
#: is its ``file://``; ``file://localhost/x`` is ``/x``, RFC 8089)
LOCAL_SCHEMES = ("file://", "local://")


def is_url(path: str) -> bool:
    return "://" in str(path) and not str(path).startswith(LOCAL_SCHEMES)


#: fsspec protocols whose files exist only inside the process that wrote them.
PROCESS_LOCAL_PROTOCOLS = ("memory",)


def process_local(path: str) -> bool:
    """True for a URL on a filesystem other processes cannot see (fsspec ``memory://``)."""
    return is_url(path) and str(path).split("://", 1)[0].lower() in PROCESS_LOCAL_PROTOCOLS


def _strip_file_scheme(path: str) -> str:
    s = str(path)
    for scheme in LOCAL_SCHEMES:
        if s.startswith(scheme):
            rest = s[len(scheme):]
            return rest[len("localhost"):] if rest.startswith("localhost/") else rest
    return s


def local_path(path: str) -> Path:
    """A local path or ``file://`` URL as a Path (for paths where :func:`is_url` is false)."""
    return Path(_strip_file_scheme(path))


class ImageListingError(OSError):
    """A folder under the image root could not be listed: the build stops before it writes."""


def _listing_failed(exc: OSError) -> None:
    """``os.walk``'s error handler: a folder it cannot list stops the listing. Going on would
    take that folder's images for removed, and drop their rows and GLBs."""
    name = printable_path(os.fsdecode(exc.filename)) if exc.filename is not None else "a folder"
    raise ImageListingError(exc.errno, f"cannot list {name}: {exc.strerror or exc}; nothing was changed "
                            "(its images would otherwise count as removed)") from exc


def _list_local(root: Path) -> Iterator[InputItem]:
    for dirpath, dirnames, filenames in os.walk(root, onerror=_listing_failed, followlinks=False):
        dirnames.sort()
        base = Path(dirpath)
        names = sorted(filenames + [d for d in dirnames if d.lower().endswith(IMAGE_EXTENSIONS)])
        for name in names:
            if not name.lower().endswith(IMAGE_EXTENSIONS) or name.startswith("."):
                continue
            full = base / name
            rel = full.relative_to(root).as_posix()
            problem, stamp, modified = None, None, None
            try:
                rel.encode("utf-8")
            except UnicodeEncodeError:  # bytes the file system gave that are not UTF-8
                # written with \xNN for those bytes, and marked: a name ending so is never listed
                # (it has no image extension), so no file's rows share it (a file literally named
                # "caf\xe9.jpg" beside the Latin-1 "café.jpg")
                rel = f"{printable_path(rel)} {NOT_UTF8}"
                yield InputItem(rel, str(full), "file name is not valid UTF-8 (rename the file)")
                continue
            try:
                st = full.stat()  # one stat, following links: ELOOP / ENOENT for broken ones
                if stat.S_ISDIR(st.st_mode):
                    problem = "is a directory, not an image file"
                elif not stat.S_ISREG(st.st_mode):
                    problem = "not a regular file"
                else:  # whether it can be read is the read's to say (the plan's, which keeps the
                    # input's earlier results when it fails: a permission taken away for a while)
                    stamp, modified = local_stamp(st)
            except OSError as exc:
                if exc.errno == errno.ENOENT and full.is_symlink():
                    problem = "cannot access: broken symbolic link (its target does not exist)"
                else:
                    problem = f"cannot access: {exc.strerror or exc}"
            yield InputItem(rel, str(full), problem, stamp, modified)


def printable_path(rel: str) -> str:
    """``rel`` with the bytes of its name that are not UTF-8 (decoded by Python as surrogates)
    written as ``\\xNN``: a name that tables, keys and messages can hold."""
    return rel.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def local_stamp(st: os.stat_result) -> tuple[str, float]:
    """(stamp, modified) of a local file from its stat: its :func:`~signscale.hashing.stat_stamp`
    (device, inode, size, modification and change times in ns). Rewriting a file changes its change time, which no tool can set
    back (``touch -d``, ``cp -p`` and ``rsync -t`` set the modification time only), and
    replacing it by a rename changes its inode; ``modified`` is the change time (a
    modification time copied from elsewhere may lie in the future)."""
    stamp = "file:" + ":".join(map(str, stat_stamp(st)))
    return stamp, st.st_ctime_ns / 1e9


#: fields of an fsspec listing that change whenever an object's bytes change: content versions
#: (S3 / GCS / Azure ETags, GCS hashes and generations, version ids). Times alone are not
#: enough: a rewrite in place can keep them (the memory filesystem's ``created``, an SFTP or
#: HDFS ``mtime`` copied with ``rsync -t``), so an object without a version is hashed every time.
STORE_VERSION_FIELDS = ("ETag", "etag", "md5Hash", "crc32c", "generation", "VersionId", "version_id")
#: times that join the version in the stamp (a re-upload of the same bytes changes them too)
STORE_TIME_FIELDS = ("mtime", "LastModified", "last_modified", "updated", "created")


def _epoch(value) -> float | None:
    """A listing's time field as epoch seconds (a number, a datetime or an ISO 8601 string)."""
    import datetime as dt

    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            value = dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
        except ValueError:
            return None
    if isinstance(value, dt.datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=dt.timezone.utc)
        return value.timestamp()
    return None


def store_stamp(info: dict) -> tuple[str | None, float | None]:
    """(stamp, modified) of an object from its fsspec listing entry: its size, every content
    version (:data:`STORE_VERSION_FIELDS`) and time (:data:`STORE_TIME_FIELDS`) present;
    ``modified`` None, as the version changes with every rewrite. Without a version (or a
    size) the stamp is None, and the object is hashed on every build."""
    versions = [f"{k}={info[k]}" for k in STORE_VERSION_FIELDS if info.get(k) not in (None, "")]
    if info.get("size") is None or not versions:
        return None, None
    times = {k: _epoch(info.get(k)) for k in STORE_TIME_FIELDS if info.get(k) is not None}
    parts = [f"size={info['size']}", *versions, *(f"{k}={v!r}" for k, v in sorted(times.items()) if v is not None)]
    return "store:" + ":".join(parts), None


def root_id(root: str) -> str:
    """The image root as the input stamps record it: a local folder resolved (bytes of its
    name that are not UTF-8 as ``\\xNN``: :func:`printable_path`), a URL as given (without a
    trailing slash)."""
    if is_url(root):
        return str(root).rstrip("/")
    return printable_path(str(local_path(root).resolve()))


def check_image_root(root: str) -> None:
    """Raise ``FileNotFoundError`` unless ``root`` (a local path or an fsspec URL) is a folder:
    what a build checks before it creates its output folder (the listing checks it again)."""
    if not is_url(root):
        local = Path(_strip_file_scheme(root))
        if not local.is_dir():
            raise FileNotFoundError(f"image folder not found or not a folder: {local}")
        return
    import fsspec

    fs, base = fsspec.core.url_to_fs(root)
    if not fs.isdir(base):
        raise FileNotFoundError(f"image folder not found: {root}")


def list_images(root: str) -> Iterator[InputItem]:
    """All image candidates under ``root`` (recursively), sorted by relative path."""
    check_image_root(root)
    if not is_url(root):
        yield from _list_local(Path(_strip_file_scheme(root)))
        return
    import fsspec

    fs, base = fsspec.core.url_to_fs(root)
    proto = fs.protocol[0] if isinstance(fs.protocol, (tuple, list)) else fs.protocol
    found = fs.find(base, withdirs=True, detail=True)
    base_s = base.rstrip("/")
    for path in sorted(found):
        info = found[path]
        name = path.rsplit("/", 1)[-1]
        if not name.lower().endswith(IMAGE_EXTENSIONS) or name.startswith("."):
            continue
        rel = path[len(base_s):].lstrip("/")
        if info.get("type") == "directory":
            yield InputItem(rel, f"{proto}://{path}", "is a directory, not an image file")
            continue
        stamp, modified = store_stamp(info)
        yield InputItem(rel, f"{proto}://{path}", None, stamp, modified)


def _open(item: InputItem):
    """The input's file for reading in binary (a local path, or an fsspec URL).

    A URL is the listing's ``<protocol>://<path>``, opened on that protocol's filesystem with
    the path as it is: ``fsspec.open`` would parse it again, and an object name holding ``::``
    (legal on S3 and GCS) would be read as a chain of URLs, another object's bytes."""
    if not is_url(item.url):
        return open(item.url, "rb")
    import fsspec

    proto, path = item.url.split("://", 1)
    return fsspec.filesystem(proto).open(path, "rb")


def read_failure(item: InputItem, exc: BaseException) -> str | None:
    """What to record when reading ``item`` raised ``exc`` (that input's problem, the rest goes
    on), or None when ``exc`` is not a read failure and is to be raised: an ``OSError``, and for
    an fsspec URL any ``Exception``, since object-store backends raise their own types (an HTTP
    error of gcsfs, a botocore error) for what is one object's failed request."""
    if isinstance(exc, OSError):
        return str(exc.strerror or exc)
    if is_url(item.url) and isinstance(exc, Exception):
        return f"{type(exc).__name__}: {exc}"
    return None


#: an HTTP status in an object store's error message (the first standalone 1xx–5xx number)
_STATUS = re.compile(r"(?<![\w.])[1-5]\d\d(?![\w.])")


def read_failure_kind(item: InputItem, exc: BaseException) -> str:
    """What of a failed read (:func:`read_failure` not None) identifies its failure, for its
    key. A local file: the ``OSError``'s message (the system's text for its errno). An fsspec
    URL: the error's type, its errno if it has one and the HTTP status its message names, if
    any (``_BackendError 503``, ``OSError [Errno 5] 503``), not the rest of the message, which
    for an object store often changes from one request to the next (request ids, dates): a
    failure that is the same each build must have the same key, or every scheduled build would
    replace its batch and rewrite the tables."""
    if not is_url(item.url):
        return str(exc.strerror or exc) if isinstance(exc, OSError) else str(exc)
    kind = type(exc).__name__
    if isinstance(exc, OSError) and exc.errno is not None:
        kind += f" [Errno {exc.errno}]"
    status = _STATUS.search(str(exc.strerror or exc) if isinstance(exc, OSError) else str(exc))
    return kind + (f" {status.group(0)}" if status else "")


def read_bytes(item: InputItem, limit: int) -> bytes:
    """Read an input's bytes (at most ``limit`` + 1, so oversize files are detected cheaply)."""
    with _open(item) as fh:
        return fh.read(limit + 1)


def sha256_input(item: InputItem, limit: int, chunk: int = 1 << 20) -> str:
    """Hex sha256 of the bytes :func:`read_bytes` would return (at most ``limit`` + 1), read in
    ``chunk``-sized pieces: planning hashes inputs on several threads, and none of them holds
    a whole file (up to 256 MiB) in memory."""
    with _open(item) as fh:
        return sha256_stream(fh, limit + 1, chunk)


def item_key(rel: str, sha: str) -> str:
    """The key of the input at ``rel`` with content sha256 ``sha`` (see :func:`content_key`)."""
    return hashlib.sha256(f"{rel}\0{sha}".encode()).hexdigest()


def content_key(rel: str, data: bytes) -> tuple[str, str]:
    """(content sha256, item key). The key covers path and content: a changed or renamed
    image is a new input; the same bytes at the same path are always the same input."""
    sha = hashlib.sha256(data).hexdigest()
    return sha, item_key(rel, sha)
