"""Annotation statistics: image-frame boxes, counts, co-occurrence, perceptual hash, leakage."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from signscale import schema
from signscale.report import annotations as A

BOARD = [100.0, 50.0, 300.0, 50.0, 300.0, 150.0, 100.0, 150.0]


def row(image, part_id, part, quad, frame="image", board_id=None, src="cvat", occluded=False):
    return {"image": image, "width": 400, "height": 300, "part_id": part_id, "sign_id": "s", "part": part,
            "frame": frame, "board_id": board_id, "quad": quad, "occluded": occluded, "attributes": None,
            "source_format": src}


def table(rows):
    return schema.to_table(rows, "annotations")


@pytest.mark.parametrize("uv, expected", [
    ([0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0], (100.0, 50.0, 300.0, 150.0)),
    ([0.5, 0.5, 1.0, 0.5, 1.0, 1.0, 0.5, 1.0], (200.0, 100.0, 300.0, 150.0)),
    ([0.1, 0.2, 0.3, 0.2, 0.3, 0.4, 0.1, 0.4], (120.0, 70.0, 160.0, 90.0)),
], ids=["whole-board", "quarter", "inner"])
def test_board_frame_parts_mapped_through_board(uv, expected):
    t = table([row("a.jpg", "b", "board", BOARD), row("a.jpg", "x", "arrow", uv, "board", "b")])
    boxes, problems = A.image_boxes(t)
    assert problems == []
    got = boxes.loc[boxes["part_id"] == "x", ["x1", "y1", "x2", "y2"]].to_numpy()[0]
    np.testing.assert_allclose(got, expected, atol=1e-6)


@pytest.mark.parametrize("board_id", ["nope", None], ids=["unknown-board", "no-board-id"])
def test_board_frame_part_without_board_is_reported(board_id):
    t = table([row("a.jpg", "b", "board", BOARD), row("a.jpg", "x", "arrow", [0, 0, 1, 0, 1, 1, 0, 1], "board", board_id)])
    boxes, problems = A.image_boxes(t)
    assert list(boxes["part_id"]) == ["b"]
    assert len(problems) == 1 and "'x'" in problems[0] and "a.jpg" in problems[0]


def test_box_geometry_columns():
    boxes, _ = A.image_boxes(table([row("a.jpg", "b", "board", BOARD)]))
    r = boxes.iloc[0]
    assert (r["bw"], r["bh"]) == (200.0, 100.0)
    assert r["aspect"] == pytest.approx(2.0)
    assert r["rel_size"] == pytest.approx(np.sqrt(200 * 100 / (400 * 300)))


def test_counts_per_class_split_source():
    t = table([row("a.jpg", "b", "board", BOARD), row("a.jpg", "c", "column", BOARD, occluded=True),
               row("b.jpg", "b", "board", BOARD, src="labelme"), row("z.jpg", "b", "board", BOARD)])
    c = A.counts(t, {"a.jpg": "train", "b.jpg": "test"})
    assert (c["images"], c["parts"], c["occluded"]) == (3, 4, 1)
    assert c["per_class"]["board"] == {"parts": 3, "images": 3}
    assert c["per_split"]["train"]["parts"]["column"] == 1
    assert c["per_split"]["test"]["images"] == 1
    assert c["per_split"]["unknown"]["images"] == 1  # z.jpg has no readable file
    assert c["per_source"] == {"cvat": {"images": 2, "parts": 3}, "labelme": {"images": 1, "parts": 1}}


def test_cooccurrence():
    t = table([row("a.jpg", "b", "board", BOARD), row("a.jpg", "c", "column", BOARD),
               row("a.jpg", "c2", "column", BOARD), row("b.jpg", "b", "board", BOARD)])
    labels, m = A.cooccurrence(t)
    assert labels == ["board", "column"]
    assert m.tolist() == [[2, 1], [1, 1]]


def test_invalid_summary():
    inv = schema.to_table([{"file": "f.json", "image": "a.jpg", "part_id": "p", "error": "out_of_bounds", "message": "m"},
                           {"file": "f.json", "image": "b.jpg", "part_id": None, "error": "missing_image", "message": "m"},
                           {"file": "g.xml", "image": "c.jpg", "part_id": "q", "error": "out_of_bounds", "message": "m"}],
                          "invalid")
    s = A.invalid_summary(inv)
    assert s == {"n": 3, "by_error": {"out_of_bounds": 2, "missing_image": 1}, "by_file": {"f.json": 2, "g.xml": 1}}
    assert A.invalid_summary(None)["n"] == 0


def _scene(seed):
    rng = np.random.default_rng(seed)
    img = np.full((120, 160, 3), 90, np.uint8)
    for _ in range(6):
        x, y = rng.integers(0, 140), rng.integers(0, 100)
        cv2.rectangle(img, (int(x), int(y)), (int(x + rng.integers(10, 40)), int(y + rng.integers(10, 40))),
                      tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
    return img


@pytest.mark.parametrize("transform, near", [
    (lambda im: im.copy(), True),
    (lambda im: np.clip(im.astype(int) + 6, 0, 255).astype(np.uint8), True),
    (lambda im: cv2.resize(cv2.resize(im, (80, 60)), (160, 120)), True),
    (lambda im: _scene(99), False),
    (lambda im: np.ascontiguousarray(im[:, ::-1]), False),
], ids=["identical", "brighter", "rescaled", "other-scene", "mirrored"])
def test_phash_distance(transform, near):
    a = _scene(1)
    d = bin(A.phash(a) ^ A.phash(transform(a))).count("1")
    assert (d <= 6) == near, d


def test_phash_refuses_empty():
    with pytest.raises(ValueError):
        A.phash(np.zeros((0, 0, 3), np.uint8))


def test_near_duplicates_cross_split_first():
    h = {"a": 0b1111, "b": 0b1110, "c": 0b1111 << 40, "d": (0b1111 << 40) | 1, "e": 2 ** 63 - 1}
    splits = {"a": "train", "b": "test", "c": "train", "d": "train", "e": "val"}
    d = A.near_duplicates(h, splits, max_distance=2, block=2)  # small block: exercises the blocking
    assert list(zip(d["image_a"], d["image_b"], d["cross_split"])) == [("a", "b", True), ("c", "d", False)]
    assert list(d["distance"]) == [1, 1]


def test_hash_images_reports_unreadable():
    def load(name):
        if name == "bad":
            raise OSError("cannot decode")
        return _scene(2)
    hashes, problems = A.hash_images(["ok", "bad"], load)
    assert set(hashes) == {"ok"} and "bad" in problems[0]
