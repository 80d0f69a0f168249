"""Plane homographies (numpy, float64): estimation, application, local scale.

Conventions:

* A homography ``H`` is a 3×3 float array mapping homogeneous source points to destination
  points, ``dst ~ H @ [x, y, 1]``, normalised so that ``H[2, 2] == 1`` when that entry is not 0.
* The **board homography** of a sign maps normalised board coordinates (u, v) ∈ [0, 1]²
  (u right along the top edge, v down along the left edge; (0, 0) = TL corner, (1, 0) = TR,
  (1, 1) = BR, (0, 1) = BL — the ``board`` frame of :mod:`signscale.annotate.model`) to image
  pixels.
"""

from __future__ import annotations

import numpy as np

from .quad import QuadError, is_simple_quad, order_corners, quad_area

#: The unit square TL, TR, BR, BL in board (u, v) coordinates.
UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


class HomographyError(ValueError):
    """The point correspondences do not define a usable homography (degenerate input)."""


def _normaliser(p: np.ndarray) -> np.ndarray:
    """Hartley normalisation: translate to the centroid, scale mean distance to √2."""
    c = p.mean(axis=0)
    d = np.sqrt(((p - c) ** 2).sum(axis=1)).mean()
    if not np.isfinite(d) or d <= 0:
        raise HomographyError("points are all identical")
    s = np.sqrt(2.0) / d
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def estimate_homography(src, dst) -> np.ndarray:
    """Homography ``H`` with ``dst ~ H src`` from N ≥ 4 point pairs (normalised DLT, float64).

    With exactly 4 pairs the solution is exact; with more it is the algebraic least-squares fit.

    Args:
        src: (N, 2) source points.
        dst: (N, 2) destination points.

    Returns:
        3×3 float64 array normalised to ``H[2, 2] = 1`` (when non-zero).

    Raises:
        HomographyError: fewer than 4 pairs, non-finite input or a degenerate configuration.
    """
    src = np.asarray(src, dtype=float).reshape(-1, 2)
    dst = np.asarray(dst, dtype=float).reshape(-1, 2)
    if len(src) != len(dst) or len(src) < 4:
        raise HomographyError(f"need >= 4 point pairs of equal count, got {len(src)} and {len(dst)}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise HomographyError("non-finite coordinates")
    ts, td = _normaliser(src), _normaliser(dst)
    s = (np.c_[src, np.ones(len(src))] @ ts.T)[:, :2]
    d = (np.c_[dst, np.ones(len(dst))] @ td.T)[:, :2]
    rows = []
    for (x, y), (u, v) in zip(s, d):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    a = np.asarray(rows)
    _, sv, vt = np.linalg.svd(a)
    if len(src) == 4 and sv[-2] < 1e-10 * sv[0]:
        raise HomographyError("degenerate correspondences (three points collinear?)")
    hn = vt[-1].reshape(3, 3)
    h = np.linalg.inv(td) @ hn @ ts
    if abs(np.linalg.det(h)) < 1e-15 * np.abs(h).max() ** 3:
        raise HomographyError("singular homography")
    if abs(h[2, 2]) > 1e-12:
        h = h / h[2, 2]
    return h


def apply_homography(h: np.ndarray, points) -> np.ndarray:
    """Map (N, 2) points through ``h``; returns (N, 2). Points mapped to infinity become inf."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    q = np.c_[p, np.ones(len(p))] @ np.asarray(h, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[:, :2] / q[:, 2:3]


def board_homography(board_quad_px) -> np.ndarray:
    """Board homography (u, v) → image px from the board's 4 image corners.

    Args:
        board_quad_px: 4 corners in image pixels (any cyclic order; put in TL, TR, BR, BL).

    Raises:
        QuadError: the quad is not a simple, non-degenerate quadrilateral.
    """
    q = order_corners(board_quad_px)
    if not is_simple_quad(q):
        raise QuadError("board quad is self-intersecting")
    if abs(quad_area(q)) < 1e-6:
        raise QuadError("board quad has zero area")
    # a convex quad is required for a valid projective image of a rectangle
    cross = []
    for i in range(4):
        a, b, c = q[i], q[(i + 1) % 4], q[(i + 2) % 4]
        cross.append((b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]))
    if not (all(c > 0 for c in cross) or all(c < 0 for c in cross)):
        raise QuadError("board quad is not convex (cannot be the image of a rectangle)")
    return estimate_homography(UNIT_SQUARE, q)


def local_jacobian(h: np.ndarray, point) -> np.ndarray:
    """2×2 Jacobian d(dst)/d(src) of the homography at one source point."""
    x, y = np.asarray(point, dtype=float).reshape(2)
    num = h @ np.array([x, y, 1.0])
    w = num[2]
    j = np.empty((2, 2))
    for i in range(2):
        j[i, 0] = (h[i, 0] * w - num[i] * h[2, 0]) / w ** 2
        j[i, 1] = (h[i, 1] * w - num[i] * h[2, 1]) / w ** 2
    return j


def quad_in_board(h_board: np.ndarray, quad_px) -> np.ndarray:
    """Image-pixel quad → board (u, v) quad through the inverse of the board homography."""
    return apply_homography(np.linalg.inv(h_board), quad_px)


def quad_in_image(h_board: np.ndarray, quad_uv) -> np.ndarray:
    """Board (u, v) quad → image-pixel quad."""
    return apply_homography(h_board, quad_uv)
