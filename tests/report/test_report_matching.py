"""Annotations vs detections: findings, mistakes ranking, per-image scores, confusion."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from signscale.report import matching as M

GT_BOX = (100.0, 100.0, 200.0, 150.0)


def gt(rows):
    return pd.DataFrame([{"image": im, "part_id": pid, "part": cls, "x1": b[0], "y1": b[1], "x2": b[2], "y2": b[3]}
                         for im, pid, cls, b in rows])


def det(rows, frame="image"):
    return pd.DataFrame([{"image": im, "det_id": did, "stage": "scene", "part": cls, "confidence": c,
                          "x1": b[0], "y1": b[1], "x2": b[2], "y2": b[3], "quad": None, "frame": frame,
                          "model_id": None} for im, did, cls, c, b in rows])


def shifted(b, dx):
    return (b[0] + dx, b[1], b[2] + dx, b[3])


@pytest.mark.parametrize("gts, dets, expected", [
    ([("a", "p1", "board", GT_BOX)], [("a", "d1", "board", 0.9, shifted(GT_BOX, 5))], {"ok"}),
    ([("a", "p1", "board", GT_BOX)], [], {"spurious"}),
    ([], [("a", "d1", "arrow", 0.8, GT_BOX)], {"missing"}),
    ([], [("a", "d1", "arrow", 0.3, GT_BOX)], {"low_conf"}),
    ([], [("a", "d1", "arrow", 0.1, GT_BOX)], set()),  # below the considered confidence
    ([("a", "p1", "board", GT_BOX)], [("a", "d1", "board", 0.9, shifted(GT_BOX, 60))], {"misplaced"}),
    ([("a", "p1", "arrow", GT_BOX)], [("a", "d1", "text_line", 0.7, GT_BOX)], {"mislabelled"}),
    ([("a", "p1", "board", GT_BOX)], [("b", "d1", "board", 0.9, GT_BOX)], {"spurious", "missing"}),
], ids=["match", "nothing-detected", "unannotated-confident", "unannotated-weak", "below-conf", "shifted",
        "other-class", "other-image"])
def test_finding_kinds(gts, dets, expected):
    f, problems = M.find(gt(gts) if gts else gt([]).reindex(columns=["image", "part_id", "part", "x1", "y1", "x2", "y2"]),
                         det(dets) if dets else det([]).reindex(columns=["image", "det_id", "stage", "part",
                                                                         "confidence", "x1", "y1", "x2", "y2",
                                                                         "quad", "frame", "model_id"]))
    assert set(f["kind"]) == expected
    assert problems == []


def test_each_object_in_exactly_one_finding():
    rng = np.random.default_rng(3)
    g, d = [], []
    for i in range(40):
        x, y = rng.uniform(0, 500, 2)
        b = (x, y, x + rng.uniform(10, 80), y + rng.uniform(10, 80))
        g.append(("im", f"p{i}", str(rng.choice(["arrow", "board"])), b))
        if rng.random() < 0.8:
            d.append(("im", f"d{i}", str(rng.choice(["arrow", "board"])), float(rng.uniform(0.2, 1)),
                      shifted(b, float(rng.normal(0, 10)))))
    f, _ = M.find(gt(g), det(d))
    parts = f["part_id"].dropna()
    dets = f["det_id"].dropna()
    assert parts.is_unique and set(parts) == {p[1] for p in g}
    assert dets.is_unique and set(dets) == {x[1] for x in d if x[3] >= 0.25}


def test_mistakes_ranked_and_scored():
    g = [("a", "p1", "board", GT_BOX), ("a", "p2", "arrow", (300, 300, 340, 340))]
    d = [("a", "d1", "text_line", 0.95, GT_BOX), ("a", "d2", "arrow", 0.6, shifted((300, 300, 340, 340), 25)),
         ("a", "d3", "board", 0.7, (10, 10, 60, 60))]
    f, _ = M.find(gt(g), det(d))
    m = M.mistakes(f)
    assert list(m["kind"]) == ["mislabelled", "missing", "misplaced"]
    assert m["score"].is_monotonic_decreasing
    mis = m[m["kind"] == "misplaced"].iloc[0]
    assert mis["score"] == pytest.approx(0.6 * (1 - mis["iou"]))
    assert "ok" not in set(m["kind"])


def test_board_frame_detections_skipped_with_problem():
    d = det([("a", "d1", "arrow", 0.9, (0.1, 0.1, 0.3, 0.3))], frame="board")
    f, problems = M.find(gt([("a", "p1", "arrow", GT_BOX)]), d)
    assert set(f["kind"]) == {"spurious"}
    assert problems and "board-frame" in problems[0]


@pytest.mark.parametrize("dets, f1", [
    ([("a", "d1", "board", 0.9, GT_BOX)], 1.0),
    ([], 0.0),
    ([("a", "d1", "board", 0.9, GT_BOX), ("a", "d2", "arrow", 0.9, (0, 0, 20, 20))], 2 / 3),
], ids=["perfect", "all-missed", "one-extra"])
def test_image_scores(dets, f1):
    cols = ["image", "det_id", "stage", "part", "confidence", "x1", "y1", "x2", "y2", "quad", "frame", "model_id"]
    f, _ = M.find(gt([("a", "p1", "board", GT_BOX)]), det(dets) if dets else pd.DataFrame(columns=cols))
    s = M.image_scores(f)
    assert s.loc[0, "f1"] == pytest.approx(f1)
    assert s.loc[0, "error"] == pytest.approx(1 - f1)


def test_confusion_counts_every_object():
    g = [("a", "p1", "board", GT_BOX), ("a", "p2", "arrow", (300, 300, 340, 340)), ("a", "p3", "arrow", (0, 0, 5, 5))]
    d = [("a", "d1", "board", 0.9, GT_BOX), ("a", "d2", "text_line", 0.9, (300, 300, 340, 340)),
         ("a", "d3", "board", 0.9, (600, 600, 650, 650))]
    f, _ = M.find(gt(g), det(d))
    labels = ["board", "arrow", "text_line"]
    m = M.confusion(f, labels)
    bg = len(labels)
    assert m[0, 0] == 1  # board matched
    assert m[2, 1] == 1  # arrow detected as text_line
    assert m[bg, 1] == 1  # arrow missed
    assert m[0, bg] == 1  # extra board
    assert m.sum() == 4


@pytest.mark.parametrize("n_found, expected", [(3, 0.75), (1, 0.25), (0, 0.0)], ids=["reliable", "weak", "blind"])
def test_spurious_score_weighted_by_class_recall(n_found, expected):
    boxes = [(100.0 * i, 0.0, 100.0 * i + 50, 50.0) for i in range(4)]
    g = [("a", f"p{i}", "arrow", b) for i, b in enumerate(boxes)]
    d = [("a", f"d{i}", "arrow", 0.9, boxes[i]) for i in range(n_found)]
    cols = ["image", "det_id", "stage", "part", "confidence", "x1", "y1", "x2", "y2", "quad", "frame", "model_id"]
    f, _ = M.find(gt(g), det(d) if d else pd.DataFrame(columns=cols))
    sp = f[f["kind"] == "spurious"]
    assert len(sp) == 4 - n_found
    assert sp["score"].tolist() == pytest.approx([expected] * len(sp))  # recall × (1 − IoU 0)
