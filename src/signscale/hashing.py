"""Content hashes of files (the one place that reads a file to hash it)."""

from __future__ import annotations

import hashlib
import os
import threading


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_STAMPED: dict[str, tuple[tuple, str]] = {}  # real path → (stat stamp, digest)
_STAMPED_LOCK = threading.Lock()


def _stat_stamp(st: os.stat_result) -> tuple:
    # ctime too: a rewrite changes it even when the size stays and the mtime is set back
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def sha256_file_stamped(path: str | os.PathLike) -> str:
    """:func:`sha256_file`, remembered per process while the file's stat stamp (device, inode,
    size, modification and change times) stays the same — what a long-lived process (``serve``,
    a benchmark's warm builds) re-hashes each run otherwise: the detector and catalog files,
    ≈ 31 MB, 25–30 ms per build. The stamp is taken before reading, so a file changed while it
    is read is hashed afresh next time."""
    real = os.path.realpath(path)
    stamp = _stat_stamp(os.stat(real))
    with _STAMPED_LOCK:
        hit = _STAMPED.get(real)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    digest = sha256_file(real)
    with _STAMPED_LOCK:
        _STAMPED[real] = (stamp, digest)
    return digest
