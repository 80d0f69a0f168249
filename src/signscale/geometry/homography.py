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

import math

import numpy as np

from .quad import QuadError, is_simple_quad, order_corners, quad_area

#: The unit square TL, TR, BR, BL in board (u, v) coordinates.
UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
#: The next corner of each of 4 (what ``np.roll(…, -1)`` gives, without its overhead).
_NEXT = np.array([1, 2, 3, 0])
#: Corner triples (p, r, t) whose orientation sign((r - p) × (t - p)) decides whether edges 0-1
#: and 2-3 cross (the first four) and whether edges 1-2 and 3-0 do (the last four).
_ORIENT_P, _ORIENT_R, _ORIENT_T = np.array([(0, 1, 2), (0, 1, 3), (2, 3, 0), (2, 3, 1),
                                            (1, 2, 3), (1, 2, 0), (3, 0, 1), (3, 0, 2)]).T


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
    m, n = dst.shape[0], dst.shape[1]
    td, ok_d = _normalisers(dst)
    ones = np.ones(dst.shape[:-1] + (1,))
    ts, ok_s = _normalisers(src)
    sn = (np.concatenate([src, ones], axis=-1) @ np.swapaxes(ts, -1, -2))[..., :2]
    dn = (np.concatenate([dst, ones], axis=-1) @ np.swapaxes(td, -1, -2))[..., :2]
    x, y, u, v = sn[..., 0], sn[..., 1], dn[..., 0], dn[..., 1]
    # rows u0, v0, u1, v1, ...: (-x, -y, -1, 0, 0, 0, ux, uy, u) and (0, 0, 0, -x, -y, -1, vx, vy, v)
    a = np.zeros((m, n, 2, 9))
    a[..., 0, 0] = a[..., 1, 3] = -x
    a[..., 0, 1] = a[..., 1, 4] = -y
    a[..., 0, 2] = a[..., 1, 5] = -1.0
    a[..., 0, 6], a[..., 0, 7], a[..., 0, 8] = u * x, u * y, u
    a[..., 1, 6], a[..., 1, 7], a[..., 1, 8] = v * x, v * y, v
    a = a.reshape(m, -1, 9)
    # coordinates near the float limit overflow in the normalisation: no SVD of inf / NaN rows
    # (each stacked matrix is decomposed on its own, so the other homographies are unchanged)
    fin = np.isfinite(a).all(axis=(1, 2))
    if not fin.all():
        a = np.where(fin[:, None, None], a, 0.0)
    try:
        _, sv, vt = np.linalg.svd(a)
        converged = np.ones(m, bool)
    except np.linalg.LinAlgError:  # rare non-convergence: one by one, failures flagged
        sv, vt = np.full((m, min(a.shape[1], 9)), np.nan), np.full((m, 9, 9), np.nan)
        converged = np.zeros(m, bool)
        for i in range(m):
            try:
                _, sv[i], vt[i] = np.linalg.svd(a[i])
                converged[i] = True
            except np.linalg.LinAlgError:
                pass
    hn = vt[:, -1].reshape(-1, 3, 3)
    h = np.linalg.inv(np.where(ok_d[:, None, None], td, np.eye(3))) @ hn @ ts
    problem = np.full(len(h), "", dtype=object)
    problem[np.abs(np.linalg.det(h)) < 1e-15 * np.abs(h).max(axis=(1, 2)) ** 3] = "singular homography"
    if n == 4:
        problem[sv[:, -2] < 1e-10 * sv[:, 0]] = "degenerate correspondences (three points collinear?)"
    problem[~(ok_s & ok_d)] = "points are all identical"
    problem[~converged] = "no homography: the SVD did not converge"
    problem[~fin] = "coordinates too large to normalise"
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


def _square_to_quads(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homographies of the unit square (TL, TR, BR, BL) onto quads ``(M, 4, 2)`` in that corner
    order, in closed form (the square-to-quadrilateral mapping of Heckbert, "Fundamentals of
    Texture Mapping and Image Warping", 1989, §2.2.3): an exact 4-point solve with ``H[2, 2] = 1``,
    the homography the normalised DLT estimates, in ≈ 40 array operations for the whole stack
    instead of one SVD per quad (the Monte Carlo of every sign draws 48).

    The quads are first moved to their centroid and scaled to a mean corner distance of √2
    (Hartley's normalisation, as in :func:`_dlt`), so the products of coordinates neither lose
    digits nor overflow (a corner at 1e154 px); ``H = T⁻¹ Hn``.

    Returns ``(h (M, 3, 3), problem (M,))`` like :func:`_dlt`: "" for a usable homography.
    """
    t, ok_t = _normalisers(q)
    sc, cx, cy = t[:, 0, 0], -t[:, 0, 2] / t[:, 0, 0], -t[:, 1, 2] / t[:, 0, 0]
    x, y = sc[:, None] * (q[..., 0] - cx[:, None]), sc[:, None] * (q[..., 1] - cy[:, None])
    sx, sy = x[:, 0] - x[:, 1] + x[:, 2] - x[:, 3], y[:, 0] - y[:, 1] + y[:, 2] - y[:, 3]
    dx1, dx2, dy1, dy2 = x[:, 1] - x[:, 2], x[:, 3] - x[:, 2], y[:, 1] - y[:, 2], y[:, 3] - y[:, 2]
    den = dx1 * dy2 - dx2 * dy1
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = (sx * dy2 - dx2 * sy) / den
        k = (dx1 * sy - sx * dy1) / den
        h = np.empty(q.shape[:1] + (3, 3))
        h[:, 0, 0], h[:, 0, 1], h[:, 0, 2] = x[:, 1] - x[:, 0] + g * x[:, 1], x[:, 3] - x[:, 0] + k * x[:, 3], x[:, 0]
        h[:, 1, 0], h[:, 1, 1], h[:, 1, 2] = y[:, 1] - y[:, 0] + g * y[:, 1], y[:, 3] - y[:, 0] + k * y[:, 3], y[:, 0]
        h[:, 2, 0], h[:, 2, 1], h[:, 2, 2] = g, k, 1.0
        # back to pixels: rows 0 and 1 of T⁻¹ Hn (T⁻¹ = [[1/s, 0, cx], [0, 1/s, cy], [0, 0, 1]])
        h[:, 0] = h[:, 0] / sc[:, None] + cx[:, None] * h[:, 2]
        h[:, 1] = h[:, 1] / sc[:, None] + cy[:, None] * h[:, 2]
        finite = np.isfinite(h).all(axis=(1, 2)) & ok_t
        det = np.linalg.det(np.where(finite[:, None, None], h, 0.0))
        singular = ~(np.abs(det) >= 1e-15 * np.abs(np.where(finite[:, None, None], h, 0.0)).max(axis=(1, 2)) ** 3)
    problem = np.full(len(h), "", dtype=object)
    problem[singular] = "singular homography"
    problem[~finite | (den == 0)] = "degenerate correspondences (three points collinear?)"
    return h, problem


def board_homography(board_quad_px) -> np.ndarray:
    """Board homography (u, v) → image px from the board's 4 image corners.

    Args:
        board_quad_px: 4 corners in image pixels (any cyclic order; put in TL, TR, BR, BL).

    Raises:
        QuadError: the quad is not a simple, non-degenerate quadrilateral.
    """
    q = order_corners(board_quad_px)
    check_board_quad(q)
    h, problem = _square_to_quads(q[None])
    if problem[0]:
        raise HomographyError(problem[0])
    return h[0]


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
    non-zero area / convex checks, the closed-form square-to-quad solve — for an ``(M, 4, 2)``
    array.

    Returns:
        ``(h (M, 3, 3), ok (M,))``: ``ok`` is False where :func:`board_homography` would raise
        (that ``h`` is undefined).
    """
    q = np.asarray(quads_px, dtype=float).reshape(-1, 4, 2)
    finite = np.all(np.isfinite(q), axis=(1, 2))
    if not finite.all():
        q = np.where(finite[:, None, None], q, 0.0)
    x, y = q[..., 0], q[..., 1]
    area = 0.5 * (np.sum(x * y[:, _NEXT], axis=1) - np.sum(y * x[:, _NEXT], axis=1))
    rev = area < 0  # clockwise on screen
    q = np.where(rev[:, None, None], q[:, ::-1], q)
    start = np.argmin(q[..., 0] + q[..., 1], axis=1)
    s0 = int(start[0]) if len(start) else 0
    if np.all(start == s0):  # the usual case (perturbations of one quad): one rotation for all
        if s0:
            q = q[:, (np.arange(4) + s0) % 4]
    else:
        q = np.take_along_axis(q, ((np.arange(4)[None, :] + start[:, None]) % 4)[..., None], axis=1)
    # the orientations of the 8 corner triples of the two diagonal segment-pair tests
    # (edges 0-1 / 2-3 and 1-2 / 3-0), all at once: sign((r - p) × (t - p))
    p, r, t = q[:, _ORIENT_P], q[:, _ORIENT_R], q[:, _ORIENT_T]
    o = np.sign((r[..., 0] - p[..., 0]) * (t[..., 1] - p[..., 1]) - (r[..., 1] - p[..., 1]) * (t[..., 0] - p[..., 0]))
    cross_02 = (o[:, 0] * o[:, 1] < 0) & (o[:, 2] * o[:, 3] < 0)
    cross_13 = (o[:, 4] * o[:, 5] < 0) & (o[:, 6] * o[:, 7] < 0)
    ok = finite & ~(cross_02 | cross_13) & (np.abs(area) >= 1e-6) & _convex(q)
    h = np.full((len(q), 3, 3), np.nan)
    if ok.any():
        hk, problem = _square_to_quads(q[ok] if not ok.all() else q)
        idx = np.nonzero(ok)[0]
        good = problem == ""
        h[idx[good]] = hk[good]
        ok[idx[~good]] = False
    return h, ok


def local_jacobian(h: np.ndarray, point) -> np.ndarray:
    """2×2 Jacobian d(dst)/d(src) of the homography at one source point."""
    x, y = np.asarray(point, dtype=float).reshape(2)
    num = h @ np.array([x, y, 1.0])
    n0, n1, w = num.tolist()
    if w != 0 and abs(w) < 1e150 and math.isfinite(n0) and math.isfinite(n1):
        # (h[i, k]·w − num[i]·h[2, k]) / w² in plain floats: the float64 operations of numpy's
        # scalars (w ** 2 by the same pow), without their overhead; a w that would divide by 0
        # or overflow takes numpy's scalars below
        (h00, h01, _), (h10, h11, _), (h20, h21, _) = np.asarray(h, dtype=float).tolist()
        w2 = w ** 2
        return np.array([[(h00 * w - n0 * h20) / w2, (h01 * w - n0 * h21) / w2],
                         [(h10 * w - n1 * h20) / w2, (h11 * w - n1 * h21) / w2]])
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
