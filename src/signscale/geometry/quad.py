"""Four-corner quads: canonical corner order, area, simplicity.

Canonical order is TL, TR, BR, BL in image coordinates (x right, y down), i.e. clockwise on
screen, starting at the corner nearest the top-left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class QuadError(ValueError):
    """A quad is unusable: wrong vertex count, not finite, zero area or self-intersecting."""


def _as_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1:
        if p.size % 2:
            raise QuadError(f"odd number of coordinates ({p.size})")
        p = p.reshape(-1, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise QuadError(f"expected points as (N, 2), got shape {p.shape}")
    return p


def quad_area(points) -> float:
    """Signed shoelace area (positive for clockwise-on-screen order TL, TR, BR, BL)."""
    p = _as_points(points)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def quad_sides(points) -> np.ndarray:
    """Side lengths of a quad TL, TR, BR, BL: ``[top, right, bottom, left]``."""
    p = _as_points(points)
    if len(p) != 4:
        raise QuadError(f"a quad has 4 corners, got {len(p)}")
    return np.linalg.norm(p - p[[1, 2, 3, 0]], axis=1)


def _segments_cross(a, b, c, d) -> bool:
    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return orient(a, b, c) * orient(a, b, d) < 0 and orient(c, d, a) * orient(c, d, b) < 0


def is_simple_quad(points) -> bool:
    """True when the 4-gon in the given vertex order does not cross itself."""
    p = _as_points(points)
    if len(p) != 4:
        return False
    return not (_segments_cross(p[0], p[1], p[2], p[3]) or _segments_cross(p[1], p[2], p[3], p[0]))


def order_corners(points) -> np.ndarray:
    """Return 4 points in canonical order TL, TR, BR, BL, keeping their cyclic order.

    The polygon's own vertex order is kept (only rotated and, if counter-clockwise, reversed),
    so a self-intersecting input stays self-intersecting and is caught by validation.
    """
    p = _as_points(points)
    if len(p) != 4:
        raise QuadError(f"a quad needs 4 vertices, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise QuadError("quad has non-finite coordinates")
    if quad_area(p) < 0:
        p = p[::-1]
    start = int(np.argmin(p[:, 0] + p[:, 1]))
    return np.roll(p, -start, axis=0)


@dataclass(frozen=True)
class Quad:
    """Four corners TL, TR, BR, BL as a (4, 2) float array."""

    points: np.ndarray

    @classmethod
    def from_any(cls, points, *, check: bool = True) -> "Quad":
        p = order_corners(points)
        if check:
            if not is_simple_quad(p):
                raise QuadError("quad is self-intersecting")
            if abs(quad_area(p)) < 1e-9:
                raise QuadError("quad has zero area")
        return cls(p)

    @classmethod
    def from_box(cls, x1: float, y1: float, x2: float, y2: float) -> "Quad":
        return cls(np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=float))

    def flat(self) -> list[float]:
        return [float(v) for v in self.points.reshape(-1)]

    @classmethod
    def from_flat(cls, values) -> "Quad":
        return cls(np.asarray(values, dtype=float).reshape(4, 2))

    def bbox(self) -> tuple[float, float, float, float]:
        x, y = self.points[:, 0], self.points[:, 1]
        return float(x.min()), float(y.min()), float(x.max()), float(y.max())

    @property
    def area(self) -> float:
        return abs(quad_area(self.points))
