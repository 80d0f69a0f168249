"""Content hashes of files and streams (the one place that reads data to hash it)."""

from __future__ import annotations

import hashlib
import os
import threading
import time
from typing import BinaryIO


def sha256_stream(fh: BinaryIO, limit: int | None = None, chunk: int = 1 << 20) -> str:
    """Hex sha256 of what ``fh`` reads from here to its end, or of its first ``limit`` bytes,
    read in ``chunk``-sized pieces (never the whole file in memory)."""
    h = hashlib.sha256()
    left = limit
    while left is None or left > 0:
        piece = fh.read(chunk if left is None else min(chunk, left))
        if not piece:
            break
        h.update(piece)
        if left is not None:
            left -= len(piece)
    return h.hexdigest()


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    with open(path, "rb") as fh:
        return sha256_stream(fh)


_STAMPED: dict[str, tuple[tuple, str]] = {}  # real path → (stat stamp, digest)
_STAMPED_LOCK = threading.Lock()


def stat_stamp(st: os.stat_result) -> tuple:
    """What tells a changed file from an unchanged one without reading it: device, inode, size,
    modification and change times (ns)."""
    # ctime too: a rewrite changes it even when the size stays and the mtime is set back
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


#: a stamp this recent (seconds) is not trusted: a same-size rewrite within one timestamp
#: tick would leave it unchanged (git's "racy" rule; coarse ticks: FAT 2 s, some NFS 1 s)
RACY_S = 2.0


def sha256_file_stamped(path: str | os.PathLike) -> str:
    """:func:`sha256_file`, remembered per process while the file's stat stamp (device, inode,
    size, modification and change times) stays the same — what a long-lived process (``serve``,
    a benchmark's warm builds) re-hashes each run otherwise: the detector and catalog files,
    ≈ 31 MB, 25–30 ms per build.

    A digest is remembered only when the open file's stamp was the same before and after
    reading it and its times are more than :data:`RACY_S` old, so neither a write during the
    read nor one within the same timestamp tick can leave a stale digest behind. (A network
    filesystem that serves stale attributes for a while can still hide a change made on
    another host for that while.)"""
    real = os.path.realpath(path)
    with _STAMPED_LOCK:
        hit = _STAMPED.get(real)
    if hit is not None and hit[0] == stat_stamp(os.stat(real)):
        return hit[1]
    with open(real, "rb") as fh:
        before = os.fstat(fh.fileno())
        digest = sha256_stream(fh)
        after = os.fstat(fh.fileno())
    settled = time.time() - max(after.st_mtime_ns, after.st_ctime_ns) / 1e9 > RACY_S
    if stat_stamp(before) == stat_stamp(after) and settled:
        with _STAMPED_LOCK:
            _STAMPED[real] = (stat_stamp(after), digest)
    return digest
