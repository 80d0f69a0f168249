"""The structure window: the square region around a board where its supports are looked for.

Columns and arms are thin: at the scene stage's input size a column is ~3 px wide (median of
the synthetic scenes at 416 px), so a 1 px box error costs a third of its IoU. Their size is,
however, tied to the board's: a column is ≈ 0.1 board widths across, its arm meets the board,
and its foot lies a few board heights below. A window sized in board units and resampled to a
fixed input therefore shows every support at about the same pixel size, whatever the distance
(≈ 6 px for a column at 384 px), which is what the structure stage is trained on.

Window of a board box ``(x1, y1, x2, y2)`` with width ``bw`` and height ``bh`` (image px): a
square of side ``max((1 + 2·SIDE_BW)·bw, (UP_BH + 1 + DOWN_BH)·bh)``, centred on the board
horizontally, its top ``UP_BH·bh`` above the board. The margins cover the supports of the
synthetic scenes (measured over 60 scenes: columns reach 1.9 board widths beside the board and
4.2 board heights below it; arms 1.7 widths beside).

The window is cut from the photo as an integer pixel rectangle (clipped to the photo), resized
to ``size × size`` minus the part outside the photo, which stays ``pad_value`` grey. The
mapping from photo to crop is recorded exactly (per-axis scale and offset of what was done),
so boxes map back without rounding error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SIDE_BW = 2.2
UP_BH = 0.5
DOWN_BH = 4.5
PAD_VALUE = 114


@dataclass(frozen=True)
class Window:
    """Crop ↔ photo mapping: ``crop = (photo - origin) * scale`` per axis.

    Attributes:
        origin: photo coordinates (x, y) of crop pixel edge (0, 0).
        scale: crop px per photo px (x, y).
        size: crop side in px.
        roi: the integer photo rectangle ``(x0, y0, x1, y1)`` that was resampled.
    """

    origin: tuple[float, float]
    scale: tuple[float, float]
    size: int
    roi: tuple[int, int, int, int]

    def to_crop(self, xy) -> np.ndarray:
        p = np.asarray(xy, dtype=float)
        return (p - np.asarray(self.origin)) * np.asarray(self.scale)

    def to_photo(self, xy) -> np.ndarray:
        p = np.asarray(xy, dtype=float)
        return p / np.asarray(self.scale) + np.asarray(self.origin)

    def boxes_to_photo(self, boxes) -> np.ndarray:
        """``(N, 4)`` xyxy crop boxes → photo boxes."""
        b = np.asarray(boxes, dtype=float).reshape(-1, 4)
        return np.concatenate([self.to_photo(b[:, :2]), self.to_photo(b[:, 2:])], axis=1)

    def boxes_to_crop(self, boxes) -> np.ndarray:
        b = np.asarray(boxes, dtype=float).reshape(-1, 4)
        return np.concatenate([self.to_crop(b[:, :2]), self.to_crop(b[:, 2:])], axis=1)


def window_square(board_box) -> tuple[float, float, float]:
    """``(x0, y0, side)`` of the structure window of a board box (see module doc)."""
    x1, y1, x2, y2 = (float(v) for v in board_box)
    bw, bh = max(x2 - x1, 1.0), max(y2 - y1, 1.0)
    side = max((1 + 2 * SIDE_BW) * bw, (UP_BH + 1 + DOWN_BH) * bh)
    return 0.5 * (x1 + x2) - 0.5 * side, y1 - UP_BH * bh, side


def structure_window(image: np.ndarray, board_box, size: int, pad_value: int = PAD_VALUE) -> tuple[np.ndarray, Window]:
    """Cut and resample the structure window of ``board_box`` from ``image``.

    Returns:
        ``(crop, window)``: a ``size × size`` image of the photo's dtype and channels, and the
        exact mapping. A window entirely outside the photo gives an all-``pad_value`` crop.
    """
    import cv2

    h, w = image.shape[:2]
    x0, y0, side = window_square(board_box)
    s = size / side
    rx0, ry0 = max(int(math.floor(x0)), 0), max(int(math.floor(y0)), 0)
    rx1, ry1 = min(int(math.ceil(x0 + side)), w), min(int(math.ceil(y0 + side)), h)
    crop = np.full((size, size) + image.shape[2:], pad_value, dtype=image.dtype)
    if rx1 <= rx0 or ry1 <= ry0:
        return crop, Window((x0, y0), (s, s), size, (rx0, ry0, rx0, ry0))
    # where the ROI lands in the crop (integer), and its resampled size
    cx0, cy0 = int(round((rx0 - x0) * s)), int(round((ry0 - y0) * s))
    cx1, cy1 = min(int(round((rx1 - x0) * s)), size), min(int(round((ry1 - y0) * s)), size)
    cx0, cy0 = min(max(cx0, 0), size - 1), min(max(cy0, 0), size - 1)
    cw, ch = max(cx1 - cx0, 1), max(cy1 - cy0, 1)
    roi = image[ry0:ry1, rx0:rx1]
    interp = cv2.INTER_AREA if cw < roi.shape[1] else cv2.INTER_LINEAR
    crop[cy0:cy0 + ch, cx0:cx0 + cw] = cv2.resize(roi, (cw, ch), interpolation=interp).reshape(
        (ch, cw) + image.shape[2:])
    sx, sy = cw / (rx1 - rx0), ch / (ry1 - ry0)
    return crop, Window((rx0 - cx0 / sx, ry0 - cy0 / sy), (sx, sy), size, (rx0, ry0, rx1, ry1))
