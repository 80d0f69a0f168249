"""A URL ``--out`` gets the top-level outputs uploaded only when they are not already there."""

from __future__ import annotations

import os

import fsspec
import pytest

from signscale.build.remote import RemoteRun

NAMES = ["signs.parquet", "parts.parquet", "report.json"]


@pytest.fixture
def remote(tmp_path, monkeypatch):
    monkeypatch.setenv("SIGNSCALE_HOME", str(tmp_path / "home"))
    fs = fsspec.filesystem("memory")
    url = f"memory://push-{os.getpid()}-{tmp_path.name}"
    r = RemoteRun(url)
    r.local.root.mkdir(parents=True)
    for name in NAMES:
        (r.local.root / name).write_bytes(name.encode() * 10)
    uploads: list[str] = []
    real = r.push

    def counting(rels):
        uploads.extend(rels)
        return real(rels)

    r.push = counting
    yield r, fs, uploads
    fs.rm(r.base, recursive=True)


def test_outputs_already_uploaded_are_not_uploaded_again(remote):
    r, fs, uploads = remote
    assert r.push_outputs(NAMES + ["signals.xodr.xml"]) == NAMES  # a missing output is left out
    assert [fs.cat_file(f"{r.base}/{n}") for n in NAMES] == [n.encode() * 10 for n in NAMES]
    uploads.clear()
    assert r.push_outputs(NAMES) == [] and uploads == []
    (r.local.root / "report.json").write_bytes(b"a new report")  # rewritten by every build
    assert r.push_outputs(NAMES) == ["report.json"]
    assert fs.cat_file(f"{r.base}/report.json") == b"a new report"


def test_a_replaced_local_output_or_a_missing_or_other_remote_one_is_uploaded(remote):
    r, fs, uploads = remote
    r.push_outputs(NAMES)
    tmp = r.local.root / ".new"
    tmp.write_bytes(b"signs.parquet" * 10)  # the same bytes and size in a new file (a compaction)
    os.replace(tmp, r.local.root / "signs.parquet")
    fs.rm(f"{r.base}/parts.parquet")  # deleted on the URL
    assert r.push_outputs(NAMES) == ["signs.parquet", "parts.parquet"]
    fs.pipe_file(f"{r.base}/report.json", b"short")  # another size on the URL
    assert r.push_outputs(NAMES) == ["report.json"]
    assert fs.cat_file(f"{r.base}/report.json") == b"report.json" * 10
    # another writer's object of the same size (another machine, or the URL under an alias)
    fs.pipe_file(f"{r.base}/signs.parquet", b"X" * len(b"signs.parquet" * 10))
    assert r.push_outputs(NAMES) == ["signs.parquet"]
    assert fs.cat_file(f"{r.base}/signs.parquet") == b"signs.parquet" * 10


def test_an_edit_in_place_with_the_old_modification_time_is_uploaded(remote):
    r, fs, uploads = remote
    r.push_outputs(NAMES)
    f = r.local.root / "parts.parquet"
    st = f.stat()
    f.write_bytes(b"Y" * st.st_size)  # the same size and inode
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert r.push_outputs(NAMES) == ["parts.parquet"]


def test_a_damaged_upload_record_uploads_everything(remote):
    r, fs, uploads = remote
    r.push_outputs(NAMES)
    for text in ("{broken", "[1, 2]", '{"signs.parquet": [1, 2]}'):
        r.local.pushed_outputs.write_text(text)
        assert r.push_outputs(NAMES) == NAMES


def test_a_pull_copies_the_commit_records_after_their_part_files(remote, monkeypatch):
    r, fs, _ = remote
    for name in ("b-1.done.json", "b-1.failures.parquet", "b-1.signs.parquet", "b-2.done.json", "b-2.parts.parquet"):
        fs.pipe_file(f"{r.base}/.batches/{name}", name.encode())
    copied: list[str] = []
    real = r.fs.get_file

    def get_file(src, dst, **kw):
        if len(copied) == 2:
            raise KeyboardInterrupt  # killed half way
        copied.append(src.rsplit("/", 1)[-1])
        return real(src, dst, **kw)

    monkeypatch.setattr(r.fs, "get_file", get_file)
    with pytest.raises(KeyboardInterrupt):
        r.pull()
    assert not list(r.local.batches.glob("*.done.json"))  # no record without its part files
    monkeypatch.setattr(r.fs, "get_file", real)
    assert r.pull() == 3
    assert sorted(p.name for p in r.local.batches.iterdir() if not p.name.startswith(".")) == \
        ["b-1.done.json", "b-1.failures.parquet", "b-1.pushed", "b-1.signs.parquet", "b-2.done.json",
         "b-2.parts.parquet", "b-2.pushed"]  # a pulled record is on the URL: marked as pushed
