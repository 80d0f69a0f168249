"""Exact-area polygon coverage for anti-aliased rasterisation.

OpenCV's ``LINE_AA`` fills draw their edge fringe *outside* the outline, so a polygon grows by
about one pixel: strokes come out wider than their truth and a textured quad gets a fringe
outside its annotated corners. Here a polygon is filled without anti-aliasing at ``k``×
resolution and area-averaged back, so each pixel's coverage is (to 1/k²) the polygon's area
inside it.
"""

from __future__ import annotations

import cv2
import numpy as np

_SHIFT = 4
_ONE = 1 << _SHIFT


def polygon_coverage(height: int, width: int, poly: np.ndarray, k: int = 4) -> np.ndarray:
    """Coverage in [0, 1] (float32, height × width) of ``poly`` given in pixel-centre coordinates
    (pixel (i, j) has its centre at x = j, y = i)."""
    sub = np.asarray(poly, dtype=np.float64) * k + (k - 1) / 2.0
    mask = np.zeros((height * k, width * k), np.uint8)
    cv2.fillPoly(mask, np.round(sub * _ONE).astype(np.int32).reshape(1, -1, 2), 255, cv2.LINE_8, _SHIFT)
    return cv2.resize(mask, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
