"""Thumbnails with boxes drawn on them (OpenCV), returned as JPEG bytes.

Colours follow one convention on every page: **annotated** boxes green, **detected** boxes
orange-red, **estimated** board quads blue. Coordinates are image pixels (continuous, origin at
the top-left corner of the top-left pixel).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

ANNOTATED = (60, 170, 40)  # BGR
DETECTED = (30, 90, 240)
ESTIMATED = (200, 110, 30)
TRUTH = ANNOTATED


@dataclass(frozen=True)
class Shape:
    """A polygon (4 corners, (4, 2) px) or a box (``xyxy``) to draw with a label."""

    points: np.ndarray
    colour: tuple[int, int, int]
    label: str = ""
    dashed: bool = False


def box_shape(xyxy: Sequence[float], colour, label: str = "", dashed: bool = False) -> Shape:
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    return Shape(np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]]), colour, label, dashed)


def quad_shape(quad: Sequence[float], colour, label: str = "", dashed: bool = False) -> Shape:
    return Shape(np.asarray(quad, dtype=float).reshape(4, 2), colour, label, dashed)


def read_image(path: str | Path) -> np.ndarray:
    """BGR image at ``path``.

    Raises:
        OSError: missing or undecodable file.
    """
    p = Path(path)
    if not p.is_file():
        raise OSError(f"no such image: {p}")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise OSError(f"cannot decode image: {p}")
    return img


_REDUCED = {2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


def read_grey(path: str | Path, reduce: int = 1) -> np.ndarray:
    """Grey image at ``path``, decoded at 1/``reduce`` size (1, 2, 4 or 8; JPEG decodes that
    much faster), for hashing.

    Raises:
        OSError: missing or undecodable file.
    """
    p = Path(path)
    if not p.is_file():
        raise OSError(f"no such image: {p}")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, _REDUCED.get(reduce, cv2.IMREAD_GRAYSCALE)) if data.size else None
    if img is None:
        raise OSError(f"cannot decode image: {p}")
    return img


def _dashed(img, a, b, colour, thick, dash=7):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, int(np.linalg.norm(b - a) / dash))
    for k in range(0, n, 2):
        p = a + (b - a) * k / n
        q = a + (b - a) * min(k + 1, n) / n
        cv2.line(img, tuple(np.round(p).astype(int)), tuple(np.round(q).astype(int)), colour, thick, cv2.LINE_AA)


def render(image: np.ndarray, shapes: Sequence[Shape], focus: Sequence[float] | None = None, size: int = 240,
           margin: float = 0.6, quality: int = 85, aspect: float = 4 / 3) -> bytes:
    """Crop ``image`` around ``focus`` (xyxy px; default: the whole image), draw ``shapes`` and
    return a JPEG of exactly ``size`` × ``round(size / aspect)`` px (letterboxed in grey where the
    crop's shape differs), so that thumbnails line up in a grid.

    The crop is the focus box widened by ``margin`` × its size on each side (at least 24 px),
    then grown to the thumbnail's aspect and shifted to stay inside the image.
    """
    h, w = image.shape[:2]
    if focus is None:
        x1, y1, x2, y2 = 0.0, 0.0, float(w), float(h)
    else:
        fx1, fy1, fx2, fy2 = (float(v) for v in focus)
        mx = max(24.0, margin * (fx2 - fx1))
        my = max(24.0, margin * (fy2 - fy1))
        x1, y1, x2, y2 = fx1 - mx, fy1 - my, fx2 + mx, fy2 + my
        cw, ch = x2 - x1, y2 - y1
        if cw / ch < aspect:
            cw = ch * aspect
        else:
            ch = cw / aspect
        cw, ch = min(cw, w), min(ch, h)
        cx, cy = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
        x1 = float(np.clip(cx - cw / 2, 0, w - cw))
        y1 = float(np.clip(cy - ch / 2, 0, h - ch))
        x2, y2 = x1 + cw, y1 + ch
    ix1, iy1 = int(np.floor(x1)), int(np.floor(y1))
    ix2, iy2 = max(ix1 + 1, int(np.ceil(x2))), max(iy1 + 1, int(np.ceil(y2)))
    crop = image[iy1:iy2, ix1:ix2]
    tw, th = int(size), int(round(size / aspect))
    scale = min(tw / crop.shape[1], th / crop.shape[0])
    nw, nh = max(1, round(crop.shape[1] * scale)), max(1, round(crop.shape[0] * scale))
    small = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    out = np.full((th, tw, 3), 236, np.uint8)
    ox, oy = (tw - nw) // 2, (th - nh) // 2
    out[oy:oy + nh, ox:ox + nw] = small if small.ndim == 3 else cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    for s in shapes:
        pts = (s.points - [ix1, iy1]) * scale + [ox, oy]
        if not np.all(np.isfinite(pts)):
            continue
        for i in range(4):
            a, b = pts[i], pts[(i + 1) % 4]
            if s.dashed:
                _dashed(out, a, b, s.colour, 2)
            else:
                cv2.line(out, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), s.colour, 2, cv2.LINE_AA)
        if s.label:
            org = np.round(pts.min(axis=0)).astype(int)
            org = (int(np.clip(org[0], 0, tw - 10)), int(np.clip(org[1] - 3, 10, th - 2)))
            (lw, lh), _ = cv2.getTextSize(s.label, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)
            cv2.rectangle(out, (org[0], org[1] - lh - 2), (org[0] + lw + 2, org[1] + 2), s.colour, -1)
            cv2.putText(out, s.label, (org[0] + 1, org[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1,
                        cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
