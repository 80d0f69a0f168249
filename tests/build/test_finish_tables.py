"""The top-level tables are compacted again only when what they are made of changed."""

from __future__ import annotations

import json
import os

import pyarrow.parquet as pq
import pytest

from signscale import hashing
from signscale.build import run as br
from signscale.build.cameras import CameraTable
from signscale.build.inputs import content_key
from signscale.build.pipeline import BuildContext, ImageResult
from signscale.workspace import RunDir


def fake_process(item, ctx):
    data = open(item.url, "rb").read()
    sha, key = content_key(item.rel, data)
    r = ImageResult(key=key, image=item.rel, sha256=sha)
    for k in range(len(data) % 3):  # 0..2 signs per image
        sid = f"{key[:16]}-{k}"
        r.signs.append({"image": item.rel, "sign_id": sid, "basis": "test", "status": "ok",
                        "asset": f"assets/{sid}.glb"})
        r.parts.append({"sign_id": sid, "part_id": "board", "part": "board", "source": "detected"})
        r.signals.append({"sign_id": sid, "id": sid, "name": "g", "country": "JP", "type": "t", "subtype": "s",
                          "width": 1.0, "height": 1.0, "hOffset": 0.0, "orientation": "+",
                          "xml": f'<signal id="{sid}"/>'})
        r.assets[f"assets/{sid}.glb"] = b"glTF" + sid.encode()
    return r


@pytest.fixture
def images(tmp_path, monkeypatch):
    monkeypatch.setattr(br, "process_image", fake_process)
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(9):
        (d / f"im{i:02d}.jpg").write_bytes(b"x" * (i + 1))
    return d


def build(images, out, keep_changed=False, work=None):
    """The flow's sequence without Prefect: plan, process, commit, finish the tables."""
    run = RunDir(out)
    ctx = BuildContext(run=run, models_dir=out, cameras=CameraTable())
    with br.BuildLock(run):
        plan = br.plan_build(str(images), run, keep_changed=keep_changed, work=work)
        for batch in plan.batches(2):
            br.commit_batch(run, br.process_batch(batch, ctx))
        counts, rewritten = br.finish_tables(run, plan)
        br.prune_assets(run)
    return counts, rewritten


def _files(out):
    return {p.name: (p.read_bytes(), p.stat().st_ino, p.stat().st_mtime_ns)
            for p in (*(out / f"{t}.parquet" for t in br.TABLES), out / "signals.xodr.xml")}


def _rows(out):
    return {t: pq.read_table(out / f"{t}.parquet").to_pylist() for t in br.TABLES}


def test_a_rerun_with_nothing_new_keeps_the_tables_and_their_counts(images, tmp_path):
    out = tmp_path / "o"
    counts, rewritten = build(images, out)
    assert rewritten and counts["signs"] == sum((i + 1) % 3 for i in range(9)) > 0
    before = _files(out)
    again, rewritten = build(images, out)
    assert not rewritten and again == counts
    assert _files(out) == before  # not even replaced by the same bytes


@pytest.mark.parametrize("change", ["new", "removed", "rewritten"])
def test_a_changed_input_set_compacts_again(images, tmp_path, change):
    out = tmp_path / "o"
    build(images, out)
    if change == "new":
        (images / "im99.jpg").write_bytes(b"n" * 2)
    elif change == "removed":
        (images / "im01.jpg").unlink()
    else:
        (images / "im04.jpg").write_bytes(b"z" * 7)
    counts, rewritten = build(images, out)
    assert rewritten
    clean = tmp_path / "clean"
    assert build(images, clean)[0] == counts
    assert _rows(out) == _rows(clean)


@pytest.mark.parametrize("damage", ["table_deleted", "table_replaced", "table_edited_in_place", "xml_deleted",
                                    "record_garbage", "record_other_digest", "record_bad_counts", "record_missing"])
def test_touched_outputs_or_a_damaged_record_compact_again(images, tmp_path, damage):
    out = tmp_path / "o"
    counts, _ = build(images, out)
    want = _rows(out)
    rec = out / ".compacted.json"
    if damage == "table_deleted":
        (out / "parts.parquet").unlink()
    elif damage == "table_replaced":  # someone's edited copy put in its place
        t = pq.read_table(out / "signs.parquet")
        pq.write_table(t.slice(0, 1), out / "signs.parquet")
    elif damage == "table_edited_in_place":  # the same size and inode, the modification time put back
        f = out / "signs.parquet"
        st = f.stat()
        t = pq.read_table(f)
        data = bytearray(f.read_bytes())
        with open(f, "r+b") as fh:
            fh.write(bytes(data))  # rewritten (the same bytes here: only the identity tells)
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
        assert f.stat().st_mtime_ns == st.st_mtime_ns and pq.read_table(f).equals(t)
    elif damage == "xml_deleted":
        (out / "signals.xodr.xml").unlink()
    elif damage == "record_garbage":
        rec.write_text("{not json")
    elif damage == "record_other_digest":
        rec.write_text(json.dumps({**json.loads(rec.read_text()), "digest": "0" * 64}))
    elif damage == "record_bad_counts":
        rec.write_text(json.dumps({**json.loads(rec.read_text()), "counts": {"signs": "many"}}))
    else:
        rec.unlink()
    again, rewritten = build(images, out)
    assert rewritten and again == counts and _rows(out) == want
    assert (out / "signals.xodr.xml").read_text().count("<signal ") == counts["signals"]
    assert build(images, out)[1] is False  # and current again


def test_a_failed_compaction_leaves_no_record_and_the_next_build_compacts(images, tmp_path, full_disk_on):
    out = tmp_path / "o"
    build(images, out)
    (images / "im03.jpg").unlink()
    full_disk_on("signals")
    with pytest.raises(OSError, match="No space left"):
        build(images, out)
    assert not (out / ".compacted.json").exists()
    full_disk_on(None)
    counts, rewritten = build(images, out)
    assert rewritten and not any(r["image"] == "im03.jpg" for r in _rows(out)["signs"])


def test_other_settings_or_kept_results_compact_again(images, tmp_path):
    out = tmp_path / "o"
    build(images, out, work=lambda it: br.work_key(it.key, "settings-1", ""))
    # other settings, results kept: the same rows, but each input's owner is decided anew
    counts, rewritten = build(images, out, keep_changed=True, work=lambda it: br.work_key(it.key, "settings-2", ""))
    assert counts["signs"] > 0 and not rewritten  # the same batches own every input: the same tables
    # redone with the second settings: new batches own every input
    counts2, rewritten2 = build(images, out, work=lambda it: br.work_key(it.key, "settings-2", ""))
    assert rewritten2 and counts2 == counts
    assert build(images, out, work=lambda it: br.work_key(it.key, "settings-2", ""))[1] is False


def test_a_build_killed_after_the_tables_but_before_the_signals_file_compacts_again(images, tmp_path, monkeypatch):
    out = tmp_path / "o"
    build(images, out)
    (images / "im05.jpg").unlink()
    real = br.write_signals_xml

    def killed(run):
        raise KeyboardInterrupt  # the build stops between the tables' swap and the record

    monkeypatch.setattr(br, "write_signals_xml", killed)
    with pytest.raises(KeyboardInterrupt):
        build(images, out)
    assert not (out / ".compacted.json").exists()
    monkeypatch.setattr(br, "write_signals_xml", real)
    counts, rewritten = build(images, out)
    assert rewritten and (out / "signals.xodr.xml").read_text().count("<signal ") == counts["signals"]
    assert not any(r["image"] == "im05.jpg" for r in _rows(out)["signs"])


def test_the_build_driver_reports_what_it_read_and_kept(images, tmp_path, monkeypatch, shipped_models):
    """``run_build`` itself (no Prefect): a second build of settled inputs reads none of them and
    keeps the tables; on a URL ``--out`` it then uploads its report only."""
    from concurrent.futures import Future

    from flows.build_assets import run_build
    from signscale.build.remote import RemoteRun

    monkeypatch.setattr(hashing, "RACY_S", 0.0)
    monkeypatch.setenv("SIGNSCALE_HOME", str(tmp_path / "home"))

    def submit(batch, ctx, pool):
        fut: Future = Future()
        fut.set_result(br.process_batch(batch, ctx))
        return fut

    uploads: list[str] = []
    real_push = RemoteRun.push
    monkeypatch.setattr(RemoteRun, "push", lambda self, rels: (uploads.extend(rels), real_push(self, rels))[1])
    url = f"memory://driver-{os.getpid()}-{tmp_path.name}"
    try:
        for out in (str(tmp_path / "o"), url):
            first = run_build(str(images), out, model=str(shipped_models), workers=1, submit=submit)
            assert first["inputs_hashed"] == 9 and first["tables_rewritten"] is True
            uploads.clear()
            again = run_build(str(images), out, model=str(shipped_models), workers=1, submit=submit)
            assert again["processed"] == 0 and again["signs"] == first["signs"]
            assert again["inputs_hashed"] == 0 and again["inputs_stamp_reused"] == 9
            assert again["tables_rewritten"] is False
            if out == url:
                assert uploads == ["report.json"]
    finally:
        import fsspec

        fs = fsspec.filesystem("memory")
        if fs.exists(url[len("memory://"):]):
            fs.rm(url[len("memory://"):], recursive=True)
