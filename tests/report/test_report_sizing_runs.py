"""Sizing against truth, bulk-run timelines, detector history."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone

import numpy as np
import pandas as pd
import pytest

from signscale import schema
from signscale.report import detectors as D
from signscale.report import runs as R
from signscale.report import sizing as Z


def quad(cx, cy, w=40.0, h=20.0):
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy - h / 2, cx + w / 2, cy + h / 2, cx - w / 2, cy + h / 2]


def sign(image, sid, q, width, status="ok", lo=None, hi=None):
    return {"image": image, "sign_id": sid, "board_quad": q, "board_width_m": width,
            "board_height_m": None if width is None else width / 2, "board_width_lo_m": lo, "board_width_hi_m": hi, "status": status, "basis": "parts:arrow",
            "basis_detail": json.dumps({"references": [1, 2], "scale": 1.23456}), "road_class": "general",
            "column_diameter_m": 0.33}


def truth(image, sid, q, width, dist=30.0, road="general"):
    return {"image": image, "sign_id": sid, "board_quad": q, "board_width_m": width, "board_height_m": width / 2,
            "distance_m": dist, "road_class": road, "structure_type": "gantry", "size_class": "H300",
            "design_id": "d", "column_diameter_m": 0.3, "column_height_m": 6.0, "clearance_m": 5.0}


@pytest.mark.parametrize("signs, truths, pairs", [
    ([sign("a", "e1", quad(300, 100), 4.0), sign("a", "e0", quad(100, 100), 2.0)],
     [truth("a", "t0", quad(102, 101), 2.1), truth("a", "t1", quad(298, 99), 4.2)], {("e0", "t0"), ("e1", "t1")}),
    ([sign("a", "e0", quad(100, 100), 2.0)], [truth("a", "t0", quad(400, 400), 2.0)], set()),
    ([sign("a", "e0", None, 2.0)], [truth("a", "t0", quad(400, 400), 2.0)], {("e0", "t0")}),
    ([sign("a", "e0", quad(100, 100), 2.0)], [truth("b", "t0", quad(100, 100), 2.0)], set()),
], ids=["two-signs-by-position", "too-far-apart", "single-without-quad", "other-image"])
def test_match_truth(signs, truths, pairs):
    m, counts = Z.match_truth(pd.DataFrame(signs), pd.DataFrame(truths))
    assert set(zip(m["sign_id"], m["truth_sign_id"])) == pairs
    assert counts["matched"] == len(pairs)
    assert counts["missed_truth"] == len(truths) - len(pairs)


def test_errors_coverage_and_summary():
    s = pd.DataFrame([sign("a", "e0", quad(100, 100), 2.2, lo=2.0, hi=2.4),
                      sign("b", "e1", quad(100, 100), 3.0, status="fallback", lo=3.1, hi=3.5),
                      sign("c", "e2", quad(100, 100), None, status="failed")])
    t = pd.DataFrame([truth("a", "t0", quad(100, 100), 2.0), truth("b", "t1", quad(100, 100), 3.0),
                      truth("c", "t2", quad(100, 100), 1.0)])
    m, counts = Z.match_truth(s, t)
    e = Z.errors(m)
    bw = e[e["dimension"] == "board_width"].set_index("sign_id")
    assert bw.loc["e0", "rel_error"] == pytest.approx(0.1)
    assert bw.loc["e1", "rel_error"] == pytest.approx(0.0)
    assert list(bw["covered"]) == [1.0, 0.0]  # truth 2.0 in [2.0, 2.4]; truth 3.0 below [3.1, 3.5]
    summ = Z.summary(e, s, counts)
    assert summ["fail_safe_rate"] == pytest.approx(1 / 3)
    assert summ["failed_rate"] == pytest.approx(1 / 3)
    assert summ["dimensions"]["board_width"]["n"] == 2  # the failed sign has no estimate
    assert summ["dimensions"]["board_width"]["coverage"] == 0.5
    assert summ["dimensions"]["column_diameter"]["coverage"] is None


@pytest.mark.parametrize("lo, hi, covered", [(1.9, 2.5, 1.0), (2.05, 2.5, 0.0), (1.0, 1.9, 0.0), (None, None, None)],
                         ids=["inside", "above-lo", "below-hi", "no-interval"])
def test_interval_coverage(lo, hi, covered):
    m, _ = Z.match_truth(pd.DataFrame([sign("a", "e0", quad(1, 1), 2.2, lo=lo, hi=hi)]),
                         pd.DataFrame([truth("a", "t0", quad(1, 1), 2.0)]))
    c = Z.errors(m).query("dimension == 'board_width'")["covered"].iloc[0]
    assert (np.isnan(c) if covered is None else c == covered)


def test_binned_and_worst():
    rng = np.random.default_rng(0)
    s, t = [], []
    for i in range(60):
        d = float(rng.uniform(10, 80))
        w = float(rng.uniform(2, 5))
        s.append(sign(f"i{i}", f"e{i}", quad(50, 50), w * (1 + 0.002 * d)))
        t.append(truth(f"i{i}", f"t{i}", quad(50, 50), w, dist=d, road="expressway" if i % 2 else "general"))
    m, _ = Z.match_truth(pd.DataFrame(s), pd.DataFrame(t))
    e = Z.errors(m)
    b = Z.binned(e, m, "board_width", "distance_true", bins=4)
    assert len(b) == 4 and b["median"].is_monotonic_increasing  # error grows with distance
    rc = Z.binned(e, m, "board_width", "road_class")
    assert set(rc["bin"]) == {"general", "expressway"} and rc["n"].sum() == 60
    w = Z.worst(m, 5)
    assert len(w) == 5 and w["score"].is_monotonic_decreasing
    assert "references=[2]" in w.loc[0, "basis_summary"] and "scale=1.23" in w.loc[0, "basis_summary"]


@pytest.mark.parametrize("detail, expected", [(None, ""), ("", ""), ("not json", "not json"),
                                              ('{"a": 1}', "a=1"), ('[1, 2]', "[1, 2]")],
                         ids=["none", "empty", "not-json", "dict", "list"])
def test_basis_summary(detail, expected):
    assert Z.basis_summary(detail) == expected


# ---------------------------------------------------------------- runs
BATCHES = [{"batch_id": "b2", "committed_at": 1000.0 + 60, "seconds": 20.0, "n": 10, "stage_seconds": {"detect": 15.0}},
           {"batch_id": "b1", "committed_at": 1000.0, "seconds": 10.0, "n": 10, "stage_seconds": {"detect": 8.0,
                                                                                                  "size": 2.0}}]


def test_timeline_orders_and_rates():
    tl = R.timeline(BATCHES)
    assert list(tl["batch_id"]) == ["b1", "b2"]
    assert list(tl["images_per_s"]) == [1.0, 0.5]
    assert list(tl["cumulative"]) == [10, 20]
    assert list(tl["stage_size_s"]) == [2.0, 0.0]
    assert R.timeline([]).empty


def test_failures_over_time_bins_by_commit():
    bf = pd.DataFrame({"batch_id": ["b1", "b1", "b2"], "committed_at": [1000.0, 1000.0, 1060.0],
                       "stage": ["load", "size", "size"], "error": ["x", "y", "y"]})
    fo = R.failures_over_time(bf, BATCHES, bins=2)
    assert fo.shape == (2, 2)
    assert fo["load"].tolist() == [1, 0] and fo["size"].tolist() == [1, 1]
    assert R.failures_over_time(bf, []).empty


def test_run_summary():
    signs = schema.to_table([{**sign("a", "e0", None, 2.0), "status": st} for st in ("ok", "ok", "fallback")], "signs")
    fails = schema.to_table([{"image": "x", "stage": "load", "error": "E", "message": "m"}], "failures")
    s = R.summary(signs, fails, {"images": 99}, BATCHES)
    assert s["images"] == 20 and s["signs"] == 3 and s["failures"] == 1
    assert s["signs_by_status"] == {"ok": 2, "fallback": 1}
    assert s["images_per_s"] == pytest.approx(20 / 30)
    assert s["wall_images_per_s"] == pytest.approx(20 / 70)  # first batch started at 990, last commit 1060
    assert R.summary(None, None, {"images": 5, "signs": 2}, [])["images"] == 5


# ---------------------------------------------------------------- detectors
T0 = datetime(2025, 1, 1, tzinfo=timezone.utc)


def reg_row(mid, stage, days, promoted, ap):
    return {"model_id": mid, "stage": stage, "path": f"{mid}/model.onnx", "dataset_hash": "h", "params": "{}",
            "metrics": json.dumps({"onnx": {"map50": float(np.mean(list(ap.values()))) if ap else 0.0, "ap50": ap}}),
            "files": "{}",
            "created_at": T0 + timedelta(days=days), "parent_model": None, "promoted": promoted, "notes": None}


def test_history_versions_and_sources():
    reg = schema.to_table([reg_row("m2", "board", 10, True, {"arrow": 0.6}), reg_row("m1", "board", 0, False,
                                                                                       {"arrow": 0.4})], "registry")
    ev = schema.to_table([{"model_id": "m2", "backend": "onnx", "dataset_hash": "h", "split": "test", "part": "arrow",
                           "map50": 0.65, "created_at": T0 + timedelta(days=11), "stage": "board"},
                          {"model_id": "m2", "backend": "pytorch", "dataset_hash": "h", "split": "test",
                           "part": "arrow", "map50": 0.1, "created_at": T0 + timedelta(days=12), "stage": "board"}],
                         "evaluation")
    h = D.history(reg, ev)
    tab = D.per_class_table(h, "board")
    assert list(tab["model_id"]) == ["m1", "m2"] and list(tab["version"]) == [1, 2]
    assert tab["arrow"].tolist() == pytest.approx([0.4, 0.65])  # evaluation (onnx) beats registry and pytorch
    assert tab["all"].tolist() == pytest.approx([0.4, 0.6])
    assert D.history(None, None).empty


def test_latest_confusion_prefers_promoted():
    reg = schema.to_table([reg_row("m1", "scene", 0, True, {}), reg_row("m2", "scene", 5, False, {})], "registry")

    def ev(mid, days, k):
        return {"model_id": mid, "backend": "onnx", "dataset_hash": "h", "split": "test", "part": "all",
                "created_at": T0 + timedelta(days=days), "stage": "scene",
                "confusion": json.dumps({"labels": ["board", "background"], "matrix": [[k, 0], [0, 0]]})}
    t = schema.to_table([ev("m1", 1, 7), ev("m2", 6, 9)], "evaluation")
    mid, labels, m = D.latest_confusion(t, reg, "scene")
    assert (mid, labels, m[0, 0]) == ("m1", ["board", "background"], 7)
    assert D.latest_confusion(t, reg, "board") is None
    bad = schema.to_table([{**ev("m1", 1, 7), "confusion": "{broken"}], "evaluation")
    assert D.latest_confusion(bad, reg, "scene") is None
