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
#: The next corner of each of 4 (what ``np.roll(…, -1)`` gives, without its overhead).
_NEXT = np.array([1, 2, 3, 0])


class HomographyError(ValueError):
    """The point correspondences do not define a usable homography (degenerate input)."""


def _normalisers(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation of point sets ``(..., N, 2)``: translate to the centroid, scale the
    mean distance to √2. Returns the ``(..., 3, 3)`` transforms and whether each set is usable
    (its points not all identical)."""
    c = p.mean(axis=-2)
    d = np.sqrt(((p - c[..., None, :]) ** 2).sum(axis=-1)).mean(axis=-1)
    ok = np.isfinite(d) & (d > 0)
    s = np.sqrt(2.0) / np.where(ok, d, 1.0)
    t = np.zeros(p.shape[:-2] + (3, 3))
    t[..., 0, 0] = t[..., 1, 1] = s
    t[..., 0, 2] = -s * c[..., 0]
    t[..., 1, 2] = -s * c[..., 1]
    t[..., 2, 2] = 1.0
    return t, ok


def _dlt(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised DLT for stacks of correspondences ``(M, N, 2)`` (finite, N ≥ 4).

    Returns ``(h (M, 3, 3), problem (M,))``: ``problem`` is "" for a usable homography (then
    normalised to ``h[2, 2] = 1`` when that is not 0), else why not.
    """
    ts, ok_s = _normalisers(src)
    td, ok_d = _normalisers(dst)
    ones = np.ones(src.shape[:-1] + (1,))
    sn = (np.concatenate([src, ones], axis=-1) @ np.swapaxes(ts, -1, -2))[..., :2]
    dn = (np.concatenate([dst, ones], axis=-1) @ np.swapaxes(td, -1, -2))[..., :2]
    x, y, u, v = sn[..., 0], sn[..., 1], dn[..., 0], dn[..., 1]
    zero, one = np.zeros_like(x), np.ones_like(x)
    rows_u = np.stack([-x, -y, -one, zero, zero, zero, u * x, u * y, u], axis=-1)
    rows_v = np.stack([zero, zero, zero, -x, -y, -one, v * x, v * y, v], axis=-1)
    a = np.stack([rows_u, rows_v], axis=-2).reshape(src.shape[0], -1, 9)  # rows u0, v0, u1, v1, ...
    _, sv, vt = np.linalg.svd(a)
    hn = vt[:, -1].reshape(-1, 3, 3)
    h = np.linalg.inv(np.where(ok_d[:, None, None], td, np.eye(3))) @ hn @ ts
    problem = np.full(len(h), "", dtype=object)
    problem[np.abs(np.linalg.det(h)) < 1e-15 * np.abs(h).max(axis=(1, 2)) ** 3] = "singular homography"
    if src.shape[1] == 4:
        problem[sv[:, -2] < 1e-10 * sv[:, 0]] = "degenerate correspondences (three points collinear?)"
    problem[~(ok_s & ok_d)] = "points are all identical"
    h22 = h[:, 2, 2]
    scale = np.where(np.abs(h22) > 1e-12, h22, 1.0)
    return h / scale[:, None, None], problem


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
    h, problem = _dlt(src[None], dst[None])
    if problem[0]:
        raise HomographyError(problem[0])
    return h[0]


def apply_homography(h: np.ndarray, points) -> np.ndarray:
    """Map (N, 2) points through ``h``; returns (N, 2). Points mapped to infinity become inf."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    q = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ np.asarray(h, dtype=float).T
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
    check_board_quad(q)
    return estimate_homography(UNIT_SQUARE, q)


def check_board_quad(q: np.ndarray) -> None:
    """:func:`board_homography`'s checks of a quad in canonical corner order.

    Raises:
        QuadError: self-intersecting, zero area or not convex.
    """
    if not is_simple_quad(q):
        raise QuadError("board quad is self-intersecting")
    if abs(quad_area(q)) < 1e-6:
        raise QuadError("board quad has zero area")
    # a convex quad is required for a valid projective image of a rectangle
    if not _convex(q[None])[0]:
        raise QuadError("board quad is not convex (cannot be the image of a rectangle)")


def _convex(q: np.ndarray) -> np.ndarray:
    """Whether each quad of ``(M, 4, 2)`` turns the same way at every corner."""
    a, b, c = q, q[:, _NEXT], q[:, _NEXT[_NEXT]]  # np.roll(q, -1 / -2, axis=1)
    cross = (b[..., 0] - a[..., 0]) * (c[..., 1] - b[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - b[..., 0])
    return np.all(cross > 0, axis=1) | np.all(cross < 0, axis=1)


def board_homographies(quads_px) -> tuple[np.ndarray, np.ndarray]:
    """Board homographies of many quads at once (e.g. Monte-Carlo perturbations of one board).

    Quad by quad the same as :func:`board_homography` — canonical corner order, the simple /
    non-zero area / convex checks, normalised DLT — for an ``(M, 4, 2)`` array.

    Returns:
        ``(h (M, 3, 3), ok (M,))``: ``ok`` is False where :func:`board_homography` would raise
        (that ``h`` is undefined).
    """
    q = np.asarray(quads_px, dtype=float).reshape(-1, 4, 2)
    finite = np.all(np.isfinite(q), axis=(1, 2))
    q = np.where(finite[:, None, None], q, 0.0)
    x, y = q[..., 0], q[..., 1]
    area = 0.5 * (np.sum(x * y[:, _NEXT], axis=1) - np.sum(y * x[:, _NEXT], axis=1))
    q = np.where((area < 0)[:, None, None], q[:, ::-1], q)  # clockwise on screen
    start = np.argmin(q[..., 0] + q[..., 1], axis=1)
    q = np.take_along_axis(q, ((np.arange(4)[None, :] + start[:, None]) % 4)[..., None], axis=1)

    def orient(p, r, t):
        return np.sign((r[:, 0] - p[:, 0]) * (t[:, 1] - p[:, 1]) - (r[:, 1] - p[:, 1]) * (t[:, 0] - p[:, 0]))

    def cross(a, b, c, d):
        return (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)

    p0, p1, p2, p3 = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    simple = ~(cross(p0, p1, p2, p3) | cross(p1, p2, p3, p0))
    ok = finite & simple & (np.abs(area) >= 1e-6) & _convex(q)
    h = np.full((len(q), 3, 3), np.nan)
    if ok.any():
        hk, problem = _dlt(np.broadcast_to(UNIT_SQUARE, (int(ok.sum()), 4, 2)), q[ok])
        idx = np.nonzero(ok)[0]
        good = problem == ""
        h[idx[good]] = hk[good]
        ok[idx[~good]] = False
    return h, ok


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
