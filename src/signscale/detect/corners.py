"""Measured refinement of a board's four corners from the image edges.

The scene-stage pose model predicts the board corners as keypoints at its own input scale
(416–480 px for a 1280 × 720 photo: one model pixel ≈ 2.7 image pixels), so its corners are
a few pixels off. :func:`refine_board_quad` moves them onto the board's edges in the photo:

1. **Ground colour.** The board's ground colour (guide blue / expressway green) is the larger
   of two k-means colour clusters of the pixels well inside the predicted quad (inset by the
   search band, so a predicted quad that is too large still samples the board only); white
   text, arrows and the border line form the other cluster.
2. **Edge points.** Along each of the 4 predicted edges, colour profiles are sampled
   perpendicular to the edge (bilinear, 0.5 px steps, ``±(search_px + 3)`` px; t < 0 outside
   the quad, t > 0 inside). Each profile is projected onto the colour axis from its own outer
   end (background, ``t ≤ −search_px``) to the ground colour, which turns it into a 0 → 1
   "board fraction" that stays linear under anti-aliasing and blur. The board edge is the
   OUTERMOST rise of that fraction from background (≤ 0.3) to board (≥ 0.7) inside the band
   that reaches ground colour right after it (the outer rim: see below);
   its sub-pixel position is the crossing of the mid level between the local low and high.
   Outermost matters: going inward the profile also crosses the white border line, whose inner
   edge (white → ground) is another rise; the board's outer rim (ground colour, ≥ H/20 wide)
   always lies outside it. Sides of the board box (its thickness; grey metal) lie outside the
   front face, so the front-face edge — the annotated one — is the rise into ground colour.
   A rise into a light colour that is not followed by ground colour within 2.5 px is not the
   board: under an arm in front of a light sky, the profile's outer end is the dark arm, and
   the sky in the gap between arm and board unmixes as legend colour (white); taking that rise
   put the top edge on the arm's lower side (validation scenes: quads 2–20 % too tall). (An
   arm that lies wholly inside the band, sky on both sides, is still taken for the board's
   rim: against a light sky the dark arm unmixes as ground colour; so is a gap shorter than
   2.5 px. Where the structure detector boxed that arm, :func:`top_below_arm` moves the top
   edge down onto the board afterwards.) Relative to an arm as background, the gap's sky and the board are both front face,
   so the board's edge may be no rise of that fraction at all: a profile without an accepted
   rise takes the outermost rise of the ground fraction alone.
3. **Robust line per edge.** RANSAC over point pairs (1 px inlier tolerance), then total
   least squares on the inliers (twice). Occluders (trees, poles) and clutter only remove or
   corrupt some profiles; they become outliers. Profiles that would sample outside the image
   are dropped, so a board clipped at the image border is not pulled onto the border.
4. **Corners** are the intersections of adjacent edge lines. An edge that could not be fitted
   (too few inliers, large residual, turned or moved too far) keeps its predicted line if the
   other three were fitted; with fewer than three fitted edges the input is kept.
5. **Checks** (else status ``kept`` with the reason): result simple and convex, every corner
   moved at most ``max_shift_factor × search_px``, area within ``area_ratio`` of the input.
   A second pass with a narrower band runs around the first result (its failure keeps the
   first pass).

Coordinates follow the annotation convention (:mod:`signscale.annotate.native`): pixels, x
right, y down, origin at the top-left corner of the top-left pixel (the centre of pixel
``[r, c]`` is ``(c + 0.5, r + 0.5)``). Quads are ``(4, 2)`` float arrays TL, TR, BR, BL.

Measured accuracy: see ``bench/bench_corners.py`` (synthetic 1280 × 720 scenes).
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass, field

import cv2
import numpy as np

from .. import jit
from ..geometry.quad import QuadError, is_simple_quad, order_corners

#: Edge names in quad order: edge i runs from corner i to corner i + 1 (TL→TR is ``top``).
EDGE_NAMES = ("top", "right", "bottom", "left")

_STEP = 0.5  # profile sampling step (px)
_TIE = 1e-9  # slopes closer than this count as equal (rounding of the colour unmixing)
_NEXT = np.array([1, 2, 3, 0])  # corner i + 1 of corner i
_ADJACENT = np.array([[3, 0], [0, 1], [1, 2], [2, 3]])  # edges meeting at corner 0, 1, 2, 3
_RESID_TIE = 1e-9  # RANSAC residual sums (px) this close are a tie (broken by draw order)
_ROT = np.array([-1.0, 1.0])  # (y, x) * _ROT: a vector (x, y) turned by 90° (exact: sign flips only)


@dataclass(frozen=True)
class RefineConfig:
    """Tuning of :func:`refine_board_quad` (defaults measured on synthetic scenes).

    Attributes:
        search_px: half-width of the search band around each predicted edge, px; ``None`` =
            ``clip(0.1 × shorter quad side, 5, 9)``.
        profile_spacing_px: distance between profiles along an edge (at most ``max_profiles``).
        max_profiles: most profiles per edge.
        end_margin: profiles start this fraction of the edge length away from each corner
            (at least ``min(search_px, 0.3 × edge length)`` px).
        min_contrast: least BGR distance (0–441) between a profile's background and the
            ground colour for the profile to count.
        inlier_px: RANSAC inlier tolerance (distance to the line, px).
        min_inlier_frac: an edge needs inliers on at least this fraction of its profiles that
            lie inside the image, and at least ``min_inliers`` of them.
        max_rms_px: largest RMS distance of the inliers to the fitted line.
        max_turn_deg: largest angle between a fitted edge and the predicted edge.
        min_rise: an edge point is the outermost rise of the front-face fraction by at least
            this much (within ±2.5 px) that reaches ``min_high`` or more.
        adaptive_level: locate the edge at half the local rise (background level to the
            highest board level reached within 2.5 px, both clipped to [0, 1]) instead of at
            a fraction of 0.5.
        unmix_ridge: ridge of the colour unmixing, relative to the ground–background
            contrast (see :func:`_unmix_weights`).
        min_ground: (``subpixel="unmix"``) an edge point's rise must reach a ground-colour
            fraction (the unmixing's ground weight alone) of at least this much within
            ``ground_window_px`` after it; 0 turns the test off.
        ground_window_px: see ``min_ground``.
        ground_rise: on a profile without such a rise, take the outermost rise of the ground
            fraction alone (same thresholds).
        min_span_frac: the inliers must spread over at least this fraction of the stretch
            covered by all edge points (a line through one end only is likely turned).
        min_fitted_edges: fewer fitted edges keep the input quad (3: one occluded or clipped
            edge keeps its predicted line).
        max_shift_factor: a corner may move at most this × ``search_px``.
        area_ratio: the refined area must lie in ``[1 / area_ratio, area_ratio]`` × input area.
        second_pass: run a second pass with ``second_pass_px`` (or ``max(3, search_px / 3)``)
            around the first result.
        clamp: clip the final corners to the image rectangle (as the detector clips its
            keypoints).
    """

    search_px: float | None = None
    profile_spacing_px: float = 1.5
    max_profiles: int = 60
    end_margin: float = 0.1
    min_contrast: float = 30.0
    inlier_px: float = 1.0
    min_inlier_frac: float = 0.3
    min_inliers: int = 4
    max_rms_px: float = 0.8
    max_turn_deg: float = 20.0
    min_span_frac: float = 0.5
    min_rise: float = 0.5
    min_high: float = 0.55
    adaptive_level: bool = True
    unmix_ridge: float = 0.15
    min_fitted_edges: int = 3
    max_shift_factor: float = 1.5
    area_ratio: float = 1.6
    second_pass: bool = True
    second_pass_px: float | None = None
    subpixel: str = "unmix"
    clamp: bool = True
    min_ground: float = 0.3
    ground_window_px: float = 2.5
    ground_rise: bool = True


@dataclass
class EdgeFit:
    """The fit of one board edge.

    Attributes:
        name: ``top`` | ``right`` | ``bottom`` | ``left``.
        status: ``fitted`` | ``failed``.
        reason: why it failed ("" when fitted).
        n_profiles: profiles whose samples all lie inside the image.
        n_points: profiles that gave an edge point.
        n_inliers: points within ``inlier_px`` of the fitted line.
        rms_px: RMS distance of the inliers to the line (NaN when not fitted).
        line: ``(a, b, c)`` with ``a x + b y = c``, ``(a, b)`` the unit normal pointing into the
            board; ``None`` when no line was fitted.
        points: ``(n_points, 2)`` edge points in image px (for plots and debugging).
    """

    name: str
    status: str
    reason: str = ""
    n_profiles: int = 0
    n_points: int = 0
    n_inliers: int = 0
    rms_px: float = math.nan
    line: np.ndarray | None = None
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class RefineResult:
    """What :func:`refine_board_quad` returns.

    Attributes:
        quad: ``(4, 2)`` refined corners TL, TR, BR, BL in image px (the input quad, in
            canonical order, when ``status`` is ``kept``).
        status: ``refined`` | ``kept``.
        reason: why the input was kept ("" when refined); on a refined quad, which edges kept
            their predicted line, if any.
        input_quad: ``(4, 2)`` the input quad in canonical order.
        shift_px: ``(4,)`` distance each corner moved, px (zeros when kept).
        residuals_px: ``(4,)`` RMS fit residual per edge (top, right, bottom, left), NaN for an
            edge that was not fitted.
        edges: the per-edge :class:`EdgeFit` of the last pass that ran.
        ground_bgr: the estimated board ground colour (B, G, R), or ``None``.
        search_px: the band half-width of the first pass.
        passes: number of passes whose result was accepted (0 when kept).
    """

    quad: np.ndarray
    status: str
    reason: str
    input_quad: np.ndarray
    shift_px: np.ndarray
    residuals_px: np.ndarray
    edges: list[EdgeFit]
    ground_bgr: tuple[float, float, float] | None
    search_px: float
    passes: int = 0

    def attributes(self) -> dict:
        """JSON-ready summary for an observation's attributes (status, shifts, residuals)."""
        return {
            "refine_status": self.status,
            "refine_reason": self.reason,
            "corner_shift_px": [round(float(v), 3) for v in self.shift_px],
            "edge_rms_px": [None if not np.isfinite(v) else round(float(v), 3) for v in self.residuals_px],
        }


# ---------------------------------------------------------------- geometry helpers


def quad_lines(quad: np.ndarray) -> np.ndarray:
    """The 4 edge lines of a clockwise-on-screen quad as ``(4, 3)`` rows ``a, b, c``.

    ``a x + b y = c`` with ``(a, b)`` the unit normal pointing into the quad; row i is the edge
    from corner i to corner i + 1.
    """
    q = np.asarray(quad, dtype=float)
    d = q[_NEXT] - q
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    # c: one dot product per edge, rounded as numpy's 2-vector dot rounds it (not as n_x p_x + n_y p_y)
    return np.column_stack([n, [float(n[i] @ q[i]) for i in range(4)]])


def intersect(l1: np.ndarray, l2: np.ndarray) -> np.ndarray | None:
    """Intersection of two lines ``a x + b y = c``; ``None`` when (nearly) parallel."""
    a = np.array([[l1[0], l1[1]], [l2[0], l2[1]]], dtype=float)
    det = float(np.linalg.det(a))
    if abs(det) < 1e-6:
        return None
    return np.linalg.solve(a, np.array([l1[2], l2[2]], dtype=float))


def corners_from_lines(lines: np.ndarray) -> np.ndarray | None:
    """Corner i = intersection of edge i − 1 and edge i (TL = left ∩ top, ...); ``None`` if parallel.

    The 4 systems of :func:`intersect` stacked into one :func:`numpy.linalg.det` and one
    :func:`numpy.linalg.solve` call (each 2 × 2 system is solved on its own, the same floats).
    """
    pairs = np.asarray(lines, dtype=float)[_ADJACENT]  # (4, 2, 3): lines i − 1 and i
    a = pairs[:, :, :2]
    if (np.abs(np.linalg.det(a)) < 1e-6).any():
        return None
    return np.linalg.solve(a, pairs[:, :, 2:])[:, :, 0]


def _row_norm(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=1)`` of a real 2-d array (what it computes, without its checks)."""
    return np.sqrt(np.add.reduce(v * v, axis=1))


def _area(q: np.ndarray) -> float:
    """:func:`~signscale.geometry.quad.quad_area` of a ``(4, 2)`` float array without its argument
    checks and ``np.roll`` (the same two dot products, so the same float)."""
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.dot(x, y[_NEXT]) - np.dot(y, x[_NEXT]))


def is_convex_quad(quad: np.ndarray) -> bool:
    """True when the quad (in its vertex order) is strictly convex and clockwise on screen."""
    q = np.asarray(quad, dtype=float).tolist()  # Python floats: the same double arithmetic, faster
    for i in range(4):
        (ax, ay), (bx, by), (cx, cy) = q[i], q[(i + 1) % 4], q[(i + 2) % 4]
        cross = (bx - ax) * (cy - by) - (by - ay) * (cx - bx)
        if cross <= 0:
            return False
    return True


def inset_quad(quad: np.ndarray, d: float) -> np.ndarray | None:
    """The quad with every edge moved ``d`` px inward (``None`` when it collapses)."""
    lines = quad_lines(quad)
    lines[:, 2] += d
    q = corners_from_lines(lines)
    if q is None or not is_convex_quad(q):
        return None
    return q


def fit_line_tls(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares line through ``(n, 2)`` points: (unit normal, point on the line).

    The normal is the minor axis of the points' 2 × 2 scatter matrix, in closed form (the
    direction of the major axis is ½ atan2(2 s_xy, s_xx − s_yy)); the same line as the last
    right-singular vector of the centred points, without an SVD. Every sum is taken in order
    (``np.cumsum``), as :func:`signscale.detect.corner_kernels.ransac_fit` takes it, so both
    forms of :func:`ransac_line` give the same line.
    """
    c = np.cumsum(pts, axis=0)[-1] / len(pts)  # the mean, summed in order
    d = pts - c
    dx, dy = d[:, 0], d[:, 1]
    sxx, syy, sxy = (float(np.cumsum(v)[-1]) for v in (dx * dx, dy * dy, dx * dy))
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return np.array([-math.sin(theta), math.cos(theta)]), c


@functools.lru_cache(maxsize=16)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, 1)``, read-only and cached (it builds an n × n mask each call)."""
    i, j = np.triu_indices(n, 1)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def ransac_line(pts: np.ndarray, tol: float, rng: np.random.Generator, iters: int = 200,
                compiled: bool | None = None) -> tuple[np.ndarray | None, np.ndarray]:
    """Robust line through ``(n, 2)`` points.

    RANSAC over point pairs — every pair when ``n ≤ 12``, else ``iters`` random pairs of
    distinct points — all scored at once (best = most points within ``tol``, ties by smaller
    residual sum, then by draw order; sums within ``_RESID_TIE`` px count as equal), then two
    rounds of total least squares on the inliers.
    The scoring and the rounds run as one compiled loop
    (:func:`signscale.detect.corner_kernels.ransac_fit`, on the same draws) when
    :data:`signscale.jit.ENABLED` (``compiled`` overrides), else as arrays: the same floats
    either way (distances element by element and sums in order in both, none through BLAS,
    whose fused products and blocked sums would round a point at exactly ``tol`` either way).

    Returns:
        ``(line, inlier_mask)`` with ``line = (a, b, c)``, ``a x + b y = c``, ``(a, b)`` unit
        (orientation not fixed); ``(None, all-False)`` for fewer than 2 points.
    """
    n = len(pts)
    if n < 2:
        return None, np.zeros(n, bool)
    if n <= 12:
        i, j = _pairs(n)
    else:  # j from the n - 1 points other than i
        i = rng.integers(0, n, iters)
        j = rng.integers(0, n - 1, iters)
        j = j + (j >= i)
    kernels = jit.kernels("signscale.detect.corner_kernels", compiled)
    if kernels is not None:
        ok, a, b, c, inl = kernels.ransac_fit(np.ascontiguousarray(pts, dtype=np.float64), i, j, float(tol), _RESID_TIE)
        return (np.array([a, b, c]), inl) if ok else (None, inl)
    p_i = pts[i]
    d = pts[j] - p_i
    nrm = np.hypot(d[:, 0], d[:, 1])
    ok = nrm >= 1e-9
    if not ok.all():
        if not ok.any():
            return None, np.zeros(n, bool)
        p_i, d, nrm = p_i[ok], d[ok], nrm[ok]
    nv = d[:, ::-1] * _ROT / nrm[:, None]  # (−d_y, d_x) / |d|
    nx, ny = nv[:, 0:1], nv[:, 1:2]
    # distances of all points to all pair lines, (pairs, n), in place from here on: element by
    # element, (x n_x + y n_y) − c, not through BLAS, whose fused products would round a point
    # at exactly tol either way
    r = pts[:, 0] * nx
    r += pts[:, 1] * ny
    r -= p_i[:, 0:1] * nx + p_i[:, 1:2] * ny
    r = np.abs(r, out=r)
    inl_all = r <= tol
    count = np.count_nonzero(inl_all, axis=1)
    resid = np.add.reduce(np.minimum(r, tol, out=r), axis=1)  # = .sum(axis=1)
    # most inliers, then the smallest residual sum, then the first drawn; sums within _RESID_TIE
    # of the smallest tie (two pairs on one line, 3 points in a triangle: equal sums but for
    # rounding, which the order of the additions decides: pairwise here, in order in the
    # compiled loop)
    cand = np.flatnonzero(count == count.max())
    rc = resid[cand]
    best_i = int(cand[np.flatnonzero(rc <= rc.min() + _RESID_TIE)[0]])
    best = inl_all[best_i]
    if np.count_nonzero(best) < 2:
        return None, np.zeros(n, bool)
    inl = best
    line = None
    for _ in range(2):
        nv, c = fit_line_tls(pts[inl])
        a, b = float(nv[0]), float(nv[1])
        line = np.array([a, b, a * float(c[0]) + b * float(c[1])])
        r = np.abs(pts[:, 0] * a + pts[:, 1] * b - line[2])  # element by element, as the scores
        new = r <= tol
        if np.count_nonzero(new) < 2:
            break
        inl = new
    return line, inl


# ---------------------------------------------------------------- colour


@functools.lru_cache(maxsize=64)
def _subsample(n: int) -> np.ndarray:
    """Which 4000 of ``n`` board pixels :func:`ground_colour` clusters: a fixed draw for each ``n``
    (``default_rng(0)``, without replacement), cached as drawing it costs more than using it."""
    sel = np.random.default_rng(0).choice(n, 4000, replace=False)
    sel.flags.writeable = False
    return sel


def ground_colour(img: np.ndarray, quad: np.ndarray, inset: float
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """Board ground and legend colours (B, G, R floats) from the pixels inside ``quad`` inset by
    ``inset`` px.

    The larger of two k-means clusters is the ground, the other the legend (white text,
    arrows, border line); ``None`` when no inset (``inset``, half of it, 1 px, none) leaves at
    least 30 pixels inside the image. The pixels are
    rasterised in the quad's bounding box only (the same pixels, in the same order, as a mask
    of the whole image); more than 4000 are subsampled (:func:`_subsample`).
    """
    h, w = img.shape[:2]
    q = None
    for d in (inset, inset / 2, 1.0, 0.0):
        q = inset_quad(quad, d) if d > 0 else np.asarray(quad, float)
        if q is None:
            continue
        pts = np.round((q - 0.5) * 16).astype(np.int64)
        x0, y0 = max(0, int(pts[:, 0].min()) // 16 - 1), max(0, int(pts[:, 1].min()) // 16 - 1)
        x1, y1 = min(w, int(pts[:, 0].max()) // 16 + 2), min(h, int(pts[:, 1].max()) // 16 + 2)
        if x1 <= x0 or y1 <= y0:  # entirely outside the image
            continue
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        shifted = (pts - 16 * np.array([x0, y0])).astype(np.int32)
        cv2.fillPoly(mask, [shifted], 1, cv2.LINE_8, 4)
        n_px = cv2.countNonZero(mask)
        if n_px >= 30:
            break
    else:
        return None
    if q is None or n_px < 8:
        return None
    box = img[y0:y1, x0:x1]
    if n_px > 4000:  # only the subsampled pixels (np.nonzero lists them row by row, as a mask does)
        ys, xs = np.nonzero(mask)
        sel = _subsample(n_px)
        px = box[ys[sel], xs[sel]].astype(np.float32)
    else:
        px = box[mask.view(bool)].astype(np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(px, 2, None, crit, 2, cv2.KMEANS_PP_CENTERS)
    counts = np.bincount(labels.reshape(-1), minlength=2)
    order = np.argsort(-counts)
    return centres[order[0]].astype(np.float64), centres[order[1]].astype(np.float64)


# ---------------------------------------------------------------- edge points (all profiles at once)


def _unmix_weights(c_out: np.ndarray, ground: np.ndarray, legend: np.ndarray, ridge: float,
                   with_ground: bool = False):
    """Per profile, the ``(3,)`` weights ``z`` with front-face fraction ``= z · (c − c_out)``
    (and, ``with_ground``, also the weights of the ground fraction ``b`` alone).

    Each colour ``c`` is unmixed as ``background + b·(ground − background) + w·(legend −
    background)`` by ridge-regularised least squares (per profile: ``c_out`` is that profile's
    background); the front-face fraction is ``b + w``. Anti-aliasing and blur mix colours
    linearly, so the fraction crosses 0.5 at the front-face edge whatever lies right inside it
    (the outer rim, the white border line or the ground). The ridge (``ridge`` × |ground −
    background|, squared) shrinks towards the background, so a legend colour close to the
    background (white board text under an overcast sky) cannot turn noise into front face.

    With ``M = [g − c_out, l − c_out]`` (3 × 2) and ``A = MᵀM + λI``, ``(b, w) = A⁻¹ Mᵀ (c − c_out)``,
    so ``b + w = (M A⁻¹ 1) · (c − c_out)``: one 2 × 2 solve per profile, not per sample; and
    ``b = (M A⁻¹ e₁) · (c − c_out)``.

    Args:
        c_out: ``(P, 3)`` background colour per profile; ground, legend: ``(3,)``.

    Returns:
        ``(P, 3)`` weights; with ``with_ground``, ``(front-face weights, ground weights)``.
    """
    g_col = ground[None, :] - c_out  # (P, 3)
    l_col = legend[None, :] - c_out
    gg = np.einsum("pc,pc->p", g_col, g_col)
    lam = (ridge * ridge) * gg + 1.0  # ridge² as a product (pow may round it otherwise)
    a11 = gg + lam
    a22 = np.einsum("pc,pc->p", l_col, l_col) + lam
    a12 = np.einsum("pc,pc->p", g_col, l_col)
    det = a11 * a22 - a12 * a12  # > 0: A is positive definite (λ ≥ 1)
    x1, x2 = (a22 - a12) / det, (a11 - a12) / det  # A⁻¹ (1, 1)
    z = g_col * x1[:, None] + l_col * x2[:, None]
    if not with_ground:
        return z
    return z, g_col * (a22 / det)[:, None] - l_col * (a12 / det)[:, None]  # A⁻¹ e₁ = (a22, −a12) / det


def _dot3(planes: np.ndarray, c: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``np.einsum("pkc,pc->pk", prof - c[:, None, :], z)`` from the colour planes
    ``planes[i] = prof[..., i]`` (``(3, P, K)`` float64), ``c`` and ``z`` ``(P, 3)``: three 2-d
    channel operations (numpy broadcasts a length-3 innermost axis slowly) without a ``(P, K, 3)``
    difference array.

    The products are summed in the order einsum's vectorised loop sums three terms,
    ``(t0 + t2) + t1`` (the same floats: checked bit-equal to the einsum on random values and
    on the refinement's own inputs).
    """
    t0 = planes[0] - c[:, 0:1]
    t0 *= z[:, 0:1]
    t2 = planes[2] - c[:, 2:3]
    t2 *= z[:, 2:3]
    t0 += t2
    t1 = planes[1] - c[:, 1:2]
    t1 *= z[:, 1:2]
    t0 += t1
    return t0


def _rises(sm: np.ndarray, b0: int, b1: int, win: int, cfg: "RefineConfig", contrast: np.ndarray):
    """Candidate rises of the smoothed fraction ``sm`` ``(P, K)`` at slopes ``b0 … b1 − 1``: a local
    maximum of the slope whose low → high change within ``win`` samples is at least
    ``cfg.min_rise`` and reaches ``cfg.min_high``, on a profile of enough contrast. Equal slopes
    (a plateau, common on 8-bit colours) are each a maximum, whatever the rounding. Returns
    ``(rise (P, b1 − b0), lo, hi)`` with ``lo, hi = _window(sm, win)``."""
    df = sm[:, 1:] - sm[:, :-1]  # np.diff
    mid_df = df[:, b0:b1]
    peak = (mid_df > 0) & (mid_df >= df[:, b0 - 1:b1 - 1] - _TIE) & (mid_df >= df[:, b0 + 1:b1 + 1] - _TIE)
    lo, hi = _window(sm, win)
    hi_b = hi[:, b0:b1]
    rise = peak & (hi_b >= cfg.min_high) & (hi_b - lo[:, b0:b1] >= cfg.min_rise) & (contrast >= cfg.min_contrast)[:, None]
    return rise, lo, hi


def _smooth3(a: np.ndarray) -> np.ndarray:
    """``a`` ``(P, K)`` smoothed along each row by the kernel (1/4, 1/2, 1/4), its end samples kept."""
    out = a.copy()
    out[:, 1:-1] = 0.25 * a[:, :-2] + 0.5 * a[:, 1:-1] + 0.25 * a[:, 2:]
    return out


def _masked_median(vals: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median over axis 1 of ``vals`` ``(P, m)`` or ``(P, m, C)`` counting only the ``valid``
    ``(P, m)`` entries (as :func:`numpy.median` of each row's valid entries; NaN for none)."""
    v = vals if vals.ndim == 3 else vals[..., None]
    s = np.sort(np.where(valid[..., None], v, np.inf), axis=1)  # the valid entries first
    n = np.count_nonzero(valid, axis=1)
    rows = np.arange(len(n))
    a, b = s[rows, np.maximum((n - 1) // 2, 0)], s[rows, n // 2]
    # the two middle entries, the same one for odd n ((a + a) / 2 = a exactly)
    out = np.where((n > 0)[:, None], (a + b) / 2, np.nan)
    return out if vals.ndim == 3 else out[:, 0]


def _at(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[p, idx[p, ...]]`` per row ``p`` (indices clipped to the row)."""
    flat = idx.reshape(len(idx), -1)
    return np.take_along_axis(a, _clip_index(flat, a.shape[1] - 1), axis=1).reshape(idx.shape)


def _clip_index(idx: np.ndarray, last: int) -> np.ndarray:
    """``np.clip(idx, 0, last)`` for integer indices (np.clip looks up the integer type's limits
    on every call, which costs more than the clipping)."""
    return np.minimum(np.maximum(idx, 0), last)


def _first(cond: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: whether any entry is true, and the index of the first true one (0 if none)."""
    return cond.any(axis=1), cond.argmax(axis=1)


#: :func:`_mid_crossing` looks for a crossing at these offsets from the rise, nearest first.
_NEAR_OFFSETS = np.array([0, -1, 1, -2, 2, -3, 3])


def _mid_crossing(g: np.ndarray, f: np.ndarray, t: np.ndarray, k: np.ndarray, mid: np.ndarray,
                  first: np.ndarray | None = None) -> np.ndarray:
    """Per row, the sub-pixel crossing of level ``mid`` by ``g`` nearest to sample ``k``.

    Samples ``j = k, k − 1, k + 1, …, k ± 3`` are tried in that order for a sign change of
    ``g − mid`` between ``j`` and ``j + 1``; without one, ``f`` is interpolated on ``[k, k + 1]``.
    ``g``, ``f``: ``(P, K)``; ``k``, ``mid``: ``(P,)``. Returns ``(P,)`` positions along ``t``.
    With ``first`` ``(P,)``, ``g`` and ``f`` hold only samples ``first … first + W − 1`` of each
    profile and ``k`` counts from ``first``; that stretch must then hold samples ``k − 3 … k + 4``.
    """
    K = g.shape[1]
    rows = np.arange(len(k))[:, None]
    j = k[:, None] + _NEAR_OFFSETS[None, :]
    jc = _clip_index(j, K - 2)  # = j where j and j + 1 are samples
    a, b = g[rows, jc], g[rows, jc + 1]
    hit = (jc == j) & ((a - mid[:, None]) * (b - mid[:, None]) <= 0) & (b != a)
    found, o = _first(hit)
    rows = rows[:, 0]
    kk = j[rows, o]  # = k without a hit (o = 0, offset 0)
    a, b = a[rows, o], b[rows, o]
    if not found.all():
        a = np.where(found, a, f[rows, _clip_index(k, K - 1)])
        b = np.where(found, b, f[rows, _clip_index(k + 1, K - 1)])
    # (mid − a) / (b − a), 0.5 where b = a (that division is not done)
    frac = np.divide(mid - a, b - a, out=np.full(len(k), 0.5), where=b != a)
    return t[kk if first is None else first + kk] + _STEP * np.clip(frac, 0.0, 1.0)


def _first_departure(d: np.ndarray, t: np.ndarray, k: np.ndarray, win: int) -> np.ndarray:
    """Per row, where the colour first departs from the background going inward, near ``k``.

    ``d`` ``(P, K)`` is the colour distance from the profile's background; the position is the
    first crossing of half-way between the background level (median outside) and the largest
    distance reached within ``win`` samples after ``k`` (anything on the board — rim, white
    border line, ground — counts), linear between samples; ``t[k]`` without a crossing.
    """
    P, K = d.shape
    cols = np.arange(K)[None, :]
    j0 = np.maximum(0, k - win)
    lo = _masked_median(d, cols < np.maximum(j0, 3)[:, None])
    j_end = np.minimum(K, k + 2 + win)
    hi = np.where((cols >= k[:, None]) & (cols < j_end[:, None]), d, -np.inf).max(axis=1)
    mid = 0.5 * (lo + hi)
    a, b = d[:, :-1], d[:, 1:]
    cross = ((cols[:, :-1] >= j0[:, None]) & (cols[:, :-1] < np.minimum(K - 1, j_end)[:, None])
             & (a < mid[:, None]) & (mid[:, None] <= b))
    found, j = _first(cross)
    rows = np.arange(P)
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = t[j] + _STEP * (mid - a[rows, j]) / (b[rows, j] - a[rows, j])
    return np.where(found, tt, t[k])


def _window(a: np.ndarray, win: int) -> tuple[np.ndarray, np.ndarray]:
    """For each sample ``k < K − 1`` of ``a`` ``(P, K)``: the minimum over ``[k − win, k]`` and the
    maximum over ``[k + 1, k + 1 + win]`` (both clipped to the profile).

    A running minimum / maximum along each row: ``cv2.erode`` / ``cv2.dilate`` with a
    ``1 × (win + 1)`` kernel anchored at its last / first sample (their default border never wins,
    which is the clipping); exact, as minima and maxima are.
    """
    if a.size == 0:
        return a[:, :-1].copy(), a[:, 1:].copy()
    ker = np.ones((1, win + 1), np.uint8)
    src = np.ascontiguousarray(a, dtype=np.float64)
    lo = cv2.erode(src, ker, anchor=(win, 0))[:, :-1]
    hi = cv2.dilate(src, ker, anchor=(0, 0))[:, 1:]
    return lo, hi


def _profile_layout(quad: np.ndarray, S: float, cfg: RefineConfig):
    """Where the profiles of the 4 edges of ``quad`` lie.

    Edge ``i`` runs from corner ``i`` to ``i + 1``, board on its right-hand side on screen
    (inside a clockwise quad). Returns ``(origin (P, 2), normal (P, 2), edge (P,), n_prof (4,))``:
    each profile's foot point on the predicted edge, its unit normal into the board, and its
    edge index; ``n_prof[i]`` is the number of profiles attempted on edge ``i``.

    The foot points lie at ``n`` evenly spaced distances from ``margin`` to ``L − margin`` along
    each edge, computed for all edges at once as :func:`numpy.linspace` computes them
    (``margin + j × step`` with ``step = (L − 2 margin) / (n − 1)``, the last one exactly
    ``L − margin``), so the same floats; a short edge gets one profile at its middle.
    """
    q = np.asarray(quad, dtype=float)
    d = q[_NEXT] - q
    lengths = np.hypot(d[:, 0], d[:, 1]).tolist()
    dl, ql = d.tolist(), q.tolist()  # Python floats: the same double arithmetic, less overhead
    n_prof, rows = [], []
    for i, L in enumerate(lengths):
        if L < 2:
            n_prof.append(0)
            continue
        ex, ey = dl[i][0] / L, dl[i][1] / L
        margin = max(cfg.end_margin * L, min(S, 0.3 * L))
        usable = L - 2 * margin
        if usable > 0:
            n = int(min(cfg.max_profiles, max(2, usable // cfg.profile_spacing_px + 1)))
            first, step, last = margin, ((L - margin) - margin) / (n - 1), L - margin
        else:
            n, first, step, last = 1, L / 2, 0.0, L / 2
        n_prof.append(n)
        # per edge: first distance, step, last distance, direction, start corner, normal, index
        rows.append((first, step, last, ex, ey, ql[i][0], ql[i][1], -ey, ex, i))
    if not rows:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int), np.array(n_prof)
    ns = np.array([n for n in n_prof if n])
    ends = np.cumsum(ns)
    per = np.array(rows)[np.repeat(np.arange(len(rows)), ns)]  # (P, 10): each profile's edge row
    j = np.arange(int(ends[-1])) - np.repeat(ends - ns, ns)  # index of the profile along its edge
    s_along = j * per[:, 1] + per[:, 0]
    s_along[ends - 1] = per[ends - 1, 2]
    origin = per[:, 5:7] + s_along[:, None] * per[:, 3:5]
    return origin, per[:, 7:9].copy(), per[:, 9].astype(int), np.array(n_prof)


def _median_u8(v: np.ndarray) -> np.ndarray:
    """:func:`numpy.median` over axis 1 of uint8 ``v`` ``(P, m, C)``, ``m ≥ 1``, as float64 (the
    middle value, or the mean of the two middle ones: exact in float64 either way)."""
    m = v.shape[1]
    s = np.sort(v, axis=1)
    mid = s[:, m // 2].astype(np.float64)
    return mid if m % 2 else (s[:, m // 2 - 1] + mid) / 2


def _edge_points(img: np.ndarray, quad: np.ndarray, colours: tuple[np.ndarray, np.ndarray], S: float,
                 cfg: RefineConfig, compiled: bool | None = None) -> list[tuple[np.ndarray, int, int]]:
    """Sub-pixel edge points along the 4 predicted edges of ``quad``.

    All profiles of all edges are sampled with one ``cv2.remap``; per profile, the colour
    unmixing, the outermost rise of the smoothed front-face fraction, the local background
    right outside it, and the level crossing give the edge point: as one compiled loop
    (:func:`signscale.detect.corner_kernels.edge_crossings`, for ``subpixel`` ``unmix`` and
    ``project``, when :data:`signscale.jit.ENABLED`; ``compiled`` overrides) or as arrays
    (:func:`_crossings_numpy`); the same points either way.

    Returns:
        Per edge: ``(points (n, 2), n_profiles inside the image, n_profiles attempted)``.
    """
    h, w = img.shape[:2]
    origin, normal, edge, n_prof = _profile_layout(quad, S, cfg)
    T = S + 3.0
    t = np.arange(-T, T + 1e-9, _STEP)
    K = len(t)
    x = origin[:, :1] + t[None, :] * normal[:, :1]  # (P, K) sample positions
    y = origin[:, 1:] + t[None, :] * normal[:, 1:]
    # origin + t · normal is monotonic in t (and so is its rounding): a profile lies inside the
    # image exactly when both of its ends do
    xe, ye = x[:, ::K - 1], y[:, ::K - 1]  # the first and last sample (K > 1)
    inside = ((xe >= 0.5) & (xe <= w - 0.5) & (ye >= 0.5) & (ye <= h - 0.5)).all(1)
    n_in = np.bincount(edge[inside], minlength=4)
    empty = np.zeros((0, 2))
    none_found = [(empty, int(n_in[i]), int(n_prof[i])) for i in range(4)]
    if not inside.any():
        return none_found
    if not inside.all():
        x, y, origin, normal, edge = x[inside], y[inside], origin[inside], normal[inside], edge[inside]
    mx = (x - 0.5).astype(np.float32)
    my = (y - 0.5).astype(np.float32)
    prof8 = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)  # (P, K, 3) uint8
    # the band |t| ≤ S: slopes b0 … b1 − 1, never the first or last one (|t| ≥ S + 2 there)
    band = np.flatnonzero(np.abs(t[:-1]) <= S)
    if not len(band):
        return none_found
    b0, b1 = int(band[0]), int(band[-1]) + 1
    kernels = jit.kernels("signscale.detect.corner_kernels", compiled) if cfg.subpixel in ("unmix", "project") else None
    if kernels is not None:
        ground, legend = (np.asarray(c, dtype=np.float64) for c in colours)
        tt, found = kernels.edge_crossings(
            prof8, t, int(np.count_nonzero(t <= -S)), b0, b1, _WIN, ground, legend, float(cfg.unmix_ridge),
            float(cfg.min_contrast), float(cfg.min_high), float(cfg.min_rise), float(cfg.min_ground),
            int(round(cfg.ground_window_px / _STEP)), bool(cfg.ground_rise), bool(cfg.adaptive_level),
            cfg.subpixel == "project")
        keep = np.flatnonzero(found)
        tt = tt[keep]
    else:
        keep, tt = _crossings_numpy(prof8, t, S, b0, b1, colours, cfg)
    if not len(keep):
        return none_found
    if len(keep) < len(origin):
        origin, normal, edge = origin[keep], normal[keep], edge[keep]
    pts = origin + tt[:, None] * normal
    # the profiles are in edge order: each edge's points are one slice
    stops = np.cumsum(np.bincount(edge, minlength=4)).tolist()
    return [(pts[a:b], int(n_in[i]), int(n_prof[i])) for i, (a, b) in enumerate(zip([0] + stops[:3], stops))]


#: the low / high windows of the rise test and the level, in samples (±2.5 px)
_WIN = int(round(2.5 / _STEP))


def _crossings_numpy(prof8: np.ndarray, t: np.ndarray, S: float, b0: int, b1: int,
                     colours: tuple[np.ndarray, np.ndarray], cfg: RefineConfig
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The edge crossings of :func:`_edge_points` as array operations over all profiles.

    ``prof8`` ``(P, K, 3)`` uint8 are the profiles sampled at ``t`` ``(K,)``; the rise is looked
    for at slopes ``b0 … b1 − 1``. Returns ``(keep, tt)``: the profiles with an edge point and
    its position along ``t``.
    """
    K = len(t)
    none = np.zeros(0, int), np.zeros(0)
    planes = prof8.transpose(2, 0, 1).astype(np.float64)  # (3, P, K): contiguous colour planes
    c_out = _median_u8(prof8[:, :int(np.count_nonzero(t <= -S))])  # (P, 3): the outer samples lead t
    ground, legend = colours
    u = ground[None, :] - c_out
    contrast = _row_norm(u)
    unmix = cfg.subpixel in ("unmix", "project")
    ground_test = unmix and cfg.min_ground > 0
    if ground_test:
        z, z_ground = _unmix_weights(c_out, ground, legend, cfg.unmix_ridge, with_ground=True)
        frac = _dot3(planes, c_out, z)
    elif unmix:
        frac = _dot3(planes, c_out, _unmix_weights(c_out, ground, legend, cfg.unmix_ridge))
    else:
        frac = _dot3(planes, c_out, u) / np.maximum(contrast ** 2, 1e-9)[:, None]
    sm = _smooth3(frac)
    win = _WIN
    # the outermost rise into the board (from background or a side face)
    rise, lo, hi = _rises(sm, b0, b1, win, cfg, contrast)
    if ground_test:  # the rise must lead into ground colour (the outer rim), not only a light one
        b_sm = _smooth3(_dot3(planes, c_out, z_ground))
        rise &= _window(b_sm, int(round(cfg.ground_window_px / _STEP)))[1][:, b0:b1] >= cfg.min_ground
    found, k = _first(rise)
    if ground_test and cfg.ground_rise and not found.all():
        # no such rise: the outermost rise of the ground fraction alone (the outer end of the
        # profile on an arm, a light gap before the board: both "front face" against the arm)
        fb, kb = _first(_rises(b_sm, b0, b1, win, cfg, contrast)[0])
        k, found = np.where(found, k, kb), found | fb
    keep = np.flatnonzero(found)
    if not len(keep):
        return none
    k = k[keep] + b0
    if len(keep) < len(found):
        frac, c_out = frac[keep], c_out[keep]
    rows = np.arange(len(keep))
    if unmix:
        # background right outside this rise (the far end of the profile may be another object):
        # the samples with t[k] − 3.5 ≤ t ≤ t[k] − 1.5, which are among k − 7 … k − 3
        cols = k[:, None] + np.arange(-7, -2)
        cc = np.maximum(cols, 0)
        tc, tk = t[cc], t[k][:, None]
        sel = (cols >= 0) & (tc >= tk - 3.5) & (tc <= tk - 1.5)
        near = prof8[keep[:, None], cc]  # (P, 5, 3) uint8
        full = sel.all(axis=1)
        if (full | (~sel[:, 0] & sel[:, 1:].all(axis=1))).all():
            # the usual windows: all 5 samples, or the last 4 where the window starts before the
            # profile (or the rounding of t drops its first sample)
            c_loc = _median_u8(near)
            if not full.all():
                part = np.flatnonzero(~full)
                c_loc[part] = _median_u8(near[part, 1:])
            ok = _row_norm(ground[None, :] - c_loc) >= cfg.min_contrast
        else:
            c_loc = _masked_median(near.astype(np.float64), sel)
            # c_loc is NaN only without selected samples, which fails the first test anyway
            ok = (np.count_nonzero(sel, axis=1) >= 2) & (_row_norm(ground[None, :] - c_loc) >= cfg.min_contrast)
        c_loc = np.where(ok[:, None], c_loc, c_out)
        if cfg.subpixel == "unmix":
            z = _unmix_weights(c_loc, ground, legend, cfg.unmix_ridge)
        else:
            u_loc = ground[None, :] - c_loc
            z = u_loc / np.einsum("pc,pc->p", u_loc, u_loc)[:, None]
        # g is used at samples k − win … k + 1 + win only (its low / high window around the rise
        # and the crossing search, k − 3 … k + 4), so it is computed there when that stretch lies
        # inside every profile (always: the band ends 3 px before the profile ends), else on
        # whole profiles; the same values either way
        if k.min() >= win and k.max() + win + 1 <= K - 1:
            span = k[:, None] + np.arange(-win, win + 2)  # (P, 2 win + 2)
            g = _dot3(planes[:, keep[:, None], span], c_loc, z)
            if not ok.all():
                g = np.where(ok[:, None], g, frac[rows[:, None], span])
            k_g, first = np.full(len(k), win), k - win  # k within the stretch, its first sample
        else:
            planes = planes[:, keep]
            g = _dot3(planes, c_loc, z) if ok.all() else np.where(ok[:, None], _dot3(planes, c_loc, z), frac)
            k_g, first = k, None
        # half-way between background (0) and the board level reached; a thin rim that blur
        # keeps below 1 (white line right behind it) sets a lower level
        g_lo, g_hi = _window(g, win)
        lo_l = np.clip(g_lo[rows, k_g], 0.0, 1.0)
        hi_l = np.clip(g_hi[rows, k_g], 0.0, 1.0)
        level = 0.5 * (lo_l + hi_l) if cfg.adaptive_level else np.full(len(k), 0.5)
        tt = _mid_crossing(g, g, t, k_g, level, first)
    elif cfg.subpixel == "distance":
        # uint8 − float64 is float64 of the same values as from a float copy
        tt = _first_departure(np.linalg.norm(prof8[keep] - c_out[:, None, :], axis=2), t, k, win)
    else:
        tt = _mid_crossing(frac, sm[keep], t, k, 0.5 * (lo[keep, k] + hi[keep, k]))
    return keep, tt


def fit_edge(quad: np.ndarray, i: int, pts: np.ndarray, n_in: int, S: float, cfg: RefineConfig,
             rng: np.random.Generator, pred_lines: np.ndarray | None = None) -> EdgeFit:
    """Fit a line to the edge points ``pts`` of edge ``i`` (0 top, 1 right, 2 bottom, 3 left) of
    ``quad`` (``n_in`` profiles of that edge lay inside the image) and check it.
    ``pred_lines``: :func:`quad_lines` of ``quad`` when the caller has them."""
    p0, p1 = quad[i], quad[(i + 1) % 4]
    name = EDGE_NAMES[i]
    ef = EdgeFit(name, "failed", n_profiles=n_in, n_points=len(pts), points=pts)
    if n_in == 0:
        ef.reason = "edge outside the image"
        return ef
    need = max(cfg.min_inliers, int(math.ceil(cfg.min_inlier_frac * n_in)))
    if len(pts) < need:
        ef.reason = f"too few edge points ({len(pts)} of {n_in} profiles, need {need})"
        return ef
    line, inl = ransac_line(pts, cfg.inlier_px, rng)
    ef.n_inliers = int(np.count_nonzero(inl))
    if line is None or ef.n_inliers < need:
        ef.reason = f"too few inliers ({ef.n_inliers} of {n_in} profiles, need {need})"
        return ef
    pred = (quad_lines(quad) if pred_lines is None else pred_lines)[i]
    if line[:2] @ pred[:2] < 0:
        line = -line
    p_in = pts[inl]
    r = p_in @ line[:2] - line[2]
    ef.rms_px = math.sqrt(float(np.add.reduce(r * r)) / len(r))  # = np.sqrt(np.mean(r ** 2))
    ef.line = line
    turn = math.degrees(math.acos(min(max(float(line[:2] @ pred[:2]), -1.0), 1.0)))
    mid = 0.5 * (p0 + p1)
    move = abs(float(mid @ line[:2] - line[2]))
    along = np.array([-line[1], line[0]])
    a_in, a_all = p_in @ along, pts @ along
    span_in = float(a_in.max() - a_in.min()) if ef.n_inliers > 1 else 0.0
    span_all = float(a_all.max() - a_all.min()) if len(pts) > 1 else 0.0
    if ef.rms_px > cfg.max_rms_px:
        ef.reason = f"residual {ef.rms_px:.2f} px > {cfg.max_rms_px}"
    elif turn > cfg.max_turn_deg:
        ef.reason = f"turned {turn:.1f}° > {cfg.max_turn_deg}°"
    elif span_all > 0 and span_in < cfg.min_span_frac * span_all:
        ef.reason = f"inliers cover only {span_in:.0f} of {span_all:.0f} px of the edge"
    elif move > S + 1.0:
        ef.reason = f"moved {move:.1f} px > search band {S:.1f}"
    else:
        ef.status = "fitted"
    return ef


# ---------------------------------------------------------------- whole quad


def _auto_search(quad: np.ndarray) -> float:
    q = np.asarray(quad, float)
    d = q[_NEXT] - q
    return min(max(0.1 * float(np.hypot(d[:, 0], d[:, 1]).min()), 5.0), 9.0)


def _one_pass(img: np.ndarray, quad: np.ndarray, S: float, cfg: RefineConfig,
              ground: tuple[np.ndarray, np.ndarray] | None
              ) -> tuple[np.ndarray | None, str, list[EdgeFit], tuple[np.ndarray, np.ndarray] | None]:
    """One refinement pass → (new quad or None, reason, edge fits, (ground, legend) colours)."""
    if ground is None:
        ground = ground_colour(img, quad, S + 1.0)
    if ground is None:
        return None, "board interior too small to estimate its colour", [], None
    rng = _rng0()
    pred = quad_lines(quad)
    edges = [fit_edge(quad, i, pts, n_in, S, cfg, rng, pred)
             for i, (pts, n_in, _) in enumerate(_edge_points(img, quad, ground, S, cfg))]
    ok = [e.status == "fitted" for e in edges]
    if sum(ok) < cfg.min_fitted_edges:
        why = "; ".join(f"{e.name}: {e.reason}" for e in edges if e.status != "fitted")
        return None, f"only {sum(ok)} of 4 edges fitted ({why})", edges, ground
    lines = np.array([e.line if e.status == "fitted" else pred[i] for i, e in enumerate(edges)])
    new = corners_from_lines(lines)
    if new is None or not np.all(np.isfinite(new)):
        return None, "adjacent edge lines are parallel", edges, ground
    if not is_simple_quad(new) or not is_convex_quad(new):
        return None, "refined quad is not convex", edges, ground
    shift = _row_norm(new - quad)
    lim = cfg.max_shift_factor * S
    if shift.max() > lim:
        return None, f"corner {int(shift.argmax())} would move {shift.max():.1f} px > {lim:.1f}", edges, ground
    a0, a1 = abs(_area(quad)), abs(_area(new))
    if a0 <= 0 or not (1 / cfg.area_ratio <= a1 / a0 <= cfg.area_ratio):
        return None, f"area changes by ×{a1 / max(a0, 1e-9):.2f}", edges, ground
    kept_edges = [e.name for e in edges if e.status != "fitted"]
    return new, ("predicted line kept for " + ", ".join(kept_edges)) if kept_edges else "", edges, ground


_RNG0 = threading.local()


def _rng0() -> np.random.Generator:
    """A generator in the state of ``np.random.default_rng(0)``: one per thread, reset on each
    call (seeding a new one costs more than a pass's RANSAC draws). Valid until the next call
    in the same thread."""
    gen = getattr(_RNG0, "gen", None)
    if gen is None:
        gen = _RNG0.gen = np.random.default_rng(0)
        _RNG0.state = gen.bit_generator.state
    else:
        gen.bit_generator.state = _RNG0.state
    return gen


def _as_image(image_bgr: np.ndarray) -> np.ndarray:
    if not isinstance(image_bgr, np.ndarray):
        raise ValueError(f"expected an image array, got {type(image_bgr).__name__}")
    img = image_bgr
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected a BGR image of shape (h, w, 3) or a grey (h, w) image, got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {img.dtype}")
    return img


def refine_board_quad(image_bgr: np.ndarray, quad, *, search_px: float | None = None,
                      config: RefineConfig | None = None) -> RefineResult:
    """Move a predicted board quad onto the board's front-face edges in the image.

    Args:
        image_bgr: ``(h, w, 3)`` uint8 BGR photo (a grey ``(h, w)`` image is accepted).
        quad: 4 predicted corners (any array-like of shape ``(4, 2)``, image px, TL, TR, BR,
            BL; other cyclic orders are canonicalised with :func:`order_corners`).
        search_px: half-width of the band searched around each predicted edge (px); overrides
            ``config.search_px``; default ``clip(0.1 × shorter side, 5, 9)``.
        config: thresholds (:class:`RefineConfig`).

    Returns:
        A :class:`RefineResult`. ``status`` is ``refined`` when at least 3 edges were fitted
        and the result passed the checks, else ``kept`` (``quad`` = the input) with the reason.
        It never raises for image content; only malformed arguments raise.

    Raises:
        ValueError: the image is not a uint8 (h, w, 3)/(h, w) array, or ``quad`` is not 4
            finite points, or ``search_px`` is not positive.
    """
    cfg = config or RefineConfig()
    img = _as_image(image_bgr)
    q_in = np.asarray(quad, dtype=float)
    if q_in.shape != (4, 2):
        raise ValueError(f"quad must have shape (4, 2), got {q_in.shape}")
    if not np.all(np.isfinite(q_in)):
        raise ValueError("quad has non-finite coordinates")
    S = search_px if search_px is not None else cfg.search_px
    if S is not None and not (float(S) > 0):
        raise ValueError(f"search_px must be > 0, got {S}")
    try:
        q0 = order_corners(q_in)
    except QuadError as exc:  # pragma: no cover - shape/finite already checked
        raise ValueError(f"quad: {exc}") from None
    S = float(S) if S is not None else _auto_search(q0)
    nan4 = np.full(4, np.nan)

    def kept(reason: str, edges: list[EdgeFit], ground) -> RefineResult:
        g = tuple(float(v) for v in ground[0]) if ground is not None else None
        res = [e.rms_px for e in edges] if len(edges) == 4 else nan4
        return RefineResult(q0.copy(), "kept", reason, q0.copy(), np.zeros(4), np.asarray(res, float), edges, g, S, 0)

    if not is_simple_quad(q0) or not is_convex_quad(q0) or abs(_area(q0)) < 16.0:
        return kept("input quad is not a convex quad of at least 16 px²", [], None)
    new, reason, edges, ground = _one_pass(img, q0, S, cfg, None)
    if new is None:
        return kept(reason, edges, ground)
    passes = 1
    if cfg.second_pass:
        S2 = cfg.second_pass_px or max(3.0, S / 3.0)
        new2, reason2, edges2, _ = _one_pass(img, new, S2, cfg, ground)
        if new2 is not None and np.linalg.norm(new2 - q0, axis=1).max() <= cfg.max_shift_factor * S:
            new, reason, edges, passes = new2, reason2, edges2, 2
    if cfg.clamp:
        h, w = img.shape[:2]
        new = np.column_stack([new[:, 0].clip(0, w), new[:, 1].clip(0, h)])
    shift = np.linalg.norm(new - q0, axis=1)
    g = tuple(float(v) for v in ground[0])
    return RefineResult(new, "refined", reason, q0.copy(), shift, np.array([e.rms_px for e in edges], float),
                        edges, g, S, passes)


# ---------------------------------------------------------------- a start from the board's colour region

#: :func:`region_quad`: the search window reaches this fraction of the box's size beyond it.
REGION_MARGIN = 0.25


def region_quad(image_bgr: np.ndarray, box) -> np.ndarray | None:
    """A start for :func:`refine_board_quad` from the board's colour region, for a board whose
    predicted corners are too far off to refine (strong perspective: the pose model's keypoints
    then lie up to tens of px from a sheared board's corners, while its box still covers it).

    1. The ground colour: :func:`ground_colour` in the middle of the box (its central half in
       each direction: on the board even where the predicted corners are far off).
    2. Around ``box`` (``x1, y1, x2, y2``, widened by :data:`REGION_MARGIN` of its size each
       side), the pixels whose colour lies within ``τ`` of the ground colour, ``τ`` half the
       median distance of the window's border pixels from it (clipped to 20–80 BGR units): what
       is as far from the background as from the board's own colour is not board.
    3. A closing (a square of 8 % of the box's shorter side) fills the legend; the connected
       region with most pixels inside the box (at least 30 % of the box) is the board.
    4. Its convex hull, simplified (Douglas–Peucker, tolerance 1–10 % of its perimeter) until it
       has 4 vertices: the quad, in canonical order. ``None`` when it never has exactly 4 (a
       board cut by an occluder into a shape of more sides is left to the other starts).

    The result is only a start: the caller refines it (and keeps it only when that refines).
    """
    img = _as_image(image_bgr)
    h, w = img.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    bw, bh = x2 - x1, y2 - y1
    if not (bw > 4 and bh > 4):
        return None
    X0, Y0 = int(max(0.0, x1 - REGION_MARGIN * bw)), int(max(0.0, y1 - REGION_MARGIN * bh))
    X1, Y1 = int(min(w, x2 + REGION_MARGIN * bw + 1)), int(min(h, y2 + REGION_MARGIN * bh + 1))
    if X1 - X0 < 8 or Y1 - Y0 < 8:
        return None
    mid = np.array([[x1 + bw / 4, y1 + bh / 4], [x2 - bw / 4, y1 + bh / 4], [x2 - bw / 4, y2 - bh / 4],
                    [x1 + bw / 4, y2 - bh / 4]])
    colours = ground_colour(img, mid, 0.0)
    if colours is None:
        return None
    win = img[Y0:Y1, X0:X1].astype(np.float32)
    d = np.linalg.norm(win - colours[0].astype(np.float32)[None, None, :], axis=2)
    border = np.concatenate([d[0], d[-1], d[1:-1, 0], d[1:-1, -1]])
    tau = float(np.clip(0.5 * np.median(border), 20.0, 80.0))
    k = max(3, int(0.08 * min(bw, bh)) | 1)
    mask = cv2.morphologyEx((d < tau).astype(np.uint8), cv2.MORPH_CLOSE,
                            cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    n, labels, _, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    inside = labels[max(0, int(y1) - Y0):max(0, int(y2) - Y0), max(0, int(x1) - X0):max(0, int(x2) - X0)]
    counts = np.bincount(inside.ravel(), minlength=n)
    counts[0] = 0
    best = int(counts.argmax())
    if counts[best] < 0.3 * bw * bh:
        return None
    contours, _ = cv2.findContours((labels == best).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(max(contours, key=cv2.contourArea))
    perimeter = cv2.arcLength(hull, True)
    for eps in np.linspace(0.01, 0.1, 19):
        poly = cv2.approxPolyDP(hull, float(eps) * perimeter, True)
        if len(poly) < 4:
            return None
        if len(poly) == 4:
            # pixel (c, r) of the window covers [c, c + 1): its centre is c + 0.5 (annotation frame)
            try:
                return order_corners(poly.reshape(4, 2).astype(float) + np.array([X0 + 0.5, Y0 + 0.5]))
            except QuadError:
                return None
    return None


# ---------------------------------------------------------------- a board hung below its arm

#: :func:`top_below_arm`: an arm box qualifies when it spans at least this fraction of the
#: board's width, is at most :data:`ARM_MAX_HEIGHT` board heights (or :data:`ARM_MAX_HEIGHT_PX`)
#: tall — a pipe seen from the side (boxed 0.3–0.4 board heights tall on small boards), not the
#: loose box of an arm behind the board (0.44 on the one seen, a night scene) — its top is
#: above the quad's top edge, and its bottom lies :data:`ARM_MIN_DEPTH_PX` px to
#: :data:`ARM_MAX_DEPTH` board heights below that edge.
ARM_MIN_OVERLAP = 0.5
ARM_MAX_HEIGHT = 0.4
ARM_MAX_HEIGHT_PX = 8.0
ARM_MIN_DEPTH_PX = 3.0
ARM_MAX_DEPTH = 0.3
#: The board found below the arm must start at most this many px above the arm box's bottom
#: (a board that starts higher is in front of the arm, whose box then reaches into it: on the
#: scenes 0.5–1.5 px higher, against 0.0–2.5 px lower where the top edge was on the arm), and
#: the ground and legend colours must differ by at least :data:`ARM_MIN_CONTRAST` (BGR units).
ARM_BOX_SLACK_PX = 0.25
ARM_MIN_CONTRAST = 30.0
#: Colour distances from the board's ground colour, in units of the ground–legend distance:
#: the quad's rows above the arm box's bottom are not board when their median is at least
#: :data:`ARM_NOT_BOARD` (measured: an arm or the sky 0.45–1.1 there, the board's own rim and
#: border under 0.3 when the quad's top edge is right); the board starts after a profile's last
#: sample at or above :data:`ARM_BOARD_LEVEL`.
ARM_NOT_BOARD = 0.45
ARM_BOARD_LEVEL = 0.3
#: Profiles along the top edge (its middle 70 %) and the least that must find the board's start.
ARM_PROFILES = 25
ARM_MIN_PROFILES = 8


def top_below_arm(image_bgr: np.ndarray, quad, arm_boxes) -> tuple[np.ndarray, dict] | None:
    """A board quad whose top edge was put on the arm the board hangs from, moved down to the
    board's top edge; ``None`` when the quad's top is not on an arm.

    The refinement's known miss (module doc, step 2): an arm that lies wholly inside the search
    band, sky on both sides, unmixes as ground colour and is taken for the board's rim, so the
    quad's top edge lands on the arm's top, 2–10 px above the board (validation and test
    scenes: quads 8–30 % too tall, which shifts every ratio to the board height and the
    aspect). The structure detector boxes that arm; with its box:

    1. The arm qualifies (:data:`ARM_MIN_OVERLAP`, :data:`ARM_MAX_HEIGHT`,
       :data:`ARM_MIN_DEPTH_PX`, :data:`ARM_MAX_DEPTH`): it spans the board, its box reaches
       above the quad's top edge and ends a few px below it (the lowest such arm is used).
    2. The board's ground colour (:func:`ground_colour`, inset below the arm). Profiles run
       down the board from the top edge (:data:`ARM_PROFILES`, along the left and right edges'
       direction, bilinear, 0.5 px steps) to 4 px below the arm box's bottom; each sample is
       its colour distance from the ground colour over the ground–legend distance.
    3. The quad's rows above the arm box's bottom must not be board (median
       ≥ :data:`ARM_NOT_BOARD`; ground and legend at least :data:`ARM_MIN_CONTRAST` apart):
       otherwise the top edge is the board's (a board in front of its arm, or a loose arm box)
       and nothing changes.
    4. On each profile the board starts after its last sample at or above
       :data:`ARM_BOARD_LEVEL`: the edge is where the profile falls through the middle between
       that last high (the arm or the gap's sky) and the board below. The median over at least
       :data:`ARM_MIN_PROFILES` profiles is the shift; a board that starts more than
       :data:`ARM_BOX_SLACK_PX` above the arm box's bottom is not below the arm (nothing
       changes). The top edge moves down by the shift, parallel, and its corners are
       re-intersected with the left and right edges.

    Args:
        image_bgr: the photo (as :func:`refine_board_quad`).
        quad: the board quad (TL, TR, BR, BL, image px).
        arm_boxes: the arms' boxes (``x1, y1, x2, y2``, image px) near the board.

    Returns:
        ``(quad, detail)`` (``detail``: the arm box's depth below the old top edge, the shift
        and the median colour distance above the arm's bottom, px / units) or ``None`` (also
        for a quad that is not 4 finite points or is degenerate).
    """
    img = _as_image(image_bgr)
    q = np.asarray(quad, dtype=float)
    if q.shape != (4, 2) or not np.all(np.isfinite(q)):
        return None
    try:
        q = order_corners(q)
    except QuadError:  # a degenerate quad: nothing to move
        return None
    h_px = 0.5 * (float(np.hypot(*(q[3] - q[0]))) + float(np.hypot(*(q[2] - q[1]))))
    x0, x1 = float(q[:, 0].min()), float(q[:, 0].max())
    if not (h_px > 0 and x1 > x0):
        return None
    arm = None
    for b in arm_boxes:
        ax0, ay0, ax1, ay1 = (float(v) for v in b)
        overlap = (min(x1, ax1) - max(x0, ax0)) / (x1 - x0)
        xm = 0.5 * (max(x0, ax0) + min(x1, ax1))  # the top edge's height where the arm is
        f = (xm - q[0, 0]) / (q[1, 0] - q[0, 0]) if q[1, 0] != q[0, 0] else 0.5
        y_top = q[0, 1] + f * (q[1, 1] - q[0, 1])
        depth = ay1 - y_top
        if (overlap >= ARM_MIN_OVERLAP and ay1 - ay0 <= max(ARM_MAX_HEIGHT * h_px, ARM_MAX_HEIGHT_PX) and ay0 <= y_top
                and ARM_MIN_DEPTH_PX <= depth <= ARM_MAX_DEPTH * h_px and (arm is None or depth > arm)):
            arm = depth
    if arm is None:
        return None
    colours = ground_colour(img, q, arm + 2.0)
    if colours is None:
        return None
    ground, legend = colours
    unit = float(np.linalg.norm(ground - legend))
    if unit < ARM_MIN_CONTRAST:
        return None
    s = np.linspace(0.15, 0.85, ARM_PROFILES)[:, None]
    top, bottom = q[0] + s * (q[1] - q[0]), q[3] + s * (q[2] - q[3])
    down = (bottom - top) / np.hypot(*(bottom - top).T)[:, None]
    t = np.arange(0.5, arm + 4.0 + 1e-9, _STEP)
    pts = top[:, None, :] + t[None, :, None] * down[:, None, :]  # (profiles, samples, xy)
    # pixel (c, r) has its centre at (c + 0.5, r + 0.5): remap samples at x − 0.5, y − 0.5
    mx, my = (pts[..., 0] - 0.5).astype(np.float32), (pts[..., 1] - 0.5).astype(np.float32)
    cols = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    d = np.linalg.norm(cols - ground, axis=2) / unit
    above = t <= arm - _STEP
    if not above.any():
        return None
    level_above = float(np.median(d[:, above]))
    if level_above < ARM_NOT_BOARD:
        return None
    starts = []
    for row in d:
        high = np.flatnonzero(row >= ARM_BOARD_LEVEL)
        if len(high) == 0 or high[-1] >= len(row) - 2:
            continue  # no arm on this profile, or no board after it
        k = int(high[-1])
        j = max(0, k - 3) + int(np.argmax(row[max(0, k - 3):k + 1]))  # the arm's or the gap's last high
        mid = 0.5 * (row[j] + float(np.median(row[k + 1:])))
        m = j + int(np.flatnonzero(row[j:] < mid)[0])
        frac = (row[m - 1] - mid) / max(row[m - 1] - row[m], 1e-9)
        starts.append(t[m - 1] + frac * (t[m] - t[m - 1]))
    if len(starts) < ARM_MIN_PROFILES:
        return None
    shift = float(np.median(starts))
    if shift < arm - ARM_BOX_SLACK_PX:
        return None
    off = down.mean(axis=0) * shift
    lines = quad_lines(q)  # top, right, bottom, left
    lines[0, 2] = float(lines[0, :2] @ (q[0] + off))  # the top edge, moved down (parallel)
    tl, tr = intersect(lines[0], lines[3]), intersect(lines[0], lines[1])
    if tl is None or tr is None:
        return None
    new = np.array([tl, tr, q[2], q[3]], dtype=float)
    if not (is_simple_quad(new) and is_convex_quad(new)):
        return None
    return new, {"arm_depth_px": round(arm, 2), "shift_px": round(shift, 2), "level_above": round(level_above, 3),
                 "profiles": len(starts)}
