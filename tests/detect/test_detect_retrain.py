"""Retraining flow end to end on tiny data: unchanged → no training; changed → candidate + rule."""

from __future__ import annotations

import json
import shutil

import pytest

from signscale.detect.registry import Registry
from signscale.detect.workflow import promotion_decision


def _copy_dataset(toy_ds, dst):
    shutil.copytree(toy_ds.root, dst)
    for y in dst.rglob("data.yaml"):
        y.write_text(y.read_text().replace(str(toy_ds.root.resolve()), str(dst.resolve())))
    return dst


@pytest.mark.parametrize("changed", [False, True], ids=["unchanged", "changed"])
def test_retrain_flow(models_copy, toy_ds, tmp_path, prefect_harness, changed):
    from flows.retrain import retrain_flow

    out, res = models_copy
    reg = Registry(out)
    before = {r["model_id"] for r in reg.rows()}
    ds = _copy_dataset(toy_ds, tmp_path / "ds")
    if changed:  # an annotator corrected a box of the board set
        lab = sorted((ds / "yolo" / "board" / "labels" / "train").glob("*.txt"))[0]
        lines = lab.read_text().splitlines()
        lines[0] = lines[0].replace("0 ", "3 ", 1)
        lab.write_text("\n".join(lines) + "\n")
    report = retrain_flow(annotations=str(ds), registry=str(out), epochs=1, imgsz=64, batch=4)
    by_stage = {r["stage"]: r for r in report["stages"]}
    assert by_stage["scene"]["action"] == "unchanged"
    rows = {r["model_id"]: r for r in reg.rows()}
    if not changed:
        assert by_stage["board"]["action"] == "unchanged"
        assert set(rows) == before
        return
    b = by_stage["board"]
    assert b["action"] in ("promoted", "rejected")
    new = set(rows) - before
    assert new == {b["candidate"]}
    cand = rows[b["candidate"]]
    assert cand["parent_model"] == res["board"]["model_id"]
    m = json.loads(cand["metrics"])
    ok, _ = promotion_decision("board", m["onnx"], m["comparison"]["current"])
    assert (b["action"] == "promoted") is ok
    assert cand["promoted"] is ok and rows[res["board"]["model_id"]]["promoted"] is (not ok)
    assert (out / res["board"]["model_id"] / "model.onnx").is_file()  # the previous model stays
    promoted_file = reg.file(reg.promoted("board"))
    assert (out / "board.onnx").read_bytes() == promoted_file.read_bytes()
