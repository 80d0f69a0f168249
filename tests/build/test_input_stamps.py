"""Planning reuses the hash of an input whose stamp (size, times, inode; an object's version)
is unchanged since an earlier build of the same run folder hashed it."""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import time

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from signscale import schema
from signscale.build import inputs
from signscale.build import run as br
from signscale.workspace import RunDir


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "imgs"
    (d / "sub").mkdir(parents=True)
    for i in range(6):
        (d / ("sub" if i % 2 else "") / f"im{i}.jpg").write_bytes(bytes([i]) * (100 + i))
    (d / "dir.jpg").mkdir()  # a listing problem: never stamped
    return d


@pytest.fixture
def reads(monkeypatch):
    """The inputs planning reads (and hashes), by relative path."""
    seen: list[str] = []
    real = br.sha256_input

    def spy(item, limit):
        seen.append(item.rel)
        return real(item, limit)

    monkeypatch.setattr(br, "sha256_input", spy)
    return seen


@pytest.fixture
def not_racy(monkeypatch):
    """Files written by the test a moment ago count as settled (the racy window is 0 s)."""
    monkeypatch.setattr(br, "RACY_SECONDS", 0.0)


def _keys(plan):
    return {it.rel: (it.key, it.sha256, it.problem) for it in plan.items}


def test_a_second_plan_reads_nothing_and_keys_every_input_alike(folder, tmp_path, reads, not_racy):
    run = RunDir(tmp_path / "out")
    first = br.plan_build(str(folder), run)
    assert sorted(reads) == sorted(it.rel for it in first.items if not it.problem) and first.hashed == 6
    assert first.stamp_reused == 0 and run.input_stamps.exists()
    reads.clear()
    second = br.plan_build(str(folder), run)
    assert reads == [] and second.hashed == 0 and second.stamp_reused == 6
    assert _keys(second) == _keys(first)
    for it in second.items:  # the keys are those of the bytes
        if not it.problem:
            data = (folder / it.rel).read_bytes()
            assert it.sha256 == hashlib.sha256(data).hexdigest()
            assert it.key == inputs.item_key(it.rel, it.sha256)


def test_a_rewrite_of_the_same_size_with_the_old_times_put_back_is_read_again(folder, tmp_path, reads, not_racy):
    run = RunDir(tmp_path / "out")
    first = br.plan_build(str(folder), run)
    f = folder / "im2.jpg"
    st = f.stat()
    f.write_bytes(b"Z" * st.st_size)  # same size, other bytes
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))  # modification time as before (ctime moves on)
    assert f.stat().st_mtime_ns == st.st_mtime_ns
    reads.clear()
    second = br.plan_build(str(folder), run)
    assert reads == ["im2.jpg"]
    assert _keys(second)["im2.jpg"][1] == hashlib.sha256(b"Z" * st.st_size).hexdigest()
    assert {k: v for k, v in _keys(second).items() if k != "im2.jpg"} == \
        {k: v for k, v in _keys(first).items() if k != "im2.jpg"}


def test_a_file_replaced_by_a_rename_is_read_again(folder, tmp_path, reads, not_racy):
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    f = folder / "sub" / "im1.jpg"
    st = f.stat()
    tmp = folder / "sub" / ".new"
    tmp.write_bytes(f.read_bytes())  # the same bytes under a new inode
    os.utime(tmp, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(tmp, f)
    reads.clear()
    second = br.plan_build(str(folder), run)
    assert reads == ["sub/im1.jpg"] and second.hashed == 1


def test_a_file_hashed_right_after_it_changed_is_hashed_again_next_time(folder, tmp_path, reads):
    # the default racy window: the test's files changed a moment ago, so none is trusted yet
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    assert pq.read_table(run.input_stamps).num_rows == 0
    reads.clear()
    assert br.plan_build(str(folder), run).hashed == 6 and len(reads) == 6


def test_settled_files_are_stamped_with_the_default_racy_window(folder, tmp_path, reads, monkeypatch):
    run = RunDir(tmp_path / "out")
    later = time.time() + 2 * br.RACY_SECONDS + 1  # the clock of a plan made some seconds on
    monkeypatch.setattr(br.time, "time", lambda: later)
    br.plan_build(str(folder), run)
    reads.clear()
    assert br.plan_build(str(folder), run).stamp_reused == 6 and reads == []


def test_rehash_and_force_read_every_input(folder, tmp_path, reads, not_racy):
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    for kw in ({"rehash": True}, {"force": True}):
        reads.clear()
        assert br.plan_build(str(folder), run, **kw).hashed == 6 and len(reads) == 6


def test_removed_inputs_drop_out_and_new_ones_are_read(folder, tmp_path, reads, not_racy):
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    (folder / "im0.jpg").unlink()
    (folder / "im9.jpg").write_bytes(b"new")
    reads.clear()
    plan = br.plan_build(str(folder), run)
    assert reads == ["im9.jpg"] and plan.stamp_reused == 5
    stamped = set(pq.read_table(run.input_stamps).column("image").to_pylist())
    assert "im0.jpg" not in stamped and "im9.jpg" in stamped and len(stamped) == 6


def test_an_unchanged_listing_does_not_rewrite_the_stamps(folder, tmp_path, not_racy):
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    before = run.input_stamps.stat().st_mtime_ns, run.input_stamps.stat().st_ino
    br.plan_build(str(folder), run)
    assert (run.input_stamps.stat().st_mtime_ns, run.input_stamps.stat().st_ino) == before


@pytest.mark.parametrize("damage", ["garbage", "wrong_columns", "bad_hash"])
def test_a_damaged_stamps_file_costs_a_rehash_never_a_wrong_key(folder, tmp_path, reads, not_racy, damage):
    run = RunDir(tmp_path / "out")
    first = br.plan_build(str(folder), run)
    if damage == "garbage":
        run.input_stamps.write_bytes(b"PAR1 not parquet at all")
    elif damage == "wrong_columns":
        pq.write_table(pa.table({"image": ["im0.jpg"]}), run.input_stamps)
    else:  # a row claiming another hash for an input, one that is not a sha256
        t = pq.read_table(run.input_stamps)
        shas = ["NOT-A-HASH" if rel == "im0.jpg" else s
                for rel, s in zip(t.column("image").to_pylist(), t.column("input_sha256").to_pylist())]
        pq.write_table(t.set_column(2, "input_sha256", pa.array(shas)), run.input_stamps)
    reads.clear()
    if damage == "bad_hash":
        second = br.plan_build(str(folder), run)
        assert reads == ["im0.jpg"]
    else:
        with pytest.warns(UserWarning, match="every input is hashed again"):
            second = br.plan_build(str(folder), run)
        assert len(reads) == 6
    assert _keys(second) == _keys(first)
    schema.read_table(run.input_stamps, "input_stamps")  # rewritten whole
    reads.clear()
    assert br.plan_build(str(folder), run).hashed == 0


def test_a_killed_stamps_write_leaves_no_temporary_behind(folder, tmp_path, not_racy):
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    stale = run.root / f".{run.input_stamps.name}.999999999.abc.tmp"
    stale.write_bytes(b"partial")
    br.plan_build(str(folder), run)
    assert not stale.exists()


def test_store_stamps_from_fsspec_listings():
    t = dt.datetime(2026, 5, 1, 12, 0, tzinfo=dt.timezone.utc)
    # a content version: trusted without a time
    stamp, modified = inputs.store_stamp({"size": 10, "ETag": '"abc"', "LastModified": t})
    assert modified is None and "ETag=\"abc\"" in stamp and "size=10" in stamp
    assert inputs.store_stamp({"size": 10, "ETag": '"abd"', "LastModified": t})[0] != stamp
    # times only: the latest one decides the racy window
    stamp, modified = inputs.store_stamp({"size": 10, "updated": "2026-05-01T12:00:00Z", "mtime": t.timestamp() - 5})
    assert modified == t.timestamp()
    assert inputs.store_stamp({"size": 10, "created": 1.5})[1] == 1.5
    assert inputs.store_stamp({"size": 10, "mtime": dt.datetime(2026, 5, 1, 12)})[1] == t.timestamp()
    # nothing that changes with the bytes: never stamped
    assert inputs.store_stamp({"size": 10, "type": "file"}) == (None, None)
    assert inputs.store_stamp({"size": 10, "updated": "not a time"}) == (None, None)
    assert inputs.store_stamp({"ETag": "x"}) == (None, None)  # no size


def test_memory_filesystem_inputs_are_stamped_and_reused(tmp_path, reads, not_racy):
    import fsspec

    fs = fsspec.filesystem("memory")
    for i in range(3):
        fs.pipe(f"/stamps-in/im{i}.jpg", bytes([i]) * 50)
    try:
        run = RunDir(tmp_path / "out")
        first = br.plan_build("memory://stamps-in", run)
        assert first.hashed == 3 and all(it.stamp.startswith("store:") for it in first.items)
        reads.clear()
        assert br.plan_build("memory://stamps-in", run).hashed == 0 and reads == []
        fs.pipe("/stamps-in/im1.jpg", b"Q" * 50)  # a new object: a new creation time
        reads.clear()
        plan = br.plan_build("memory://stamps-in", run)
        assert reads == ["im1.jpg"]
        assert _keys(plan)["im1.jpg"][1] == hashlib.sha256(b"Q" * 50).hexdigest()
    finally:
        fs.rm("/stamps-in", recursive=True)
