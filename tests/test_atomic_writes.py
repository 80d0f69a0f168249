"""Atomic writes leave temporaries named after their writer, and a later run removes those of a
writer that is gone (a process killed between creating its temporary and the rename)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from signscale import schema


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_temporary_names_the_writer_and_is_gone_after_the_write(tmp_path, monkeypatch):
    seen = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (seen.append(os.path.basename(a)), real(a, b)))
    schema.atomic_write_text(tmp_path / "a.json", "{}")
    schema.atomic_copy(tmp_path / "a.json", tmp_path / "b.json")
    assert [n.split(".")[:4] for n in seen] == [["", "a", "json", str(os.getpid())],
                                                 ["", "b", "json", str(os.getpid())]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]
    assert (tmp_path / "b.json").read_text() == "{}"


def test_only_temporaries_of_gone_writers_are_removed(tmp_path):
    dead, live = _dead_pid(), os.getpid()
    files = {
        f".invalid.parquet.{dead}.k2_x9a.tmp": True,      # a killed writer's: removed
        f".scene_001.jpg.{dead}.abc.tmp": True,           # any target name in the folder
        f".invalid.parquet.{live}.zz1.tmp": False,        # a live writer's (this process): kept
        "invalid.parquet": False,                         # the output itself
        f"notes.{dead}.abc.tmp": False,                   # not a hidden temporary of ours
        f".invalid.parquet.{dead}.tmp": False,            # another naming (the build's compaction)
        ".other.tmp": False,
        f".x.{'9' * 40}.abc.tmp": False,                   # no process can have that id: left alone
        ".x.0.abc.tmp": False,
    }
    for name in files:
        (tmp_path / name).write_text("x")
    removed = schema.remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted(n for n, gone in files.items() if gone)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(n for n, gone in files.items() if not gone)


def test_the_sweep_can_be_limited_to_named_targets(tmp_path):
    dead = _dead_pid()
    for name in (f".a.json.{dead}.q.tmp", f".b.json.{dead}.q.tmp"):
        (tmp_path / name).write_text("x")
    assert [p.name for p in schema.remove_stale_temporaries(tmp_path, ["a.json"])] == [f".a.json.{dead}.q.tmp"]
    assert [p.name for p in tmp_path.iterdir()] == [f".b.json.{dead}.q.tmp"]
    assert schema.remove_stale_temporaries(tmp_path / "missing") == []


def test_chunks_are_written_in_order_and_a_failing_source_leaves_the_old_file(tmp_path):
    """:func:`schema.atomic_write_chunks` (the streamed signals file): the chunks in order, and
    when the source of the chunks fails midway the previous file stays and no temporary is left."""
    path = tmp_path / "s.xml"
    schema.atomic_write_chunks(path, iter(["<a>\n", "é1\n", "2\n", "</a>\n"]))
    assert path.read_text(encoding="utf-8") == "<a>\né1\n2\n</a>\n"

    def broken():
        yield "<b>\n"
        raise OSError("the source went away")

    with pytest.raises(OSError, match="went away"):
        schema.atomic_write_chunks(path, broken())
    assert path.read_text(encoding="utf-8") == "<a>\né1\n2\n</a>\n"
    assert [p.name for p in tmp_path.iterdir()] == ["s.xml"]


def _synced(monkeypatch, syncfs):
    """Record what atomic_write_files makes durable, and how: ('syncfs', fd's file) / ('fsync', ...)."""
    calls = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 real_fsync(fd))[1])
    schema._syncfs.cache_clear()
    if syncfs == "missing":
        monkeypatch.setattr(schema, "_syncfs", lambda: None)
    elif syncfs == "failing":
        monkeypatch.setattr(schema, "_syncfs", lambda: (lambda fd: (calls.append(("syncfs", None)), -1)[1]))
    else:
        real = schema._syncfs()
        if real is None:
            pytest.skip("no syncfs on this system")
        monkeypatch.setattr(schema, "_syncfs", lambda: (lambda fd: (calls.append(("syncfs", None)), real(fd))[1]))
    return calls


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
@pytest.mark.parametrize("syncfs", ["available", "missing", "failing"])
def test_many_files_are_written_whole_and_synced_before_any_rename(tmp_path, monkeypatch, syncfs):
    (tmp_path / "old.glb").write_bytes(b"old")
    calls = _synced(monkeypatch, syncfs)
    real = os.replace
    renamed = []
    monkeypatch.setattr(os, "replace", lambda a, b: (renamed.append((len(calls), os.path.basename(b))), real(a, b)))
    items = [(tmp_path / "assets" / f"s{i}.glb", bytes([i]) * 1000) for i in range(5)] + [(tmp_path / "old.glb", b"new")]
    out = schema.atomic_write_files(items)
    assert out == [p for p, _ in items]
    for p, data in items:
        assert p.read_bytes() == data
    assert sorted(p.name for p in (tmp_path / "assets").iterdir()) == [f"s{i}.glb" for i in range(5)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["assets", "old.glb"]  # no temporaries left
    # every sync happened before the first rename: one syncfs for the one filesystem, or an
    # fsync of each temporary (no syncfs, or it failed)
    assert {n for n, _ in renamed} == {len(calls)}
    if syncfs == "available":
        assert calls == [("syncfs", None)]
    else:
        fsynced = [p for kind, p in calls if kind == "fsync"]
        assert len(fsynced) == len(items) and all(os.path.basename(p).endswith(".tmp") for p in fsynced)


def test_a_failing_write_of_many_leaves_no_temporary_and_replaces_nothing(tmp_path, monkeypatch):
    (tmp_path / "old.glb").write_bytes(b"old")
    (tmp_path / "blocker").write_text("a file where a folder would go")

    def items():
        yield tmp_path / "old.glb", b"new"
        yield tmp_path / "blocker" / "x.glb", b"x"  # its folder cannot be made

    with pytest.raises(OSError):
        schema.atomic_write_files(items())
    assert (tmp_path / "old.glb").read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker", "old.glb"]
