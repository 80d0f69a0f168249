"""Per-process file digests remembered by stat stamp: hits, rewrites, the racy-stamp rule."""

from __future__ import annotations

import builtins
import hashlib
import os

import pytest

from signscale import hashing


@pytest.fixture
def reads(monkeypatch):
    """Count the files :mod:`signscale.hashing` opens (a cache hit opens none)."""
    n = []

    def counting_open(*a, **kw):
        n.append(a[0])
        return builtins.open(*a, **kw)

    monkeypatch.setattr(hashing, "open", counting_open, raising=False)
    monkeypatch.setattr(hashing, "_STAMPED", {})
    return n


def test_a_settled_file_is_hashed_once_and_a_same_size_rewrite_is_seen(tmp_path, reads, monkeypatch):
    monkeypatch.setattr(hashing, "RACY_S", -1e9)  # every stamp counts as settled
    f = tmp_path / "scene.onnx"
    f.write_bytes(b"model-a" * 1000)
    first = hashing.sha256_file_stamped(f)
    assert first == hashlib.sha256(f.read_bytes()).hexdigest() and len(reads) == 1
    assert hashing.sha256_file_stamped(f) == first and len(reads) == 1  # remembered
    st = f.stat()
    f.write_bytes(b"model-b" * 1000)  # same size, modification time set back
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    second = hashing.sha256_file_stamped(f)
    assert len(reads) == 2 and second == hashlib.sha256(b"model-b" * 1000).hexdigest() != first


def test_a_recently_changed_file_is_not_remembered(tmp_path, reads):
    f = tmp_path / "design.parquet"
    f.write_bytes(b"catalog")  # its change time is now: within RACY_S
    assert hashing.sha256_file_stamped(f) == hashing.sha256_file_stamped(f)
    assert len(reads) == 2 and not hashing._STAMPED


def test_a_file_that_changes_while_it_is_read_is_not_remembered(tmp_path, reads, monkeypatch):
    monkeypatch.setattr(hashing, "RACY_S", -1e9)
    f = tmp_path / "board.onnx"
    f.write_bytes(b"x" * (3 << 20))
    real_fstat, calls = os.fstat, []

    def fstat_after_a_write(fd):
        calls.append(fd)
        if len(calls) == 2:  # the second fstat, after the read: a writer came in between
            with builtins.open(f, "ab") as fh:
                fh.write(b"y")
        return real_fstat(fd)

    monkeypatch.setattr(hashing.os, "fstat", fstat_after_a_write)
    hashing.sha256_file_stamped(f)
    assert not hashing._STAMPED
