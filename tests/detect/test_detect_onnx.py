"""ONNX inference: letterbox, NMS, decode, equivalence with Ultralytics, two-stage grouping."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from signscale.detect.onnx import (Detection, Detector, ModelError, TwoStageConfig, board_aspect, decode,
                                   detect_sign_parts, letterbox, load_detectors, nms)


@pytest.mark.parametrize("shape,size", [((120, 160), (64, 64)), ((64, 128), (320, 320)), ((480, 640), (640, 640)),
                                        ((37, 91), (96, 64)), ((1, 300), (64, 64))],
                         ids=["landscape-down", "wide-up", "same", "odd-rect", "thin"])
def test_letterbox_matches_ultralytics(shape, size):
    from ultralytics.data.augment import LetterBox

    img = np.random.default_rng(0).integers(0, 255, (*shape, 3), dtype=np.uint8)
    ours, lb = letterbox(img, size)
    theirs = LetterBox(size, auto=False, stride=32)(image=img)
    assert ours.shape == theirs.shape
    assert np.array_equal(ours, theirs)
    assert lb.orig_shape == shape


@pytest.mark.parametrize("boxes,scores,iou,expect", [
    ([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], [0.9, 0.8, 0.7], 0.5, [0, 2]),
    ([[0, 0, 10, 10], [1, 1, 11, 11]], [0.8, 0.9], 0.5, [1]),
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 0.5, [0, 1]),  # IoU 1/3 is kept
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 0.3, [0]),
    ([], [], 0.5, []),
], ids=["overlap-suppressed", "higher-second", "low-iou-kept", "strict-iou", "empty"])
def test_nms(boxes, scores, iou, expect):
    keep = nms(np.array(boxes, float).reshape(-1, 4), np.array(scores, float), iou)
    assert keep.tolist() == expect


@pytest.mark.parametrize("boxes,cover,expect", [
    # a thin arm box and its copy shifted across it by 40 % of its height: IoU 0.43, cover 0.6
    ([[0, 0, 100, 10], [0, 4, 100, 14]], None, [0, 1]),
    ([[0, 0, 100, 10], [0, 4, 100, 14]], 0.3, [0]),
    ([[0, 0, 100, 10], [0, 4, 100, 14]], 0.7, [0, 1]),
    # a short box lying inside a long one (IoU 0.2): the same column cut short
    ([[0, 0, 10, 100], [0, 40, 10, 60]], 0.3, [0]),
    # two arms one above the other, apart: kept whatever the cover
    ([[0, 0, 100, 10], [0, 30, 100, 40]], 0.01, [0, 1]),
    # a wide box over two thin posts (12 of its 100 px each): not the same thin object, all kept
    ([[0, 0, 100, 200], [0, 0, 12, 200], [88, 0, 100, 200]], 0.3, [0, 1, 2]),
], ids=["iou-only-keeps-shifted", "cover-drops-shifted", "cover-above-overlap", "inside", "apart", "wide-over-thin"])
def test_nms_cover(boxes, cover, expect):
    keep = nms(np.array(boxes, float), np.linspace(0.9, 0.7, len(boxes)), 0.5, cover)
    assert keep.tolist() == expect


def test_box_cover():
    from signscale.detect.onnx import box_cover

    got = box_cover(np.array([[0, 0, 10, 10]], float), np.array([[2, 2, 4, 4], [5, 0, 15, 10], [20, 20, 30, 30],
                                                                 [3, 3, 3, 9]], float))
    np.testing.assert_allclose(got, [[1.0, 0.5, 0.0, 0.0]])  # inside, half, apart, empty box


def test_decode_class_aware_and_keypoints():
    # two identical boxes of different classes both survive; keypoints travel with their box
    nc, nk = 2, 4
    out = np.zeros((4 + nc + nk * 3, 3), np.float32)
    out[:4, 0] = out[:4, 1] = [50, 50, 20, 20]
    out[:4, 2] = [10, 10, 4, 4]
    out[4, 0], out[5, 1], out[4, 2] = 0.9, 0.8, 0.1
    out[6:, 0] = np.arange(12)
    rows = decode(out, nc, nk, conf=0.25, iou=0.5)
    assert rows.shape == (2, 6 + 12)
    assert rows[:, 5].tolist() == [0, 1]
    assert np.allclose(rows[0, :4], [40, 40, 60, 60])
    assert np.allclose(rows[0, 6:], np.arange(12))


@pytest.mark.parametrize("shape", [(5, 10), (3, 4, 5)], ids=["wrong-rows", "wrong-ndim"])
def test_decode_rejects_bad_output(shape):
    with pytest.raises(ModelError, match="unexpected network output shape"):
        decode(np.zeros(shape, np.float32), nc=3, nk=4)


@pytest.mark.parametrize("content", [None, b"not an onnx file"], ids=["missing", "garbage"])
def test_load_rejects_bad_files(tmp_path, content):
    p = tmp_path / "m.onnx"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(ModelError, match="m.onnx"):
        Detector.load(p)


def test_load_detectors_requires_scene(tmp_path):
    with pytest.raises(ModelError, match="no scene.onnx"):
        load_detectors(tmp_path)


@pytest.mark.parametrize("image", [np.zeros((10, 10), np.uint8), np.zeros((10, 10, 3), np.float32)],
                         ids=["grey", "float"])
def test_predict_rejects_bad_images(trained, image):
    out, _ = trained
    det = Detector.load(out / "board.onnx")
    with pytest.raises(ValueError, match="expected"):
        det.predict(image)


@pytest.mark.parametrize("stage", ["scene", "board"])
def test_same_detections_as_ultralytics_onnx(trained, toy_ds, stage):
    from ultralytics import YOLO

    out, _ = trained
    path = out / f"{stage}.onnx"
    det = Detector.load(path)
    folder = toy_ds.yolo_scene_pose if stage == "scene" else toy_ds.yolo_board
    compared = 0
    for img_path in sorted((folder / "images" / "val").glob("*.png")):
        img = cv2.imread(str(img_path))
        ours = det.predict(img, conf=0.001, iou=0.7)
        r = YOLO(str(path), task=det.task).predict(img, conf=0.001, iou=0.7, imgsz=det.imgsz, verbose=False)[0]
        boxes, confs, cls = r.boxes.xyxy.numpy(), r.boxes.conf.numpy(), r.boxes.cls.numpy().astype(int)
        assert len(ours) == len(boxes)
        for i, d in enumerate(ours):
            assert d.class_id == cls[i]
            assert abs(d.confidence - confs[i]) < 1e-4
            assert np.abs(d.box - boxes[i]).max() <= 1.0
            if stage == "scene":
                assert np.abs(d.keypoints - r.keypoints.xy.numpy()[i]).max() <= 1.0
            compared += 1
    assert compared > 0


def test_onnx_module_imports_neither_torch_nor_ultralytics(trained, toy_ds):
    out, _ = trained
    img = next((toy_ds.yolo_scene_pose / "images" / "val").glob("*.png"))
    code = (
        "import sys, cv2\n"
        "from signscale.detect.onnx import load_detectors, detect_sign_parts\n"
        f"st = load_detectors({str(out)!r})\n"
        "assert st.structure is not None\n"
        f"detect_sign_parts(cv2.imread({str(img)!r}), st.scene, st.board, None, st.structure)\n"
        "bad = [m for m in ('torch', 'ultralytics', 'torchvision') if m in sys.modules]\n"
        "print('LOADED', bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


class FakeDetector:
    """A stand-in with Detector's predict() API returning fixed detections."""

    def __init__(self, dets, imgsz=(64, 64)):
        self.dets, self.imgsz, self.calls = dets, imgsz, []

    def predict(self, image, conf=0.25, iou=0.7):
        self.calls.append(image.shape)
        return [d for d in self.dets if d.confidence >= conf]


def _det(part, cid, conf, box, kp=None):
    return Detection(part, cid, conf, np.array(box, float), None if kp is None else np.array(kp, float),
                     None if kp is None else np.ones(4))


@pytest.mark.parametrize("case", ["grouping", "far-column", "no-board", "bad-keypoints"])
def test_detect_sign_parts(case):
    img = np.zeros((200, 400, 3), np.uint8)
    board_kp = [[100, 50], [300, 50], [300, 100], [100, 100]]
    dets = {
        "grouping": [_det("board", 0, 0.9, [100, 50, 300, 100], board_kp), _det("column", 1, 0.8, [310, 40, 320, 190]),
                     _det("arm", 2, 0.7, [200, 40, 310, 48])],
        "far-column": [_det("board", 0, 0.9, [100, 50, 120, 60], [[100, 50], [120, 50], [120, 60], [100, 60]]),
                       _det("column", 1, 0.8, [390, 150, 399, 199])],
        "no-board": [_det("column", 1, 0.8, [310, 40, 320, 190])],
        "bad-keypoints": [_det("board", 0, 0.9, [100, 50, 300, 100], [[100, 50], [300, 100], [300, 50], [100, 100]])],
    }[case]
    scene = FakeDetector(dets)
    # a board-stage box covering the left half of a 64 x 16 crop (aspect 4:1 → long side 64)
    board = FakeDetector([_det("arrow", 0, 0.6, [0, 0, 32, 16])])
    signs = detect_sign_parts(img, scene, board, TwoStageConfig())
    if case == "no-board":
        assert signs == [] and board.calls == []
        return
    assert len(signs) == 1
    s = signs[0]
    if case == "grouping":
        assert s.board.attributes["quad_source"] == "keypoints"
        assert np.allclose(s.board.quad, board_kp)
        assert sorted(p.part for p in s.parts if p.frame == "image") == ["arm", "column"]
        assert board.calls == [(16, 64, 3)]
        arrow = next(p for p in s.parts if p.part == "arrow")
        assert arrow.frame == "board"
        assert np.allclose(arrow.quad, [[0, 0], [0.5, 0], [0.5, 1], [0, 1]])
    elif case == "far-column":
        assert [p.part for p in s.parts if p.frame == "image"] == []
    elif case == "bad-keypoints":  # self-intersecting corner order → fall back to the box
        assert s.board.attributes["quad_source"] == "box"
        assert np.allclose(s.board.quad, [[100, 50], [300, 50], [300, 100], [100, 100]])


@pytest.mark.parametrize("quad,aspect", [([[0, 0], [40, 0], [40, 10], [0, 10]], 4.0),
                                         ([[0, 0], [10, 0], [10, 20], [0, 20]], 0.5),
                                         ([[0, 0], [30, 5], [30, 15], [0, 20]], 30.41 / 15)],
                         ids=["wide", "tall", "perspective"])
def test_board_aspect(quad, aspect):
    assert board_aspect(np.array(quad, float)) == pytest.approx(aspect, rel=1e-3)


def test_structure_stage_supports_replace_the_scene_stage_ones():
    """With a structure model, columns/arms come from the window around each board, mapped back
    to photo pixels; the same column seen from two boards' windows is kept once."""
    from signscale.geometry.window import structure_window

    img = np.zeros((400, 800, 3), np.uint8)
    boards = [_det("board", 0, 0.9, [100, 50, 200, 100], [[100, 50], [200, 50], [200, 100], [100, 100]]),
              _det("board", 0, 0.9, [210, 50, 300, 100], [[210, 50], [300, 50], [300, 100], [210, 100]])]
    scene = FakeDetector(boards + [_det("column", 1, 0.9, [600, 10, 610, 390])])  # ignored: structure given
    col_photo = np.array([305.0, 40.0, 315.0, 380.0])

    class WindowDetector(FakeDetector):
        """Finds the photo-space column wherever it falls in the window it is shown."""

        def __init__(self):
            super().__init__([], imgsz=(96, 96))
            self.wins = [structure_window(img, b.box, 96)[1] for b in boards]

        def predict(self, image, conf=0.25, iou=0.7):
            win = self.wins[len(self.calls)]
            self.calls.append(image.shape)
            return [_det("column", 0, 0.8 - 0.1 * len(self.calls), win.boxes_to_crop(col_photo)[0]),
                    _det("arm", 1, 0.6, win.boxes_to_crop([150, 42, 305, 48])[0])]

    structure = WindowDetector()
    signs = detect_sign_parts(img, scene, None, TwoStageConfig(refine_corners=False), structure)
    assert structure.calls == [(96, 96, 3), (96, 96, 3)]
    supports = [p for s in signs for p in s.parts]
    assert sorted(p.part for p in supports) == ["arm", "column"]  # duplicates from the 2 windows merged
    col = next(p for p in supports if p.part == "column")
    np.testing.assert_allclose(col.attributes["box"], col_photo, atol=1e-6)
    assert col.confidence == pytest.approx(0.7)  # the higher-scoring of the two views
    # one arm boxed twice in a window, the copies offset across it (IoU 0.33, below the NMS's
    # 0.5): kept once, the higher-scoring box; a second arm below it stays
    win0 = structure.wins[0]

    class TwiceBoxed(FakeDetector):
        def predict(self, image, conf=0.25, iou=0.7):
            self.calls.append(image.shape)
            return [_det("arm", 1, 0.5, win0.boxes_to_crop([150, 40, 300, 46])[0]),
                    _det("arm", 1, 0.6, win0.boxes_to_crop([150, 43, 300, 49])[0]),
                    _det("arm", 1, 0.4, win0.boxes_to_crop([150, 80, 300, 86])[0])]

    from signscale.detect.onnx import structure_supports

    twice = TwiceBoxed([], imgsz=(96, 96))
    got = structure_supports(img, [boards[0].box], twice)
    assert sorted(round(d.confidence, 2) for d in got) == [0.4, 0.6]
    assert len(structure_supports(img, [boards[0].box], twice, merge_cover=None)) == 3  # IoU alone keeps both copies
    # without the structure model, the scene model's column is used (and joins no board: too far)
    plain = detect_sign_parts(img, scene, None, TwoStageConfig(refine_corners=False))
    assert [p.part for s in plain for p in s.parts] == []


def test_shipped_models_are_the_ones_their_provenance_describes(shipped_models):
    """data/models/provenance.json names, per stage, exactly one shipped model, and its registry
    row's model.onnx hash is the file in data/models (so the README's recipe made that file)."""
    import hashlib
    import json

    rows = json.loads((shipped_models / "provenance.json").read_text())
    shipped = [r for r in rows if r["shipped"]]
    assert sorted(r["stage"] for r in shipped) == ["board", "scene", "structure"]
    for r in shipped:
        digest = hashlib.sha256((shipped_models / f"{r['stage']}.onnx").read_bytes()).hexdigest()
        assert r["files"][f"{r['model_id']}/model.onnx"] == digest, r["model_id"]
        assert r["parent_model"] is None or any(p["model_id"] == r["parent_model"] for p in rows)
