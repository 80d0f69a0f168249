"""Metrics (table-driven on synthetic predictions) and the evaluate flow on the tiny model."""

from __future__ import annotations

import numpy as np
import pytest

from signscale import schema
from signscale.detect.data import GroundTruth
from signscale.detect.evaluate import compute_metrics
from signscale.detect.onnx import Detection
from signscale.detect.workflow import promotion_decision

NAMES = ("board", "column", "arm")
BOX = np.array([10.0, 10.0, 50.0, 30.0])
KP = np.array([[10, 10], [50, 10], [50, 30], [10, 30]], float)


def _gt(classes, boxes, kps=None):
    return GroundTruth(None, 100, 100, np.array(classes, int), np.array(boxes, float).reshape(-1, 4),
                       None if kps is None else np.array(kps, float))


def _d(cid, conf, box, kp=None):
    return Detection(NAMES[cid], cid, conf, np.array(box, float), kp)


CASES = {
    # name: (gts, preds, expected {metric: value})
    "perfect": ([_gt([0], [BOX], [KP])], [[_d(0, 0.9, BOX, KP)]],
                {"map50": 0.995, "precision": 1.0, "recall": 1.0, "corner_error_px": 0.0}),
    "missed": ([_gt([0], [BOX], [KP])], [[]], {"map50": 0.0, "recall": 0.0, "corner_error_px": None}),
    "false-positive": ([_gt([0], [BOX], [KP])], [[_d(0, 0.9, BOX, KP), _d(0, 0.8, [60, 60, 90, 90], KP)]],
                       {"precision": 0.5, "recall": 1.0, "map50": 0.995}),
    "wrong-class": ([_gt([0], [BOX], [KP])], [[_d(1, 0.9, BOX, KP)]], {"map50": 0.0, "precision": 0.0}),
    "corner-offset": ([_gt([0], [BOX], [KP])], [[_d(0, 0.9, BOX, KP + [3, 4])]], {"corner_error_px": 5.0}),
    "low-iou": ([_gt([0], [BOX], [KP])], [[_d(0, 0.9, [30, 10, 70, 30], KP)]],
                {"map50": 0.0, "corner_error_px": None}),
    "below-conf": ([_gt([0], [BOX], [KP])], [[_d(0, 0.1, BOX, KP)]],
                   {"map50": 0.995, "recall": 0.0, "corner_error_px": None}),
}


@pytest.mark.parametrize("name", list(CASES))
def test_compute_metrics(name):
    gts, preds, expect = CASES[name]
    m = compute_metrics(gts, preds, NAMES, corner_class=0)
    got = m.to_dict()
    for k, v in expect.items():
        if v is None:
            assert got[k] is None, k
        else:
            assert got[k] == pytest.approx(v, abs=1e-6), k


def test_confusion_matrix():
    gts = [_gt([0, 1], [BOX, [60, 10, 70, 90]], [KP, KP])]
    preds = [[_d(1, 0.9, BOX, KP), _d(1, 0.8, [60, 10, 70, 90], KP), _d(2, 0.7, [0, 80, 10, 90], KP)]]
    m = compute_metrics(gts, preds, NAMES, corner_class=0)
    c = np.array(m.confusion)  # [pred][true], index 3 = background
    assert c[1, 0] == 1 and c[1, 1] == 1 and c[2, 3] == 1 and c.sum() == 3


def test_compute_metrics_length_mismatch():
    with pytest.raises(ValueError, match="prediction lists"):
        compute_metrics([_gt([0], [BOX])], [], NAMES)


@pytest.mark.parametrize("stage,cand,cur,expect", [
    ("board", {"map50": 0.5}, None, True),
    ("board", {"map50": 0.796}, {"map50": 0.8}, True),
    ("board", {"map50": 0.79}, {"map50": 0.8}, False),
    ("scene", {"map50": 0.9, "corner_error_px": 2.4}, {"map50": 0.9, "corner_error_px": 2.0}, True),
    ("scene", {"map50": 0.9, "corner_error_px": 2.6}, {"map50": 0.9, "corner_error_px": 2.0}, False),
    ("scene", {"map50": 0.9, "corner_error_px": None}, {"map50": 0.9, "corner_error_px": 2.0}, False),
    ("board", {"map50": 0.9, "corner_error_px": 9.0}, {"map50": 0.9, "corner_error_px": 2.0}, True),
], ids=["no-current", "within-tolerance", "worse-map", "corner-within", "corner-worse", "corner-missing",
        "board-ignores-corners"])
def test_promotion_decision(stage, cand, cur, expect):
    ok, reason = promotion_decision(stage, cand, cur)
    assert ok is expect and reason


def test_evaluate_flow_both_backends(trained, toy_ds, tmp_path, prefect_harness):
    from flows.evaluate import evaluate_flow

    out, res = trained
    report = evaluate_flow(model=str(out), dataset=str(toy_ds.root), out=str(tmp_path))
    t = schema.read_table(tmp_path / "evaluation.parquet", "evaluation").to_pandas()
    assert set(t["backend"]) == {"onnx", "pytorch"}
    pipe_id = f'{res["scene"]["model_id"]}+{res["structure"]["model_id"]}'
    assert set(t["model_id"]) == {res["scene"]["model_id"], res["board"]["model_id"], res["structure"]["model_id"],
                                  pipe_id}
    pipe = next(r for r in report["models"] if r["stage"] == "pipeline")
    assert pipe["model_id"] == pipe_id and pipe["onnx"]["n_images"] == 4
    assert set(pipe["onnx"]["per_class"]) == {"board", "column", "arm"}
    assert set(t[t.stage == "pipeline"]["part"]) == {"all", "board", "column", "arm"}
    for rep in report["models"]:
        if rep["stage"] == "pipeline":
            continue
        a, b = rep["onnx"], rep["pytorch"]
        assert a["n_images"] == b["n_images"] == 4
        assert a["map50"] == pytest.approx(b["map50"], abs=0.02)
        assert len(a["confusion"]["matrix"]) == len(a["confusion"]["labels"])
    scene_all = t[(t.stage == "scene") & (t.part == "all")]
    assert len(scene_all) == 2


def test_evaluate_flow_skips_a_stage_the_dataset_lacks(trained, toy_ds, tmp_path, prefect_harness):
    import shutil

    from flows.evaluate import evaluate_flow

    out, res = trained
    old = tmp_path / "old"
    shutil.copytree(toy_ds.root, old)
    shutil.rmtree(old / "yolo" / "structure")
    for y in old.glob("yolo/*/data.yaml"):
        y.write_text(y.read_text().replace(str(toy_ds.root.resolve()), str(old.resolve())))
    report = evaluate_flow(model=str(out), dataset=str(old), out=str(tmp_path / "ev"))
    skipped = [r for r in report["models"] if "skipped" in r]
    assert [r["stage"] for r in skipped] == ["structure"] and "structure" in skipped[0]["skipped"]


@pytest.mark.parametrize("model", ["missing-file", "unknown-id"])
def test_resolve_models_errors(tmp_path, model):
    from signscale.detect.onnx import ModelError
    from signscale.detect.workflow import resolve_models

    arg = str(tmp_path) if model == "missing-file" else "no-such-model"
    with pytest.raises(ModelError):
        resolve_models(arg, registry=tmp_path)


def test_a_copied_dataset_is_read_and_trained_where_it_is(toy_ds, tmp_path):
    # convert writes the absolute folder it wrote to as data.yaml's path (for Ultralytics): a
    # copy was scored (and trained) on the original's files, its own labels never read
    import shutil

    from signscale.detect.data import dataset_hash, read_yolo_set, yaml_at_root

    orig = toy_ds.yolo_board / "data.yaml"
    copy = tmp_path / "copy"
    shutil.copytree(toy_ds.yolo_board, copy)
    for f in (copy / "labels" / "test").glob("*.txt"):
        f.write_text("")
    ys = read_yolo_set(copy / "data.yaml")
    assert ys.root == copy and ys.images("test")[0].is_relative_to(copy)
    assert dataset_hash(copy / "data.yaml") != dataset_hash(orig)
    import yaml

    given = yaml.safe_load(yaml_at_root(ys, tmp_path, "train.yaml").read_text())
    assert given["path"] == str(copy.resolve()) and given["names"] == yaml.safe_load(orig.read_text())["names"]
    assert read_yolo_set(orig).root.resolve() == toy_ds.yolo_board.resolve()


@pytest.mark.parametrize("line, match", [
    ("9 0.5 0.5 0.1 0.1", r"class 9 is not a class index \(the set has 5: 0-4\)"),
    ("1.5 0.5 0.5 0.1 0.1", "class 1.5 is not a class index"),
    ("0 0.5 0.5 -0.1 0.2", "box width -0.1 and height 0.2 must be positive"),
    ("0 0.5 nan 0.1 0.1", "a value is not finite"),
])
def test_a_bad_label_row_is_named_by_file_and_line(tmp_path, line, match):
    from signscale.detect.data import DatasetError, read_labels

    f = tmp_path / "a.txt"
    f.write_text("0 0.5 0.5 0.2 0.2\n" + line + "\n")
    with pytest.raises(DatasetError, match=f"a.txt:2: {match}"):
        read_labels(f, 100, 100, 0, n_classes=5)


def test_evaluate_with_an_out_that_is_a_file_fails_before_evaluating(tmp_path, monkeypatch, capsys):
    import flows.evaluate as fe
    from signscale.cli import main

    def never(**kw):
        raise AssertionError("the evaluation ran")

    monkeypatch.setattr(fe, "evaluate_flow", never)
    (tmp_path / "afile").write_text("x")
    assert main(["evaluate", "--model", str(tmp_path), str(tmp_path), "--out", str(tmp_path / "afile")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("signscale evaluate: NotADirectoryError: --out ") and "is a file" in err


def test_evaluate_measures_the_sizing_where_the_dataset_has_truth(shipped_models, sample_images, tmp_path,
                                                                  prefect_harness):
    # the contract's "sizing metrics where truth exists": before, evaluate gave none
    from flows.evaluate import evaluate_sizing_task

    samples = sample_images.parent  # images/, truth.parquet and cameras.csv: a dataset folder with truth
    rep = evaluate_sizing_task.fn(str(shipped_models), str(samples), "all", str(tmp_path))
    truth = schema.read_table(samples / "truth.parquet", "truth").to_pandas()
    assert rep["images"] == truth["image"].nunique() and rep["images_missing"] == []
    signs = schema.read_table(tmp_path / "sizing" / "run" / "signs.parquet", "signs").to_pandas()
    assert rep["counts"]["signs"] == len(signs) and rep["counts"]["truth"] == len(truth)
    assert 0 < rep["counts"]["matched"] <= min(len(signs), len(truth))
    width = rep["dimensions"]["board_width"]
    assert width["n"] == rep["counts"]["matched"] and 0 <= width["median_abs_rel"] <= width["p90_abs_rel"]
    assert {"board_height", "column_height", "arm_length", "distance"} <= set(rep["dimensions"])
    assert 0 <= rep["structure_type_accuracy"] <= 1 and rep["split"] == "all"
    assert evaluate_sizing_task.fn(str(shipped_models), str(tmp_path / "no-truth"), "all", str(tmp_path)) is None
    skipped = evaluate_sizing_task.fn(str(tmp_path), str(samples), "all", str(tmp_path / "x"))
    assert "needs a models folder with scene.onnx" in skipped["skipped"]
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(samples, bad)
    (bad / "cameras.csv").write_text("image,fx,fy,cx,cy\n*,0,0,1,1\n")  # a bad * row stops a build
    failed = evaluate_sizing_task.fn(str(shipped_models), str(bad), "all", None)  # no --out: a temporary folder
    assert failed["skipped"].startswith("the sizing failed: CameraFileError: ")
