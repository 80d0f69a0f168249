"""Inputs that leave the image root, come back, or whose run folder's records are damaged."""

from __future__ import annotations

import json
import os
import shutil

import pyarrow.parquet as pq
import pytest

from signscale.build import run as br
from signscale.build.pipeline import ImageResult
from test_run import _rows, _run, fake_process, images  # noqa: F401 (the fixture)


def _signs(out):
    return pq.read_table(out / "signs.parquet").to_pylist()


def _missing_glbs(out):
    return [s["asset"] for s in _signs(out) if s["asset"] and not (out / s["asset"]).is_file()]


def _records(out):
    return {p.name: json.loads(p.read_text()) for p in (out / ".batches").glob("*.done.json")}


def test_an_input_removed_then_restored_gets_its_glbs_back(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    full = _rows(out, "signs")
    away = tmp_path / "away.jpg"
    shutil.move(images / "sub" / "im01.jpg", away)  # 2 signs; its batch holds other inputs too
    plan, _ = _run(images, out)
    assert plan.removed_inputs == 1 and len(plan.replacements) == 1 and len(plan.retired) == 1
    assert not any(s["image"] == "sub/im01.jpg" for s in _signs(out))
    assert _missing_glbs(out) == []
    # its batch is replaced by one of its other inputs (a record never changes once written)
    records = _records(out)
    assert f"{plan.retired[0]}.done.json" not in records
    rec = records[f"{plan.replacements[0]}.done.json"]
    assert rec["replaces"] == plan.retired[0]
    assert len(rec["keys"]) == len(rec["work"]) == len(rec["images"]) == rec["n"] == 2
    assert "sub/im01.jpg" not in rec["images"]
    assert sorted(p.name for p in (out / ".batches").glob(f"{plan.retired[0]}.*")) == []
    shutil.move(away, images / "sub" / "im01.jpg")  # back, the same bytes
    plan, _ = _run(images, out)
    assert [it.rel for it in plan.pending] == ["sub/im01.jpg"]
    assert _rows(out, "signs") == full
    assert _missing_glbs(out) == []


def test_a_batch_whose_inputs_are_all_removed_is_dropped_with_its_part_files(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out, batch_size=1)
    before = set(_records(out))
    (images / "im00.jpg").unlink()
    plan, _ = _run(images, out, batch_size=1)
    assert plan.removed_inputs == 1 and plan.replacements == [] and len(plan.retired) == 1
    bid = plan.retired[0]
    assert set(_records(out)) == before - {f"{bid}.done.json"}
    assert not list((out / ".batches").glob(f"{bid}.*"))


def test_an_empty_image_root_with_committed_results_changes_nothing(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    signs, assets, records = _rows(out, "signs"), sorted((out / "assets").iterdir()), _records(out)
    empty = tmp_path / "mnt"
    empty.mkdir()  # a mount point whose volume is not mounted
    with pytest.raises(br.EmptyImageRootError, match="--force"):
        _run(empty, out)
    assert _rows(out, "signs") == signs and sorted((out / "assets").iterdir()) == assets
    assert _records(out) == records
    plan, counts = _run(empty, out, force=True)  # on purpose: the run folder emptied
    assert plan.items == [] and counts["signs"] == 0


@pytest.mark.parametrize("damage", [b"", b'{"batch_id": "b-x", "ke', b"\xff\xfe[]", b"[1, 2]",
                                    b'{"batch_id": "WRONG", "keys": []}', b'{"batch_id": "@", "keys": [1]}',
                                    b'{"batch_id": "@", "keys": ["a"], "work": ["a", "b"]}'])
def test_a_damaged_commit_record_is_removed_and_its_batch_redone(images, tmp_path, monkeypatch, damage):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    full = _rows(out, "signs")
    victim = sorted((out / ".batches").glob("*.done.json"))[1]
    bid = victim.name[: -len(".done.json")]
    n_keys = len(json.loads(victim.read_text())["keys"])
    victim.write_bytes(damage.replace(b"@", bid.encode()))
    with pytest.warns(br.DamagedRecordWarning, match="damaged commit record"):
        plan, _ = _run(images, out)
    assert len(plan.pending) == n_keys
    assert _rows(out, "signs") == full and _missing_glbs(out) == []


@pytest.mark.parametrize("damage", [None, b"", b'{"batch_id": "b-x", "ke', b"[1, 2]", b'{"batch_id": "WRONG", "keys": []}'])
def test_read_record_gives_a_record_or_none_and_leaves_the_file(images, tmp_path, monkeypatch, damage):
    # the one reading of a single record (the flow's replacements pushed to a URL, remote.py):
    # parse_record's checks, None for a missing or damaged file, which the next plan removes
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    rec = sorted((out / ".batches").glob("*.done.json"))[0]
    assert br.read_record(rec) == json.loads(rec.read_text())
    if damage is None:
        rec.unlink()
    else:
        rec.write_bytes(damage)
    assert br.read_record(rec) is None
    assert rec.is_file() == (damage is not None)


def test_a_folder_that_cannot_be_listed_stops_the_build_before_it_writes(images, tmp_path, monkeypatch):
    import os

    from signscale.build.inputs import ImageListingError

    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    signs, assets, records = _rows(out, "signs"), sorted((out / "assets").iterdir()), _records(out)
    stamps = (out / ".input_stamps.parquet").read_bytes()
    real = os.scandir

    def scandir(path="."):
        if os.fspath(path).endswith("sub"):  # as a folder without read permission, or an NFS EIO
            raise PermissionError(13, "Permission denied", os.fspath(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    with pytest.raises(ImageListingError, match=r"cannot list .*sub: Permission denied; nothing was changed"):
        _run(images, out)
    monkeypatch.setattr(os, "scandir", real)
    assert _rows(out, "signs") == signs and sorted((out / "assets").iterdir()) == assets
    assert _records(out) == records and (out / ".input_stamps.parquet").read_bytes() == stamps


def test_a_commit_record_is_written_after_its_folders_are_synced(images, tmp_path, monkeypatch):
    """A power loss must not leave a record whose part files' or GLBs' renames were lost: both
    folders are fsynced after those renames, before the record is written."""
    from signscale import schema

    monkeypatch.setattr(br, "process_image", fake_process)
    events: list[str] = []
    real_dir, real_json = schema.fsync_dir, schema.atomic_write_json

    def fsync_dir(path):
        events.append(f"fsync {os.path.basename(path)}")
        return real_dir(path)

    def atomic_write_json(path, obj):
        if str(path).endswith(".done.json"):
            events.append("record")
        return real_json(path, obj)

    monkeypatch.setattr(schema, "fsync_dir", fsync_dir)
    monkeypatch.setattr(schema, "atomic_write_json", atomic_write_json)
    _run(images, tmp_path / "o", batch_size=20)  # one batch, with GLBs
    i = events.index("record")
    assert {"fsync .batches", "fsync assets"} <= set(events[:i])


def test_an_input_unreadable_for_a_while_keeps_its_rows_and_glbs(images, tmp_path, monkeypatch):
    """A read that fails (an expired credential, a store outage, a permission) is no removal:
    the input's earlier rows and GLBs stay beside its failure row, and once it reads again
    nothing is redone."""
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    full, glbs = _rows(out, "signs"), sorted(p.name for p in (out / "assets").iterdir())
    real = br.sha256_input

    def outage(item, limit):
        if item.rel != "im00.jpg":  # the first image still reads: not every read fails
            raise PermissionError(13, "Permission denied")
        return real(item, limit)

    monkeypatch.setattr(br, "sha256_input", outage)
    plan, _ = _run(images, out)
    n_read = sum(not it.problem for it in plan.items)
    assert n_read == 1 and plan.removed_inputs == 0 and len({i for _, i in plan.kept}) == 11  # with bad.jpg
    assert _rows(out, "signs") == full and sorted(p.name for p in (out / "assets").iterdir()) == glbs
    fails = pq.read_table(out / "failures.parquet").to_pylist()
    assert sum("Permission denied" in f["message"] for f in fails) == 11
    monkeypatch.setattr(br, "sha256_input", real)
    plan, _ = _run(images, out)
    assert plan.pending == [] and plan.kept == [] and plan.removed_inputs == 11  # the failures' keys
    assert _rows(out, "signs") == full and not any("Permission denied" in f["message"]
                                                  for f in pq.read_table(out / "failures.parquet").to_pylist())


def _file_permissions_apply(monkeypatch) -> None:
    """Make a file without read permission unreadable for this test's process as it is for any
    user but root (the tests run as root on some machines, where the kernel lets it read
    anything): ``os.access`` and the inputs' reads see the mode bits, the read raising the
    kernel's ``PermissionError``."""
    if os.geteuid() != 0:
        return
    from signscale.build import inputs

    def readable(path) -> bool:
        return bool(os.stat(path).st_mode & 0o444)

    real_open, real_access = inputs._open, os.access

    def checked_open(item):
        if not inputs.is_url(item.url) and not readable(item.url):
            raise PermissionError(13, "Permission denied", item.url)
        return real_open(item)

    monkeypatch.setattr(inputs, "_open", checked_open)
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: (readable(path) if mode == os.R_OK
                                                              else real_access(path, mode, **kw)))


def test_a_file_whose_read_permission_is_taken_away_keeps_its_rows_and_glbs(images, tmp_path, monkeypatch):
    """chmod 000 and back (a backup's lock, a mistaken chmod): the listing does not decide that
    the file cannot be read, the plan's read does, so its earlier results are kept beside its
    failure row (before session 26 the listing's own access check made it a new input with a
    problem, and its rows and GLBs were dropped)."""
    monkeypatch.setattr(br, "process_image", fake_process)
    _file_permissions_apply(monkeypatch)
    out = tmp_path / "o"
    _run(images, out)
    full, glbs = _rows(out, "signs"), sorted(p.name for p in (out / "assets").iterdir())
    rel = sorted(dict(r)["image"] for r in full)[0]  # an input with sign rows (and GLBs)
    victim = images / rel
    victim.chmod(0o000)
    try:
        plan, _ = _run(images, out)
        assert plan.removed_inputs == 0 and len(plan.kept) >= 1
        assert _rows(out, "signs") == full and sorted(p.name for p in (out / "assets").iterdir()) == glbs
        fails = [f for f in pq.read_table(out / "failures.parquet").to_pylist() if f["image"] == rel]
        assert len(fails) == 1 and "Permission denied" in fails[0]["message"], fails
    finally:
        victim.chmod(0o644)
    plan, _ = _run(images, out)  # readable again: the same bytes, nothing to redo
    assert plan.pending == [] and _rows(out, "signs") == full
    assert not any(f["image"] == rel for f in pq.read_table(out / "failures.parquet").to_pylist())


def test_force_with_a_folder_that_cannot_be_listed_changes_nothing(images, tmp_path, monkeypatch):
    from signscale.build.inputs import ImageListingError

    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    signs, assets, records = _rows(out, "signs"), sorted((out / "assets").iterdir()), _records(out)
    real = os.scandir

    def scandir(path="."):
        if os.fspath(path).endswith("sub"):
            raise PermissionError(13, "Permission denied", os.fspath(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    with pytest.raises(ImageListingError):
        _run(images, out, force=True)
    monkeypatch.setattr(os, "scandir", real)
    assert _rows(out, "signs") == signs and sorted((out / "assets").iterdir()) == assets
    assert _records(out) == records


def test_an_input_unreadable_builds_running_keeps_one_failure_row(images, tmp_path, monkeypatch):
    """What is kept of an unreadable input is what was made from its bytes, not the failure
    rows of earlier failed reads: three outages with three messages leave one failure row."""
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    real, why = br.sha256_input, {"m": "Permission denied"}

    def outage(item, limit):
        if item.rel == "im02.jpg":
            raise OSError(5, why["m"])
        return real(item, limit)

    monkeypatch.setattr(br, "sha256_input", outage)
    for why["m"] in ("Permission denied", "Input/output error", "Stale file handle"):
        _run(images, out)
    fails = [f["message"] for f in pq.read_table(out / "failures.parquet").to_pylist() if f["image"] == "im02.jpg"]
    assert len(fails) == 1 and "Stale file handle" in fails[0]


@pytest.mark.parametrize("batch_size", [1, 3])
def test_new_settings_while_an_input_is_unreadable_keep_its_rows(images, tmp_path, monkeypatch, batch_size):
    """A model promotion retires the batches of the inputs it redoes; an unreadable input in one
    of them keeps its earlier rows and GLBs (its batch is replaced by one of its kept results),
    whatever the batches' make-up."""
    from signscale.build.cameras import CameraTable
    from signscale.build.pipeline import BuildContext
    from signscale.workspace import RunDir

    def build(settings):
        run = RunDir(tmp_path / "o")
        ctx = BuildContext(run=run, models_dir=run.root, cameras=CameraTable())
        with br.BuildLock(run):
            plan = br.plan_build(str(images), run, work=lambda it: br.work_key(it.key, settings, ""))
            for batch in plan.batches(batch_size):
                br.commit_batch(run, br.process_batch(batch, ctx))
            br.finish_tables(run, plan)
            br.prune_assets(run)
        return plan

    monkeypatch.setattr(br, "process_image", fake_process)
    build("model 1")
    out = tmp_path / "o"
    before = [s for s in _signs(out) if s["image"] == "sub/im01.jpg"]
    real = br.sha256_input
    monkeypatch.setattr(br, "sha256_input", lambda item, limit: (_ for _ in ()).throw(
        PermissionError(13, "Permission denied")) if item.rel == "sub/im01.jpg" else real(item, limit))
    plan = build("model 2")
    assert len(plan.changed) == 12 and len({i for _, i in plan.kept}) == 1
    after = [s for s in _signs(out) if s["image"] == "sub/im01.jpg"]
    assert after == before and len(after) == 2 and all((out / s["asset"]).is_file() for s in after)


def test_an_input_its_worker_could_not_read_is_retried_by_the_next_build(images, tmp_path, monkeypatch):
    """The plan read (or stamped) the input, the worker's read failed (a 503 on an object
    store): its failure row is not its result for good; the next build redoes it, alone."""
    out = tmp_path / "o"
    failing = {"sub/im01.jpg"}

    def worker(item, ctx):
        if item.rel in failing:  # as process_image records a failed read: no sha256
            r = ImageResult(key=item.rel, image=item.rel, sha256=None)
            r.failures.append({"image": item.rel, "stage": "load", "error": "unreadable",
                               "message": f"{item.rel}: Input/output error"})
            return r
        return fake_process(item, ctx)

    monkeypatch.setattr(br, "process_image", worker)
    _run(images, out)
    assert any("Input/output error" in f["message"] for f in pq.read_table(out / "failures.parquet").to_pylist())
    failing.clear()
    plan, _ = _run(images, out)
    assert [it.rel for it in plan.pending] == ["sub/im01.jpg"]
    assert sum(s["image"] == "sub/im01.jpg" for s in _signs(out)) == 2
    assert not any("Input/output error" in f["message"] for f in pq.read_table(out / "failures.parquet").to_pylist())
    plan, _ = _run(images, out)
    assert plan.pending == []
