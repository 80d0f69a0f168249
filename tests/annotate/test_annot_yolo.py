"""YOLO datasets: Ultralytics accepts them without label warnings; split stability; board crops."""

from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest

from signscale import vocab
from signscale.annotate import convert as cv
from signscale.annotate import frames, yolo
from signscale.workspace import DatasetDir

W, H = 320, 240
ARROW_UV = np.array([[0.55, 0.3], [0.8, 0.3], [0.8, 0.75], [0.55, 0.75]])


def _scene(k: int, rng) -> tuple[np.ndarray, list[dict]]:
    """A photo with one board (blue, a white arrow on it), a column and an arm; native parts."""
    img = rng.integers(50, 80, size=(H, W, 3), dtype=np.uint8)
    x0, y0 = rng.uniform(30, 70), rng.uniform(15, 40)
    bw, bh = rng.uniform(120, 170), rng.uniform(60, 80)
    skew = rng.uniform(-12, 12)
    board = np.array([[x0, y0], [x0 + bw, y0 + skew], [x0 + bw - 3, y0 + bh + skew], [x0 + 2, y0 + bh]])
    col = np.array([[x0 + bw / 2 - 5, y0 + bh], [x0 + bw / 2 + 5, y0 + bh], [x0 + bw / 2 + 5, 241.0],
                    [x0 + bw / 2 - 5, 241.0]])  # 1 px past the bottom edge: inside the tolerance
    arm = np.array([[x0 + bw, y0 + 20], [W - 1.0, y0 + 18], [W - 1.0, y0 + 26], [x0 + bw, y0 + 27]])
    cv2.fillPoly(img, [np.round(col).astype(np.int32)], (140, 140, 140))
    cv2.fillPoly(img, [np.round(board).astype(np.int32)], (200, 80, 0))
    arrow_px = frames.board_to_image(ARROW_UV, board)
    cv2.fillPoly(img, [np.round(arrow_px).astype(np.int32)], (255, 255, 255))
    parts = [
        {"id": "b", "class": "board", "frame": "image", "quad": board.tolist(), "sign": "s0",
         **({"attributes": {"aspect": bw / bh}} if k % 2 else {})},
        {"id": "c", "class": "column", "frame": "image", "quad": col.tolist(), "occluded": k % 3 == 0},
        {"id": "m", "class": "arm", "frame": "image", "quad": arm.tolist()},
        # even scenes: arrow in the board frame; odd: the same arrow in pixels
        {"id": "ar", "class": "arrow", "frame": "board" if k % 2 == 0 else "image",
         "quad": (ARROW_UV if k % 2 == 0 else arrow_px).tolist(), **({"board": "b"} if k % 2 == 0 else {})},
    ]
    return img, parts


def _native_folder(root, ks):
    rng = np.random.default_rng(0)
    images = []
    (root / "images").mkdir(parents=True, exist_ok=True)
    for k in range(max(ks) + 1):
        img, parts = _scene(k, rng)
        if k in ks:
            cv2.imwrite(str(root / "images" / f"scene_{k:03d}.jpg"), img)
            images.append({"image": f"scene_{k:03d}.jpg", "width": W, "height": H, "parts": parts})
    (root / "annotations.json").write_text(json.dumps({"format": "signscale-native", "version": 1,
                                                       "images": images}))
    return root


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    base = tmp_path_factory.mktemp("yolo")
    src = _native_folder(base / "synth", list(range(12)))
    report = cv.convert(src, "native", base / "out")
    return base, report


def _pairs(dataset):
    for split in yolo.SPLITS:
        for img in sorted((dataset / "images" / split).glob("*.jpg")):
            yield split, img, dataset / "labels" / split / (img.stem + ".txt")


@pytest.mark.parametrize("name,keypoint,classes", [
    ("yolo_scene", False, vocab.SCENE_PARTS),
    ("yolo_scene_pose", True, vocab.SCENE_PARTS),
    ("yolo_board", False, vocab.BOARD_PARTS),
    ("yolo_structure", False, vocab.STRUCTURE_PARTS),
], ids=["scene", "scene-pose", "board", "structure"])
def test_ultralytics_accepts_labels_without_warnings(converted, name, keypoint, classes):
    pytest.importorskip("ultralytics")  # the `train` extra
    yaml = pytest.importorskip("yaml")
    from ultralytics.data.utils import verify_image_label

    base, report = converted
    assert report["invalid"] == [] and report["valid_parts"] == 48
    ds = getattr(DatasetDir(base / "out"), name)
    pairs = list(_pairs(ds))
    assert len(pairs) == 12
    n_inst = 0
    for _, img, lab in pairs:
        out = verify_image_label((str(img), str(lab), "", keypoint, len(classes), 4, 3, False))
        im_file, lb, shape, segments, kpts, nm, nf, ne, nc, msg = out
        assert (nm, nc, msg) == (0, 0, ""), msg
        if name == "yolo_board":
            assert max(shape) == 640
        elif name == "yolo_structure":
            assert shape == (384, 384)
        else:
            assert shape == (H, W)
        n_inst += len(lb)
        if keypoint:
            assert kpts.shape == (len(lb), 4, 3)
    assert n_inst == 12 * {"yolo_board": 1, "yolo_structure": 2}.get(name, 3)
    data = yaml.safe_load((ds / "data.yaml").read_text())
    assert data["path"] == str(ds.resolve())
    assert data["names"] == dict(enumerate(classes))
    assert data["train"] == "images/train"
    if keypoint:
        assert data["kpt_shape"] == [4, 3] and data["flip_idx"] == [1, 0, 3, 2]


@pytest.mark.parametrize("name,task", [("yolo_scene", "detect"), ("yolo_scene_pose", "pose"),
                                       ("yolo_board", "detect"), ("yolo_structure", "detect")],
                         ids=["scene", "scene-pose", "board", "structure"])
def test_ultralytics_dataset_builds_without_warnings(converted, name, task):
    pytest.importorskip("ultralytics")  # the `train` extra
    yaml = pytest.importorskip("yaml")
    from ultralytics.data.dataset import YOLODataset
    from ultralytics.utils import LOGGER

    base, _ = converted
    ds = getattr(DatasetDir(base / "out"), name)
    data = yaml.safe_load((ds / "data.yaml").read_text())
    data["channels"] = 3
    records: list[logging.LogRecord] = []
    handler = logging.Handler(level=logging.WARNING)
    handler.emit = records.append
    LOGGER.addHandler(handler)
    try:
        total = 0
        for split in yolo.SPLITS:
            folder = ds / "images" / split
            if not any(folder.iterdir()):
                continue
            d = YOLODataset(img_path=str(folder), data=data, task=task, imgsz=320, augment=False)
            total += len(d.labels)
            assert all(len(lb["cls"]) > 0 for lb in d.labels)
    finally:
        LOGGER.removeHandler(handler)
    assert total == 12
    assert [r.getMessage() for r in records] == []


def test_split_is_content_hash_and_stable_when_images_are_added(tmp_path):
    first = cv.convert(_native_folder(tmp_path / "a", list(range(10))), "native", tmp_path / "out_a")
    more = cv.convert(_native_folder(tmp_path / "b", list(range(30))), "native", tmp_path / "out_b")
    assert first["invalid"] == [] and more["invalid"] == []

    def where(out):
        ds = DatasetDir(out).yolo_scene
        return {img.name: split for split, img, _ in _pairs(ds)}

    a, b = where(tmp_path / "out_a"), where(tmp_path / "out_b")
    assert len(a) == 10 and len(b) == 30
    assert {k: b[k] for k in a} == a  # old images did not move
    from signscale.annotate.validate import sha256_file

    for name, split in b.items():
        assert split == yolo.split_of(sha256_file(tmp_path / "b" / "images" / name))
    assert len(set(b.values())) >= 2
    assert sum(first["per_split"][s]["images"] for s in yolo.SPLITS) == 10


@pytest.mark.parametrize("sha,split", [("00000000" + "0" * 56, "train"), ("00000007" + "f" * 56, "train"),
                                       ("00000008" + "0" * 56, "val"), ("00000009" + "0" * 56, "test"),
                                       ("0000000a" + "0" * 56, "train")], ids=["b0", "b7", "b8", "b9", "b10"])
def test_split_buckets(sha, split):
    assert yolo.split_of(sha) == split


def test_board_crops_show_the_board_and_label_the_arrow(converted):
    base, report = converted
    ds = DatasetDir(base / "out").yolo_board
    crops = json.loads((ds / "crops.json").read_text())
    assert len(crops) == 12 == report["datasets"]["board"]["crops"]
    for c in crops:
        img = cv2.imread(str(ds / c["crop"]))
        assert img.shape[:2] == (c["height"], c["width"]) and max(img.shape[:2]) == 640
        assert c["aspect_source"] in ("attribute", "estimated")
        lab = (ds / c["crop"].replace("images/", "labels/", 1)).with_suffix(".txt")
        (line,) = lab.read_text().splitlines()
        cls, cx, cy, bw, bh = (float(v) for v in line.split())
        assert cls == vocab.BOARD_PARTS.index("arrow")
        np.testing.assert_allclose([cx, cy, bw, bh], [0.675, 0.525, 0.25, 0.45], atol=1e-6)
        h, w = img.shape[:2]
        inner = img[int((cy - bh / 2) * h) + 4:int((cy + bh / 2) * h) - 4, int((cx - bw / 2) * w) + 4:
                    int((cx + bw / 2) * w) - 4]
        assert inner.mean(axis=(0, 1)).min() > 225  # white arrow inside its box
        left = img[int(0.3 * h):int(0.7 * h), int(0.08 * w):int(0.45 * w)]
        b, g, r = left.mean(axis=(0, 1))
        assert b > 170 and r < 40  # blue board elsewhere


def test_structure_windows_label_the_supports_where_they_are(converted):
    """Each structure label maps back (windows.json) to the column/arm box in the photo, clipped
    to the window, and the column's pixels in the crop are the column's grey."""
    base, report = converted
    ds = DatasetDir(base / "out").yolo_structure
    wins = json.loads((ds / "windows.json").read_text())
    assert len(wins) == 12 == report["datasets"]["structure"]["crops"]
    src = json.loads((base / "synth" / "annotations.json").read_text())
    parts = {im["image"]: {p["class"]: np.array(p["quad"]) for p in im["parts"]} for im in src["images"]}
    for w in wins:
        img = cv2.imread(str(ds / w["crop"]))
        lab = (ds / w["crop"].replace("images/", "labels/", 1)).with_suffix(".txt")
        labels = {vocab.STRUCTURE_PARTS[int(v[0])]: [float(t) * 384 for t in v[1:]]
                  for v in (line.split() for line in lab.read_text().splitlines())}
        assert set(labels) == {"column", "arm"}
        org, sc = np.array(w["origin"]), np.array(w["scale"])
        for part, (cx, cy, bw, bh) in labels.items():
            q = parts[w["image"]][part]
            lo = np.clip((q.min(axis=0) - org) * sc, 0, 384)
            hi = np.clip((q.max(axis=0) - org) * sc, 0, 384)
            np.testing.assert_allclose([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], [*lo, *hi], atol=1e-4)
        cx, cy, bw, bh = labels["column"]
        below = img[int(cy + bh / 2) - 8:int(cy + bh / 2) - 3, int(cx) - 1:int(cx) + 2]  # the column's foot
        assert np.abs(below.astype(int) - 140).max() < 30


def test_reconvert_replaces_stale_files(converted, tmp_path):
    base, _ = converted
    src = _native_folder(tmp_path / "few", [0, 1])
    out = tmp_path / "out"
    cv.convert(_native_folder(tmp_path / "many", list(range(6))), "native", out)
    cv.convert(src, "native", out)
    assert len(list(_pairs(DatasetDir(out).yolo_scene))) == 2
    assert not [p for p in (out / "yolo").iterdir() if p.name.startswith(".")]


def test_crop_names_never_collide_and_stay_short(tmp_path):
    # a.jpg and a.png (one stem), board ids "b 1" and "b/1" (one token), a 250-character image
    # name: before, crops overwrote each other (crops.json listing 5 crops of 3 files) and the
    # long name stopped the conversion with OSError (file name too long)
    rng = np.random.default_rng(3)
    root = tmp_path / "src"
    (root / "images").mkdir(parents=True)
    long = "x" * 246 + ".jpg"  # its crop <stem>__board-0.jpg: 259 bytes
    images = []
    for name, ids in (("a.jpg", ["b"]), ("a.png", ["b"]), ("c.jpg", ["b 1", "b/1"]), (long, ["board-0"])):
        img, parts = _scene(0, rng)
        cv2.imwrite(str(root / "images" / name), img)
        board = parts[0]
        board_parts = [{**board, "id": i, "sign": f"s-{i}"} for i in ids]
        images.append({"image": name, "width": W, "height": H, "parts": board_parts + parts[1:3]})
    (root / "annotations.json").write_text(json.dumps({"format": "signscale-native", "version": 1, "images": images}))
    report = cv.convert(root, "native", tmp_path / "out")
    for key, listing in (("board", "crops.json"), ("structure", "windows.json")):
        ds = DatasetDir(tmp_path / "out").yolo_board if key == "board" else DatasetDir(tmp_path / "out").yolo_structure
        crops = json.loads((ds / listing).read_text())
        files = sorted(p.relative_to(ds).as_posix() for p in (ds / "images").rglob("*.jpg"))
        assert len(crops) == 5 == report["datasets"][key]["crops"] == len(files), (key, files)
        assert sorted(c["crop"] for c in crops) == files
        assert {(c["image"], c["board_id"]) for c in crops} == {
            ("a.jpg", "b"), ("a.png", "b"), ("c.jpg", "b 1"), ("c.jpg", "b/1"), (long, "board-0")}
        assert all(len(f.rsplit("/", 1)[-1].encode()) <= 215 for f in files)
        labels = sorted(p for p in (ds / "labels").rglob("*.txt"))
        assert len(labels) == 5


def test_dataset_folders_get_the_usual_mode_not_mkdtemps_0700(converted):
    import os

    base, _ = converted
    umask = os.umask(0o022)
    os.umask(umask)
    for d in (DatasetDir(base / "out").yolo_scene, DatasetDir(base / "out").yolo_board):
        assert d.stat().st_mode & 0o777 == 0o777 & ~umask, oct(d.stat().st_mode)
