"""Tiny procedural YOLO datasets for tests and smoke runs of the detector code.

Not a substitute for the synthetic-scene renderer (``signscale synth``): the pictures are flat
shapes (a blue perspective quad for the board, grey bars for column and arm; white bars,
blue squares and a green panel on a board crop), just enough for a detector to train for a
few iterations, export and be evaluated.

Layout written by :func:`make_toy_dataset` (the same as the annotation converter's)::

    <root>/yolo/scene_pose/data.yaml    pose, kpt_shape [4, 3], flip_idx [1, 0, 3, 2]
    <root>/yolo/scene_pose/images/{train,val,test}/*.png
    <root>/yolo/scene_pose/labels/{train,val,test}/*.txt
    <root>/yolo/board/data.yaml         detect
    <root>/yolo/board/images/...  labels/...
    <root>/yolo/structure/data.yaml     detect (column, arm in the board's structure window)
    <root>/yolo/structure/images/...  labels/...

Scene labels: ``cls cx cy w h x1 y1 v1 ... x4 y4 v4`` normalised to the image, keypoints the
board corners TL, TR, BR, BL (columns and arms: their box corners). Board labels:
``cls cx cy w h``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..schema import atomic_write_text
from ..vocab import BOARD_PARTS, SCENE_PARTS, STRUCTURE_PARTS
from ..workspace import DatasetDir

SPLITS = ("train", "val", "test")


def _yaml(root: Path, names: tuple[str, ...], pose: bool) -> str:
    lines = [f"path: {root.resolve()}", "train: images/train", "val: images/val", "test: images/test", "names:"]
    lines += [f"  {i}: {n}" for i, n in enumerate(names)]
    if pose:
        lines += ["kpt_shape: [4, 3]", "flip_idx: [1, 0, 3, 2]"]
    return "\n".join(lines) + "\n"


def _norm_box(pts: np.ndarray, w: int, h: int) -> list[float]:
    x1, y1 = pts.min(axis=0)
    x2, y2 = pts.max(axis=0)
    x1, x2 = np.clip([x1, x2], 0, w)
    y1, y2 = np.clip([y1, y2], 0, h)
    return [(x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h]


def toy_scene(rng: np.random.Generator, size: tuple[int, int] = (160, 120)) -> tuple[np.ndarray, list[str], np.ndarray]:
    """One scene image (BGR), its pose label lines and the board quad (TL, TR, BR, BL px)."""
    w, h = size
    img = np.empty((h, w, 3), np.uint8)
    img[:] = rng.integers(90, 200, 3)
    img[int(h * 0.7):] = rng.integers(40, 90)  # road
    bw, bh = rng.uniform(0.35, 0.55) * w, rng.uniform(0.22, 0.32) * h
    x0, y0 = rng.uniform(0.2 * w, 0.75 * w - bw), rng.uniform(0.08 * h, 0.2 * h)
    skew = rng.uniform(-0.12, 0.12) * bh
    quad = np.array([[x0, y0 + skew], [x0 + bw, y0 - skew], [x0 + bw, y0 + bh + skew * 0.5],
                     [x0, y0 + bh - skew * 0.5]], float)
    col_x = x0 + bw + rng.uniform(0.05, 0.1) * w
    col_w = max(3.0, 0.025 * w)
    column = np.array([[col_x, y0 - 0.02 * h], [col_x + col_w, y0 - 0.02 * h], [col_x + col_w, 0.75 * h],
                       [col_x, 0.75 * h]])
    arm = np.array([[x0 + bw * 0.3, y0 - 0.04 * h], [col_x, y0 - 0.04 * h], [col_x, y0 - 0.01 * h],
                    [x0 + bw * 0.3, y0 - 0.01 * h]])
    grey = (150, 150, 150)
    cv2.fillConvexPoly(img, np.round(column).astype(np.int32), grey)
    cv2.fillConvexPoly(img, np.round(arm).astype(np.int32), grey)
    cv2.fillConvexPoly(img, np.round(quad).astype(np.int32), (160, 60, 20))
    cv2.polylines(img, [np.round(quad).astype(np.int32)], True, (255, 255, 255), 1)
    lines = []
    for cls, pts in ((0, quad), (1, column), (2, arm)):
        kp = " ".join(f"{x / w:.6f} {y / h:.6f} 2" for x, y in np.clip(pts, 0, [w, h]))
        lines.append(f"{cls} " + " ".join(f"{v:.6f}" for v in _norm_box(pts, w, h)) + " " + kp)
    return img, lines, quad


def toy_board(rng: np.random.Generator, size: tuple[int, int] = (128, 64)) -> tuple[np.ndarray, list[str]]:
    """One rectified board crop (BGR) and its detect label lines."""
    w, h = size
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (160, 60, 20)
    lines = []

    def put(cls: int, x1: float, y1: float, x2: float, y2: float, colour) -> None:
        cv2.rectangle(img, (int(x1), int(y1)), (int(x2), int(y2)), colour, -1)
        pts = np.array([[x1, y1], [x2, y2]])
        lines.append(f"{cls} " + " ".join(f"{v:.6f}" for v in _norm_box(pts, w, h)))

    ax = rng.uniform(0.05, 0.2) * w
    put(0, ax, 0.15 * h, ax + 0.08 * w, 0.85 * h, (255, 255, 255))  # arrow shaft
    sx = rng.uniform(0.3, 0.45) * w
    put(1, sx, 0.1 * h, sx + 0.2 * h, 0.3 * h, (255, 255, 255))  # route shield
    cv2.rectangle(img, (int(sx + 3), int(0.1 * h + 3)), (int(sx + 0.2 * h - 3), int(0.3 * h - 3)), (120, 40, 10), -1)
    tx = rng.uniform(0.3, 0.4) * w
    put(2, tx, 0.5 * h, tx + 0.4 * w, 0.62 * h, (235, 235, 235))  # text line
    put(3, 0.75 * w, 0.7 * h, 0.97 * w, 0.95 * h, (40, 140, 40))  # sub panel
    return img, lines


def toy_structure(rng: np.random.Generator, scene_size: tuple[int, int] = (160, 120), size: int = 64
                  ) -> tuple[np.ndarray, list[str]]:
    """One structure window (BGR, ``size`` px) cut around a toy scene's board, and its labels."""
    from ..geometry.window import structure_window

    img, lines, quad = toy_scene(rng, scene_size)
    w, h = scene_size
    crop, win = structure_window(img, (*quad.min(axis=0), *quad.max(axis=0)), size)
    out = []
    for line in lines:
        v = line.split()
        cls = int(v[0])
        if cls == 0:
            continue
        cx, cy, bw, bh = (float(t) for t in v[1:5])
        box = np.array([[(cx - bw / 2) * w, (cy - bh / 2) * h], [(cx + bw / 2) * w, (cy + bh / 2) * h]])
        out.append(f"{cls - 1} " + " ".join(f"{t:.6f}" for t in _norm_box(win.to_crop(box), size, size)))
    return crop, out


def make_toy_dataset(root: str | Path, n: dict[str, int] | None = None, seed: int = 0,
                     scene_size: tuple[int, int] = (160, 120), board_size: tuple[int, int] = (128, 64)) -> DatasetDir:
    """Write a toy dataset folder (see module docstring) and return its :class:`DatasetDir`.

    Args:
        n: images per split, default ``{"train": 8, "val": 4, "test": 4}``.
    """
    ds = DatasetDir(Path(root))
    n = n or {"train": 8, "val": 4, "test": 4}
    rng = np.random.default_rng(seed)
    for stage_root, names, pose in ((ds.yolo_scene_pose, SCENE_PARTS, True), (ds.yolo_board, BOARD_PARTS, False),
                                    (ds.yolo_structure, STRUCTURE_PARTS, False)):
        for split in SPLITS:
            (stage_root / "images" / split).mkdir(parents=True, exist_ok=True)
            (stage_root / "labels" / split).mkdir(parents=True, exist_ok=True)
            for i in range(n.get(split, 0)):
                if pose:
                    img, lines, _ = toy_scene(rng, scene_size)
                elif names == STRUCTURE_PARTS:
                    img, lines = toy_structure(rng, scene_size)
                else:
                    img, lines = toy_board(rng, board_size)
                stem = f"{split}_{i:04d}"
                cv2.imwrite(str(stage_root / "images" / split / f"{stem}.png"), img)
                atomic_write_text(stage_root / "labels" / split / f"{stem}.txt", "\n".join(lines) + "\n")
        atomic_write_text(stage_root / "data.yaml", _yaml(stage_root, names, pose))
    return ds
