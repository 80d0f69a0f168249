"""Batch logic with a fake per-image pipeline: resume, no duplicates, stale inputs, lock."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from signscale.build import run as br
from signscale.build.cameras import CameraFileError, CameraTable
from signscale.detect.onnx import ModelError
from signscale.build.pipeline import BuildContext, ImageResult
from signscale.workspace import RunDir


def fake_process(item, ctx):
    if item.problem:
        r = ImageResult(key=item.rel, image=item.rel, sha256=None)
        r.failures.append({"image": item.rel, "stage": "load", "error": "unreadable", "message": item.problem})
        return r
    data = open(item.url, "rb").read()
    from signscale.build.inputs import content_key

    sha, key = content_key(item.rel, data)
    r = ImageResult(key=key, image=item.rel, sha256=sha)
    if data.startswith(b"BAD"):
        r.failures.append({"image": item.rel, "stage": "load", "error": "not_an_image", "message": "bad",
                           "input_sha256": sha})
        return r
    n = len(data) % 3  # 0..2 signs per image, deterministic
    for k in range(n):
        sid = f"{key[:16]}-{k}"
        r.signs.append({"image": item.rel, "sign_id": sid, "basis": "test", "status": "ok",
                        "asset": f"assets/{sid}.glb"})
        r.parts.append({"sign_id": sid, "part_id": "board", "part": "board", "source": "detected"})
        r.assets[f"assets/{sid}.glb"] = b"glTF" + sid.encode()
    return r


@pytest.fixture
def images(tmp_path):
    d = tmp_path / "imgs"
    (d / "sub").mkdir(parents=True)
    for i in range(11):
        (d / ("sub" if i % 2 else "") / f"im{i:02d}.jpg").write_bytes(b"x" * (i + 1))
    (d / "bad.jpg").write_bytes(b"BAD")
    (d / "notes.txt").write_text("ignored")
    (d / "dir.jpg").mkdir()
    return d


def _run(images, out, batch_size=3, force=False, stop_after=None):
    run = RunDir(out)
    ctx = BuildContext(run=run, models_dir=out, cameras=CameraTable())
    with br.BuildLock(run):
        plan = br.plan_build(str(images), run, force=force)
        for i, batch in enumerate(plan.batches(batch_size)):
            if stop_after is not None and i >= stop_after:
                return None
            br.commit_batch(run, br.process_batch(batch, ctx))
        counts = br.compact(run, plan)
        br.prune_assets(run)
        return plan, counts


def _rows(out, name):
    return sorted(map(lambda r: tuple(sorted(r.items())), pq.read_table(out / f"{name}.parquet").to_pylist()))


def _assert_same_rows(out, clean):
    for name in ("signs", "parts", "failures"):
        assert _rows(out, name) == _rows(clean, name), name


@pytest.fixture
def clean(images, tmp_path, monkeypatch):
    """An uninterrupted run of the fake processing over ``images`` (which stays monkeypatched)."""
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "clean"
    _run(images, out)
    return out


def test_resume_gives_same_rows_as_clean_run(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    clean = tmp_path / "clean"
    _, counts = _run(images, clean)
    assert counts["failures"] == 2  # bad.jpg and the directory named dir.jpg
    killed = tmp_path / "killed"
    assert _run(images, killed, stop_after=2) is None
    # a half-written batch (part file without commit record) must be discarded
    (killed / ".batches" / "b-deadbeef.signs.parquet").write_bytes(b"partial")
    # so must the temporaries of writers killed before their rename (an asset, a table)
    (killed / "assets" / ".0123456789abcdef-0.glb.x1y2z3.tmp").write_bytes(b"glT")
    (killed / ".signs.parquet.4242.tmp").write_bytes(b"PAR")
    (killed / ".report.json.k3j2.tmp").write_bytes(b"{")
    (killed / ".someone-elses.tmp").write_bytes(b"keep")  # not the build's: stays
    plan, _ = _run(images, killed)
    assert len(plan.pending) == len(plan.items) - 6
    _assert_same_rows(killed, clean)
    ids = [r["sign_id"] for r in pq.read_table(killed / "signs.parquet").to_pylist()]
    assert len(ids) == len(set(ids))
    assert sorted(p.name for p in (killed / "assets").iterdir()) == sorted(p.name for p in (clean / "assets").iterdir())
    assert sorted(p.name for p in killed.glob(".*.tmp")) == [".someone-elses.tmp"]


def test_rerun_skips_everything_and_force_redoes(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    first = _rows(out, "signs")
    plan, _ = _run(images, out)
    assert plan.pending == []
    assert _rows(out, "signs") == first
    plan, _ = _run(images, out, force=True)
    assert len(plan.pending) == len(plan.items)
    assert _rows(out, "signs") == first


def test_changed_and_removed_inputs_replace_their_rows(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    (images / "im00.jpg").unlink()
    (images / "im02.jpg").write_bytes(b"y" * 5)  # new content → 2 signs instead of 0
    _run(images, out)
    signs = pq.read_table(out / "signs.parquet").to_pylist()
    assert not any(r["image"] == "im00.jpg" for r in signs)
    assert sum(r["image"] == "im02.jpg" for r in signs) == 2
    assets = {p.name for p in (out / "assets").iterdir()}
    assert assets == {r["asset"].split("/")[1] for r in signs}


def test_second_build_on_same_folder_is_refused(tmp_path):
    run = RunDir(tmp_path / "o")
    with br.BuildLock(run):
        with pytest.raises(br.BuildLockedError, match="another build is writing"):
            with br.BuildLock(run):
                pass
    with br.BuildLock(run):  # released after the first one ended
        pass


def _run_with(images, out, settings, batch_size=3, keep_changed=False, camera_rows=None, stop_after=None):
    """_run with work keys: ``settings`` stands for the build's settings digest, ``camera_rows``
    (image → str) for the camera file's rows."""
    run = RunDir(out)
    ctx = BuildContext(run=run, models_dir=out, cameras=CameraTable())
    rows = camera_rows or {}
    with br.BuildLock(run):
        plan = br.plan_build(str(images), run, keep_changed=keep_changed,
                             work=lambda it: br.work_key(it.key, settings, rows.get(it.rel, "")))
        for i, batch in enumerate(plan.batches(batch_size)):
            if stop_after is not None and i >= stop_after:
                return plan
            br.commit_batch(run, br.process_batch(batch, ctx))
        br.compact(run, plan)
        br.prune_assets(run)
        return plan


def _work_in_manifests(out):
    import json

    return {w for m in (out / ".batches").glob("*.done.json") for w in json.loads(m.read_text())["work"]}


def test_other_settings_redo_what_they_affect_and_retire_the_earlier_batches(images, clean, tmp_path):
    out = tmp_path / "o"
    first = _run_with(images, out, "S1")
    assert len(first.pending) == len(first.items)
    assert _run_with(images, out, "S1").pending == []  # same settings: nothing to do
    s1_work = _work_in_manifests(out)

    second = _run_with(images, out, "S2")  # e.g. another model
    assert {it.rel for it in second.changed} == {it.rel for it in first.pending}
    assert len(second.pending) == len(first.pending)
    assert not (s1_work & _work_in_manifests(out)), "the S1 batches must be retired, not kept beside S2's"
    _assert_same_rows(out, clean)

    kept = _run_with(images, out, "S1", keep_changed=True)  # back to S1, keeping the S2 results
    assert kept.pending == [] and len(kept.changed) == len(first.pending)
    _assert_same_rows(out, clean)


def test_a_changed_camera_row_redoes_that_image_and_its_batch_only(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    first = _run_with(images, out, "S", batch_size=3)
    target = first.pending[4].rel  # in the second batch of three
    plan = _run_with(images, out, "S", batch_size=3, camera_rows={target: '{"row": [1000, 1000, 640, 360]}'})
    assert [it.rel for it in plan.changed] == [target]
    assert {it.rel for it in plan.pending} == {it.rel for it in first.pending[3:6]}  # its batch, retired whole
    assert _run_with(images, out, "S", batch_size=3,
                     camera_rows={target: '{"row": [1000, 1000, 640, 360]}'}).pending == []


def test_a_killed_run_with_other_settings_then_the_first_settings_again(images, clean, tmp_path):
    out = tmp_path / "o"
    first = _run_with(images, out, "S1")
    _run_with(images, out, "S2", stop_after=1)  # killed after its first batch
    again = _run_with(images, out, "S1")
    # the S1 batches were retired when S2 started, so every input is redone with S1
    assert len(again.pending) == len(first.pending)
    assert _work_in_manifests(out) == {br.work_key(it.key, "S1", "") for it in first.pending}
    _assert_same_rows(out, clean)
    ids = [r["sign_id"] for r in pq.read_table(out / "signs.parquet").to_pylist()]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("n, size, tail", [(300, 64, 4), (10000, 64, 4), (5, 64, 4), (129, 64, 4), (7, 2, 1),
                                           (3, 1, 2), (300, 64, 0), (1, 1, 4), (0, 64, 4)])
def test_batch_sizes_cover_the_items_and_shrink_at_the_end(n, size, tail):
    sizes = br.batch_sizes(n, size, tail)
    assert sum(sizes) == n and all(0 < s <= size for s in sizes)
    if tail == 0:
        assert sizes == [size] * (n // size) + ([n % size] if n % size else [])
    elif n:
        assert sizes[-1] <= max(2 * tail, 1)
        k = next((i for i, s in enumerate(sizes) if s < size), len(sizes))
        assert sizes[:k] == [size] * k and sizes[k:] == sorted(sizes[k:], reverse=True)
        assert len(sizes) - k <= 1 + max(1, size).bit_length()  # halving: a few tail batches only


def test_plan_batches_follow_batch_sizes(images, tmp_path):
    plan = br.plan_build(str(images), RunDir(tmp_path / "out"))
    batches = list(plan.batches(5, tail=1))
    assert [len(b) for b in batches] == br.batch_sizes(len(plan.pending), 5, 1)
    assert [it for b in batches for it in b] == plan.pending


def test_inputs_are_keyed_in_listing_order_on_threads(tmp_path):
    from signscale.build.inputs import list_images

    d = tmp_path / "many"
    d.mkdir()
    for i in range(150):  # more than two windows of the planning threads
        (d / f"im{i:03d}.jpg").write_bytes(b"x" * (i % 7 + 1) + bytes([i]))
    (d / "dir.jpg").mkdir()  # a problem item among them
    sequential = [br._item_key(it) for it in list_images(str(d))]
    assert br.keyed_inputs(list_images(str(d)), threads=3) == sequential
    assert br.keyed_inputs(list_images(str(d)), threads=1) == sequential
    assert len({it.key for it in sequential}) == 151 and any(it.problem for it in sequential)


def test_a_failing_table_compaction_leaves_every_table_as_it_was(images, tmp_path, monkeypatch, full_disk_on):
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    before = {name: (out / f"{name}.parquet").read_bytes() for name in br.TABLES}
    assert any(r["image"] == "sub/im01.jpg" for r in pq.read_table(out / "signs.parquet").to_pylist())
    (images / "sub" / "im01.jpg").unlink()  # the next compaction would drop its rows
    full_disk_on("parts")
    with pytest.raises(OSError, match="No space left"):
        _run(images, out)
    assert {name: (out / f"{name}.parquet").read_bytes() for name in br.TABLES} == before
    assert not list(out.glob(".*.tmp"))
    full_disk_on(None)
    _run(images, out)
    assert not any(r["image"] == "sub/im01.jpg" for r in pq.read_table(out / "signs.parquet").to_pylist())


def test_planning_hashes_in_pieces_what_the_worker_reads_whole(tmp_path):
    import hashlib

    from signscale.build.inputs import InputItem, read_bytes, sha256_input

    f = tmp_path / "big.jpg"
    f.write_bytes(bytes(range(256)) * 41)
    item = InputItem("big.jpg", str(f))
    for limit in (10, 10_000, 1 << 20):
        assert sha256_input(item, limit, chunk=7) == hashlib.sha256(read_bytes(item, limit)).hexdigest()


def test_a_read_error_while_planning_on_threads_is_raised(tmp_path, monkeypatch):
    from signscale.build.inputs import list_images

    d = tmp_path / "many"
    d.mkdir()
    for i in range(40):
        (d / f"im{i:03d}.jpg").write_bytes(bytes([i]))
    real = br._item_key

    def fails_on_im007(item):
        if item.rel == "im007.jpg":
            raise RuntimeError("listing changed under us")
        return real(item)

    monkeypatch.setattr(br, "_item_key", fails_on_im007)
    with pytest.raises(RuntimeError, match="listing changed"):
        br.keyed_inputs(list_images(str(d)), threads=2)


def test_compaction_row_groups_do_not_change_the_rows_or_their_order(images, tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    _run(images, tmp_path / "one")  # every table fits one row group
    monkeypatch.setattr(br, "ROW_GROUP_BYTES", 1)  # a row group per batch
    _run(images, tmp_path / "many")
    for name in br.TABLES:
        one = pq.ParquetFile(tmp_path / "one" / f"{name}.parquet")
        many = pq.ParquetFile(tmp_path / "many" / f"{name}.parquet")
        assert one.read().to_pylist() == many.read().to_pylist(), name
        assert one.num_row_groups <= 1
    assert pq.ParquetFile(tmp_path / "many" / "signs.parquet").num_row_groups > 1


def test_the_end_of_run_reads_go_batch_by_batch_with_the_same_results(tmp_path, monkeypatch):
    """The signals file and the report's counts read the compacted tables in record batches of
    READ_BATCH_ROWS (a run's size must not set the build process's memory): with batches of 2
    rows, the file is the one-shot join and the counts are those of the whole tables."""
    import pyarrow as pa

    run = RunDir(tmp_path / "out")
    run.root.mkdir(parents=True)
    xml = ['<signal id="a"/>', "", '<signal id="b"/>', '<signal id="c"/>', "", '<signal id="d"/>', '<signal id="e"/>']
    pq.write_table(pa.table({"xml": xml}), run.signals)
    status = ["ok", "fallback", "ok", "failed", "ok"]
    detail = ['{"board_cut": {"edges": {}}}', "{}", "{}", '{"board_cut": {}}', '{"x": 1}']
    pq.write_table(pa.table({"status": status, "basis_detail": detail}), run.signs)
    pq.write_table(pa.table({"stage": ["load", "size", "load"]}), run.failures)
    pq.write_table(pa.table({"outcome": ["signs", "no_sign", "signs", "failed", "no_sign"]}), run.images)
    monkeypatch.setattr(br, "READ_BATCH_ROWS", 2)
    br.write_signals_xml(run)
    body = "\n".join(x for x in xml if x)
    assert run.signals_xml.read_text() == "<signals>\n" + body + "\n</signals>\n"
    assert br.sign_counts(run) == ({"ok": 3, "fallback": 1, "failed": 1}, 2)
    rep = br.build_report(run, br.Plan(items=[], pending=[]), {}, 1.0, 0, {})
    assert rep["failures_by_stage"] == {"load": 2, "size": 1} and rep["signs_board_cut"] == 2
    assert rep["images_by_outcome"] == {"signs": 2, "no_sign": 2, "failed": 1}
    pq.write_table(pa.table({"xml": pa.array([], pa.string())}), run.signals)
    br.write_signals_xml(run)
    assert run.signals_xml.read_text() == "<signals>\n</signals>\n"


def test_a_batch_commit_syncs_its_assets_at_once(images, tmp_path, monkeypatch):
    """A batch's GLBs are made durable by one filesystem sync, not one fsync each: the commit's
    fsyncs are those of its part files and commit record, however many assets it has."""
    import os

    from signscale import schema

    if schema._syncfs() is None:
        pytest.skip("no syncfs to rely on here")
    monkeypatch.setattr(br, "process_image", fake_process)
    run = RunDir(tmp_path / "out")
    ctx = BuildContext(run=run, models_dir=run.root, cameras=CameraTable())
    syncs, fsyncs = [], []
    real_sync, real_fsync = schema._sync_files, os.fsync
    monkeypatch.setattr(schema, "_sync_files", lambda paths, fn: (syncs.append(len(paths)), real_sync(paths, fn))[1])
    monkeypatch.setattr(os, "fsync", lambda fd: (fsyncs.append(fd), real_fsync(fd))[1])
    with br.BuildLock(run):
        plan = br.plan_build(str(images), run)
        per_batch = []
        for batch in plan.batches(4):
            result = br.process_batch(batch, ctx)
            n_assets = sum(len(r.assets) for r in result.results)
            del syncs[:], fsyncs[:]
            br.commit_batch(run, result)
            per_batch.append((n_assets, list(syncs), len(fsyncs)))
    assert any(n > 1 for n, _, _ in per_batch)
    for n, s, f in per_batch:
        assert s == [n]  # one sync of all the batch's assets
        # the part files, the commit record, and the folders of the part files and the GLBs
        assert f == len(br.TABLES) + 1 + (2 if n else 1)


def test_a_file_name_that_is_not_utf8_is_a_failure_row_and_the_rest_goes_on(images, tmp_path, monkeypatch):
    import os

    monkeypatch.setattr(br, "process_image", fake_process)
    fd = os.open(os.fsencode(images) + b"/caf\xe9 \xff.jpg", os.O_CREAT | os.O_WRONLY)  # Latin-1 bytes
    os.write(fd, b"x" * 4)
    os.close(fd)
    (images / "caf\\xe9 \\xff.jpg").write_bytes(b"y" * 5)  # a file named as those bytes are written
    out = tmp_path / "o"
    _run(images, out)
    failures = pq.read_table(out / "failures.parquet").to_pylist()
    bad = [f for f in failures if f["image"] == "caf\\xe9 \\xff.jpg (name not UTF-8)"]
    assert len(bad) == 1 and bad[0]["stage"] == "load" and "not valid UTF-8" in bad[0]["message"]
    assert not any(f["image"] == "caf\\xe9 \\xff.jpg" for f in failures)  # the other file is another input
    assert sum(r["image"].startswith("caf") for r in pq.read_table(out / "images.parquet").to_pylist()) == 2
    assert "sub/im01.jpg" in {r["image"] for r in pq.read_table(out / "signs.parquet").to_pylist()}  # the rest built


@pytest.mark.parametrize("below", [False, True], ids=["the-file", "below-it"])
def test_an_out_that_is_a_file_stops_the_build_naming_it_and_leaves_it(images, tmp_path, below):
    from flows import build_assets as fb

    f = tmp_path / "results.txt"
    f.write_text("not a folder\n")
    out = f / "sub" if below else f
    with pytest.raises(NotADirectoryError, match=r"--out .*results\.txt.* not a folder") as e:
        fb.run_build(str(images), str(out), workers=1, executor="threads")
    assert ("which is a file" in str(e.value)) == below
    assert f.read_text() == "not a folder\n" and sorted(p.name for p in tmp_path.iterdir()) == ["imgs", "results.txt"]


@pytest.mark.parametrize("what", ["missing", "a-file"])
def test_images_that_are_not_a_folder_stop_the_build_before_out_is_made(tmp_path, what):
    from flows import build_assets as fb

    images = tmp_path / "imgs"
    if what == "a-file":
        images.write_bytes(b"\xff\xd8 a photo, not a folder")
    out = tmp_path / "o"
    with pytest.raises(FileNotFoundError, match="image folder not found"):
        fb.run_build(str(images), str(out), workers=1, executor="threads")
    assert not out.exists()


def test_images_table_counts_each_inputs_rows_batch_by_batch(tmp_path, monkeypatch):
    import pyarrow as pa

    run = RunDir(tmp_path / "out")
    run.root.mkdir(parents=True)
    pq.write_table(pa.table({"image": ["a.jpg", "a.jpg", "b.jpg", "c.jpg", "a.jpg"]}), run.signs)
    pq.write_table(pa.table({"image": ["b.jpg", "d.jpg", "d.jpg"], "stage": ["load", "size", "load"],
                             "error": ["x", "y", "z"]}), run.failures)
    items = [br.PlannedItem(r, r, "k" + r, None if r == "d.jpg" else "s" * 64) for r in
             ("a.jpg", "b.jpg", "c.jpg", "d.jpg", "e.jpg")]
    monkeypatch.setattr(br, "READ_BATCH_ROWS", 2)
    assert br.write_images_table(run, br.Plan(items=items, pending=[])) == 5
    got = [(r["image"], r["signs"], r["failures"], r["outcome"], r["error"], r["input_sha256"] is None)
           for r in pq.read_table(run.images).to_pylist()]
    assert got == [("a.jpg", 3, 0, "signs", None, False), ("b.jpg", 1, 1, "signs", "load: x", False),
                   ("c.jpg", 1, 0, "signs", None, False), ("d.jpg", 0, 2, "failed", "size: y", True),
                   ("e.jpg", 0, 0, "no_sign", None, False)]


def test_report_line_leaves_out_an_unknown_rate_and_names_unmatched_camera_rows():
    from flows.build_assets import report_line

    rep = {"images": 3, "processed": 0, "skipped": 3, "signs": 2, "failures": 1, "failures_by_stage": {"load": 1},
           "images_per_s": None, "images_by_outcome": {"signs": 2, "no_sign": 0, "failed": 1},
           "camera_rows_unmatched": ["./x.jpg", "b.jpg", "c.jpg", "d.jpg"]}
    line = report_line(rep, "out/")
    assert "None" not in line and "img/s" not in line and line.endswith("report: out/report.json")
    assert "4 camera row(s) naming no image (./x.jpg, b.jpg, c.jpg, ...)" in line
    rep.update(images_per_s=2.5, camera_rows_unmatched=[])
    assert "2.5 img/s; report: out/report.json" in report_line(rep, "out") and "camera" not in report_line(rep, "out")


@pytest.mark.parametrize("scheme", ["local://", "file://", "file://localhost"])
def test_local_url_schemes_read_as_plain_paths(images, tmp_path, monkeypatch, scheme):
    from signscale.build.inputs import is_url, list_images, read_bytes

    url = scheme + str(images)
    assert not is_url(url)
    listed = list(list_images(url))
    assert [it.rel for it in listed] == [it.rel for it in list_images(str(images))]
    it = next(i for i in listed if not i.problem)
    assert read_bytes(it, 1 << 20) == (images / it.rel).read_bytes()  # the file itself, not 'cannot read'


def test_force_removes_the_old_tables_before_their_glbs(images, tmp_path, monkeypatch):
    # a --force build killed part-way must not leave tables naming GLBs it already deleted
    monkeypatch.setattr(br, "process_image", fake_process)
    out = tmp_path / "o"
    _run(images, out)
    run = RunDir(out)
    assert run.signs.is_file() and any(run.assets.iterdir())
    br.reset(run)
    assert not any(p.exists() for p in run.outputs()) and not run.compacted.exists()
    assert not run.assets.exists() and not run.batches.exists()


def test_check_free_sees_a_held_lock_and_creates_nothing(tmp_path):
    run = RunDir(tmp_path / "o")
    br.BuildLock(run).check_free()  # no folder, no lock file: free
    assert not run.root.exists()
    with br.BuildLock(run):
        with pytest.raises(br.BuildLockedError, match=f"another build is writing to {run.root} \\(holder: pid "):
            br.BuildLock(run).check_free()
    br.BuildLock(run).check_free()  # released
    with br.BuildLock(run):  # the check took nothing with it
        pass


def _models(tmp_path):
    d = tmp_path / "models"
    d.mkdir()
    (d / "scene.onnx").write_bytes(b"checked by the build, not by the preflight")
    return d


@pytest.mark.parametrize("case, error, match", [
    ("images-missing", FileNotFoundError, "image folder not found"),
    ("out-is-a-file", NotADirectoryError, "--out .* is a file"),
    ("locked", br.BuildLockedError, "another build is writing"),
    ("camera-missing", CameraFileError, "camera file not found"),
    ("camera-twice", CameraFileError, "column\\(s\\) fx given twice"),
    ("no-scene-model", ModelError, "no scene.onnx"),
])
def test_preflight_refuses_each_wrong_whole_run_argument_and_writes_nothing(tmp_path, case, error, match):
    images = tmp_path / "imgs"
    images.mkdir()
    out, camera, models = tmp_path / "o", None, _models(tmp_path)
    if case == "images-missing":
        images = tmp_path / "nowhere"
    elif case == "out-is-a-file":
        out.write_text("x")
    elif case == "camera-missing":
        camera = tmp_path / "cams.csv"
    elif case == "camera-twice":
        camera = tmp_path / "cams.csv"
        camera.write_text("image,fx,fx,fy,cx,cy\n")
    elif case == "no-scene-model":
        (models / "scene.onnx").unlink()
    before = sorted(p.name for p in tmp_path.iterdir())
    args = (str(images), str(out), str(camera) if camera else None, str(models))
    if case == "locked":
        with br.BuildLock(RunDir(out)):
            before = sorted(p.name for p in tmp_path.iterdir())
            with pytest.raises(error, match=match):
                br.preflight(*args)
    else:
        with pytest.raises(error, match=match):
            br.preflight(*args)
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    (models / "scene.onnx").write_bytes(b"x")
    br.preflight(str(tmp_path / "imgs"), str(tmp_path / "o2"), None, str(models))  # all fine: nothing made
    assert not (tmp_path / "o2").exists()


def test_a_wrong_build_argument_fails_before_prefect_or_a_detector_loads(tmp_path):
    import subprocess
    import sys

    (tmp_path / "imgs").mkdir()
    code = ("import sys; from signscale.cli import main\n"
            f"rc = main(['build', {str(tmp_path / 'imgs')!r}, '--out', {str(tmp_path / 'o')!r}, "
            f"'--camera', {str(tmp_path / 'none.csv')!r}])\n"
            "print(rc, sorted(m for m in ('prefect', 'onnxruntime', 'torch') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.stdout.split("\n")[0] == "2 []", r.stdout + r.stderr
    assert r.stderr.strip() == f"signscale build: CameraFileError: camera file not found: {tmp_path / 'none.csv'}"
    assert not (tmp_path / "o").exists()


def test_a_build_is_not_refused_for_another_commands_instant_check(tmp_path, monkeypatch):
    import fcntl
    import threading

    run = RunDir(tmp_path / "o")
    run.root.mkdir()
    run.lock.write_text("")
    fh = open(run.lock)
    fcntl.flock(fh.fileno(), fcntl.LOCK_SH)  # a check_free that holds its shared lock a moment
    threading.Timer(0.15, fh.close).start()
    with br.BuildLock(run):  # waits it out instead of "another build is writing"
        pass
