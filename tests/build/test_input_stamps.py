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

from signscale import hashing, schema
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
    monkeypatch.setattr(hashing, "RACY_S", 0.0)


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
    later = time.time() + 2 * hashing.RACY_S + 1  # the clock of a plan made some seconds on
    monkeypatch.setattr(br, "_now", lambda: later)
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


@pytest.mark.parametrize("damage", ["garbage", "wrong_columns", "truncated_footer", "flipped_bytes", "bad_hash"])
def test_a_damaged_stamps_file_costs_a_rehash_never_a_wrong_key(folder, tmp_path, reads, not_racy, damage):
    run = RunDir(tmp_path / "out")
    first = br.plan_build(str(folder), run)
    data = run.input_stamps.read_bytes()
    if damage == "garbage":
        run.input_stamps.write_bytes(b"PAR1 not parquet at all")
    elif damage == "wrong_columns":
        pq.write_table(pa.table({"image": ["im0.jpg"]}), run.input_stamps)
    elif damage == "truncated_footer":
        run.input_stamps.write_bytes(data[:-7])
    elif damage == "flipped_bytes":  # the column names and values in the footer, garbled
        run.input_stamps.write_bytes(data[:-300] + bytes(b ^ 0xA5 for b in data[-300:-8]) + data[-8:])
    else:  # a row claiming another hash for an input, one that is not a sha256
        t = pq.read_table(run.input_stamps)
        i = t.schema.get_field_index("input_sha256")
        shas = ["NOT-A-HASH" if rel == "im0.jpg" else s
                for rel, s in zip(t.column("image").to_pylist(), t.column(i).to_pylist())]
        pq.write_table(t.set_column(i, "input_sha256", pa.array(shas)), run.input_stamps)
    reads.clear()
    if damage == "bad_hash":
        second = br.plan_build(str(folder), run)
        assert reads == ["im0.jpg"]
    else:
        with pytest.warns(UserWarning, match="every input is hashed again"):
            second = br.plan_build(str(folder), run)
        assert len(reads) == 6
    assert _keys(second) == _keys(first)
    assert schema.read_table(run.input_stamps, "input_stamps").num_rows == 6  # written anew, whole
    reads.clear()
    assert br.plan_build(str(folder), run).hashed == 0


def test_another_image_root_into_the_same_folder_reuses_nothing(folder, tmp_path, reads, not_racy):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(folder, other)  # the same paths and bytes, other files
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    reads.clear()
    assert br.plan_build(str(other), run).hashed == 6 and len(reads) == 6
    reads.clear()
    assert br.plan_build(str(other), run).hashed == 0
    assert set(pq.read_table(run.input_stamps).column("image_root").to_pylist()) == {str(other.resolve())}


def test_a_link_pointed_at_another_file_is_read_again(tmp_path, reads, not_racy):
    d = tmp_path / "imgs"
    d.mkdir()
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"A" * 64)
    b.write_bytes(b"B" * 64)
    os.utime(b, ns=(a.stat().st_atime_ns, a.stat().st_mtime_ns))
    (d / "im.jpg").symlink_to(a)
    run = RunDir(tmp_path / "out")
    br.plan_build(str(d), run)
    (d / "im.jpg").unlink()
    (d / "im.jpg").symlink_to(b)
    reads.clear()
    plan = br.plan_build(str(d), run)
    assert reads == ["im.jpg"] and plan.items[0].sha256 == hashlib.sha256(b"B" * 64).hexdigest()


def test_the_plan_keeps_no_stamps_once_they_are_recorded(folder, tmp_path, not_racy):
    plan = br.plan_build(str(folder), RunDir(tmp_path / "out"))
    assert all(it.stamp is None for it in plan.items) and plan.hashed == 6


def test_a_killed_stamps_write_leaves_no_temporary_behind(folder, tmp_path, not_racy):
    run = RunDir(tmp_path / "out")
    br.plan_build(str(folder), run)
    stale = run.root / f".{run.input_stamps.name}.999999999.abc.tmp"
    stale.write_bytes(b"partial")
    br.plan_build(str(folder), run)
    assert not stale.exists()


def test_store_stamps_from_fsspec_listings():
    t = dt.datetime(2026, 5, 1, 12, 0, tzinfo=dt.timezone.utc)
    # a content version: trusted without a time; the times join it
    stamp, modified = inputs.store_stamp({"size": 10, "ETag": '"abc"', "LastModified": t})
    assert modified is None and 'ETag="abc"' in stamp and "size=10" in stamp and repr(t.timestamp()) in stamp
    assert inputs.store_stamp({"size": 10, "ETag": '"abd"', "LastModified": t})[0] != stamp
    assert inputs.store_stamp({"size": 10, "md5Hash": "x", "updated": "2026-05-01T12:00:00Z"})[0] == \
        f"store:size=10:md5Hash=x:updated={t.timestamp()!r}"
    assert inputs.store_stamp({"size": 10, "generation": 7, "updated": "not a time"})[0] == "store:size=10:generation=7"
    # times alone do not tell a rewrite in place, the size alone neither: never stamped
    assert inputs.store_stamp({"size": 10, "created": 1.5, "mtime": t}) == (None, None)
    assert inputs.store_stamp({"size": 10, "type": "file"}) == (None, None)
    assert inputs.store_stamp({"ETag": "x"}) == (None, None)  # no size


def test_epoch_reads_numbers_datetimes_and_iso_strings():
    t = dt.datetime(2026, 5, 1, 12, 0, tzinfo=dt.timezone.utc)
    assert inputs._epoch(1.5) == 1.5 and inputs._epoch(t) == t.timestamp()
    assert inputs._epoch(dt.datetime(2026, 5, 1, 12)) == t.timestamp()  # naive: UTC
    assert inputs._epoch("2026-05-01T12:00:00Z") == t.timestamp()
    assert inputs._epoch("soon") is None and inputs._epoch(True) is None


@pytest.fixture
def tagged_memory():
    """``taggedmem://``: the memory filesystem with an ETag (the md5 of the bytes) in its listings."""
    import fsspec
    from fsspec.implementations.memory import MemoryFileSystem

    class TaggedMemoryFileSystem(MemoryFileSystem):
        protocol = ("taggedmem",)

        @classmethod
        def _strip_protocol(cls, path):
            path = str(path)
            return MemoryFileSystem._strip_protocol(path[len("taggedmem://"):] if path.startswith("taggedmem://")
                                                    else path)

        def find(self, path, maxdepth=None, withdirs=False, detail=False, **kw):
            out = super().find(path, maxdepth=maxdepth, withdirs=withdirs, detail=detail, **kw)
            if detail:
                out = {p: {**info, "ETag": hashlib.md5(self.cat_file(p)).hexdigest()} if info.get("type") == "file"
                       else info for p, info in out.items()}
            return out

    fsspec.register_implementation("taggedmem", TaggedMemoryFileSystem, clobber=True)
    fs = fsspec.filesystem("taggedmem")
    yield fs
    if fs.exists("/stamps-in"):
        fs.rm("/stamps-in", recursive=True)


def test_store_inputs_with_a_version_are_stamped_and_reused(tmp_path, reads, tagged_memory):
    fs = tagged_memory
    for i in range(3):
        fs.pipe(f"/stamps-in/im{i}.jpg", bytes([i]) * 50)
    run = RunDir(tmp_path / "out")
    first = br.plan_build("taggedmem://stamps-in", run)
    assert first.hashed == 3 and pq.read_table(run.input_stamps).num_rows == 3
    reads.clear()
    assert br.plan_build("taggedmem://stamps-in", run).hashed == 0 and reads == []
    with fs.open("/stamps-in/im1.jpg", "r+b") as fh:  # rewritten in place: the same size, a new ETag
        fh.write(b"Q" * 50)
    reads.clear()
    plan = br.plan_build("taggedmem://stamps-in", run)
    assert reads == ["im1.jpg"]
    assert _keys(plan)["im1.jpg"][1] == hashlib.sha256(b"Q" * 50).hexdigest()


def test_store_inputs_without_a_version_are_hashed_every_time(tmp_path, reads):
    import fsspec

    fs = fsspec.filesystem("memory")
    for i in range(3):
        fs.pipe(f"/stamps-plain/im{i}.jpg", bytes([i]) * 50)
    try:
        run = RunDir(tmp_path / "out")
        br.plan_build("memory://stamps-plain", run)
        with fs.open("/stamps-plain/im1.jpg", "r+b") as fh:  # in place: "created" stays as it was
            fh.write(b"Q" * 50)
        reads.clear()
        plan = br.plan_build("memory://stamps-plain", run)
        assert sorted(reads) == ["im0.jpg", "im1.jpg", "im2.jpg"] and plan.stamp_reused == 0
        assert _keys(plan)["im1.jpg"][1] == hashlib.sha256(b"Q" * 50).hexdigest()
    finally:
        fs.rm("/stamps-plain", recursive=True)


def test_an_image_root_whose_name_is_not_utf8_is_stamped_and_reused(tmp_path, reads, not_racy):
    root = os.fsencode(tmp_path) + b"/caf\xe9"  # a folder name in Latin-1, as an old share has them
    os.mkdir(root)
    for i in range(3):
        with open(root + b"/im%d.jpg" % i, "wb") as fh:
            fh.write(bytes([i]) * 50)
    run = RunDir(tmp_path / "out")
    first = br.plan_build(os.fsdecode(root), run)
    assert first.hashed == 3 and run.input_stamps.exists()
    reads.clear()
    again = br.plan_build(os.fsdecode(root), run)
    assert reads == [] and again.stamp_reused == 3 and _keys(again) == _keys(first)


def test_listing_names_a_broken_link_and_leaves_permissions_to_the_read(tmp_path):
    from signscale.build.inputs import list_images

    d = tmp_path / "im"
    d.mkdir()
    (d / "gone.jpg").symlink_to(tmp_path / "nowhere.jpg")
    (d / "loop.jpg").symlink_to(d / "loop.jpg")
    locked = d / "locked.jpg"
    locked.write_bytes(b"jpeg")
    locked.chmod(0o000)
    try:
        got = {it.rel: it for it in list_images(str(d))}
    finally:
        locked.chmod(0o644)
    assert got["gone.jpg"].problem == "cannot access: broken symbolic link (its target does not exist)"
    assert got["loop.jpg"].problem.startswith("cannot access: Too many levels of symbolic links")
    # listed as any file (stamped): whether it can be read is the plan's read to say
    assert got["locked.jpg"].problem is None and got["locked.jpg"].stamp is not None
