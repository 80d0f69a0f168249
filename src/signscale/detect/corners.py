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
   OUTERMOST rise of that fraction from background (≤ 0.3) to board (≥ 0.7) inside the band;
   its sub-pixel position is the crossing of the mid level between the local low and high.
   Outermost matters: going inward the profile also crosses the white border line, whose inner
   edge (white → ground) is another rise; the board's outer rim (ground colour, ≥ H/20 wide)
   always lies outside it. Sides of the board box (its thickness; grey metal) lie outside the
   front face, so the front-face edge — the annotated one — is the rise into ground colour.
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

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..geometry.quad import QuadError, is_simple_quad, order_corners, quad_area

#: Edge names in quad order: edge i runs from corner i to corner i + 1 (TL→TR is ``top``).
EDGE_NAMES = ("top", "right", "bottom", "left")

_STEP = 0.5  # profile sampling step (px)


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
            contrast (see :func:`_front_fraction`).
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
    out = np.zeros((4, 3))
    for i in range(4):
        p, r = q[i], q[(i + 1) % 4]
        d = r - p
        n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12)
        out[i] = (n[0], n[1], float(n @ p))
    return out


def intersect(l1: np.ndarray, l2: np.ndarray) -> np.ndarray | None:
    """Intersection of two lines ``a x + b y = c``; ``None`` when (nearly) parallel."""
    a = np.array([[l1[0], l1[1]], [l2[0], l2[1]]], dtype=float)
    det = float(np.linalg.det(a))
    if abs(det) < 1e-6:
        return None
    return np.linalg.solve(a, np.array([l1[2], l2[2]], dtype=float))


def corners_from_lines(lines: np.ndarray) -> np.ndarray | None:
    """Corner i = intersection of edge i − 1 and edge i (TL = left ∩ top, ...); ``None`` if parallel."""
    pts = []
    for i in range(4):
        p = intersect(lines[i - 1], lines[i])
        if p is None:
            return None
        pts.append(p)
    return np.array(pts)


def is_convex_quad(quad: np.ndarray) -> bool:
    """True when the quad (in its vertex order) is strictly convex and clockwise on screen."""
    q = np.asarray(quad, dtype=float)
    for i in range(4):
        a, b, c = q[i], q[(i + 1) % 4], q[(i + 2) % 4]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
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
    """Total-least-squares line through ``(n, 2)`` points: (unit normal, point on the line)."""
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return vt[-1], c


def ransac_line(pts: np.ndarray, tol: float, rng: np.random.Generator, iters: int = 80
                ) -> tuple[np.ndarray | None, np.ndarray]:
    """Robust line through ``(n, 2)`` points.

    RANSAC over point pairs (best = most points within ``tol``, ties by smaller residual sum),
    then two rounds of total least squares on the inliers.

    Returns:
        ``(line, inlier_mask)`` with ``line = (a, b, c)``, ``a x + b y = c``, ``(a, b)`` unit
        (orientation not fixed); ``(None, all-False)`` for fewer than 2 points.
    """
    n = len(pts)
    if n < 2:
        return None, np.zeros(n, bool)
    best, best_key = None, None
    if n <= 12:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    else:
        pairs = [tuple(rng.choice(n, 2, replace=False)) for _ in range(iters)]
    for i, j in pairs:
        d = pts[j] - pts[i]
        nrm = float(np.hypot(*d))
        if nrm < 1e-9:
            continue
        nv = np.array([-d[1], d[0]]) / nrm
        r = np.abs((pts - pts[i]) @ nv)
        inl = r <= tol
        key = (int(inl.sum()), -float(np.minimum(r, tol).sum()))
        if best_key is None or key > best_key:
            best_key, best = key, inl
    if best is None or best.sum() < 2:
        return None, np.zeros(n, bool)
    inl = best
    line = None
    for _ in range(2):
        nv, c = fit_line_tls(pts[inl])
        line = np.array([nv[0], nv[1], float(nv @ c)])
        r = np.abs(pts @ nv - line[2])
        new = r <= tol
        if new.sum() < 2:
            break
        inl = new
    return line, inl


# ---------------------------------------------------------------- colour


def ground_colour(img: np.ndarray, quad: np.ndarray, inset: float
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """Board ground and legend colours (B, G, R floats) from the pixels inside ``quad`` inset by
    ``inset`` px.

    The larger of two k-means clusters is the ground, the other the legend (white text,
    arrows, border line); ``None`` when fewer than 8 pixels are available.
    """
    h, w = img.shape[:2]
    q = None
    for d in (inset, inset / 2, 1.0, 0.0):
        q = inset_quad(quad, d) if d > 0 else np.asarray(quad, float)
        if q is None:
            continue
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, [np.round((q - 0.5) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        ys, xs = np.nonzero(mask)
        if len(ys) >= 30:
            break
    else:
        return None
    if q is None or len(ys) < 8:
        return None
    px = img[ys, xs].reshape(-1, 3).astype(np.float32)
    if len(px) > 4000:
        sel = np.random.default_rng(0).choice(len(px), 4000, replace=False)
        px = px[sel]
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(px, 2, None, crit, 2, cv2.KMEANS_PP_CENTERS)
    counts = np.bincount(labels.reshape(-1), minlength=2)
    order = np.argsort(-counts)
    return centres[order[0]].astype(np.float64), centres[order[1]].astype(np.float64)


# ---------------------------------------------------------------- one edge


def _front_fraction(prof: np.ndarray, c_out: np.ndarray, ground: np.ndarray, legend: np.ndarray,
                    ridge: float = 0.15) -> np.ndarray:
    """Per sample, the fraction of the board's front face (ground + legend) in its colour.

    Each colour ``c`` is unmixed as ``background + b·(ground − background) + w·(legend −
    background)`` by ridge-regularised least squares (per profile: ``c_out`` is that profile's
    background); the front-face fraction is ``b + w``. Anti-aliasing and blur mix colours
    linearly, so the fraction crosses 0.5 at the front-face edge whatever lies right inside it
    (the outer rim, the white border line or the ground). The ridge (``ridge`` × |ground −
    background|, squared) shrinks towards the background, so a legend colour close to the
    background (white board text under an overcast sky) cannot turn noise into front face.

    Args:
        prof: ``(P, K, 3)`` profile colours; c_out: ``(P, 3)``; ground, legend: ``(3,)``.

    Returns:
        ``(P, K)`` fractions (not clipped).
    """
    g_col = ground[None, :] - c_out  # (P, 3)
    l_col = legend[None, :] - c_out
    m = np.stack([g_col, l_col], axis=2)  # (P, 3, 2)
    lam = (ridge ** 2) * np.einsum("pc,pc->p", g_col, g_col) + 1.0
    mtm = np.einsum("pci,pcj->pij", m, m) + lam[:, None, None] * np.eye(2)[None]
    rhs = np.einsum("pci,pkc->pki", m, prof - c_out[:, None, :])  # (P, K, 2)
    coef = np.linalg.solve(mtm[:, None], rhs[..., None])[..., 0]  # (P, K, 2)
    return coef.sum(axis=2)


def _mid_crossing(g: np.ndarray, f: np.ndarray, t: np.ndarray, k: int, mid: float) -> float:
    """Sub-pixel crossing of level ``mid`` by the board fraction nearest to sample ``k``."""
    kk = None
    for j in sorted(range(max(0, k - 3), min(len(t) - 1, k + 4)), key=lambda j: abs(j - k)):
        if (g[j] - mid) * (g[j + 1] - mid) <= 0 and g[j + 1] != g[j]:
            kk = j
            break
    if kk is None:
        kk, a, b = k, f[k], f[k + 1]
    else:
        a, b = g[kk], g[kk + 1]
    return float(t[kk] + _STEP * float(np.clip((mid - a) / (b - a) if b != a else 0.5, 0.0, 1.0)))


def _first_departure(d: np.ndarray, t: np.ndarray, k: int, win: int) -> float:
    """Where the colour first departs from the background going inward, near sample ``k``.

    ``d`` is the colour distance from the profile's background; the position is the first
    crossing of half-way between the background level (median outside) and the largest
    distance reached within ``win`` samples after ``k`` (anything on the board — rim, white
    border line, ground — counts), linear between samples.
    """
    j0 = max(0, k - win)
    lo = float(np.median(d[:max(j0, 3)]))
    hi = float(d[k:min(len(d), k + 2 + win)].max())
    mid = 0.5 * (lo + hi)
    for j in range(j0, min(len(d) - 1, k + 2 + win)):
        if d[j] < mid <= d[j + 1]:
            return float(t[j] + _STEP * (mid - d[j]) / (d[j + 1] - d[j]))
    return float(t[k])


def _edge_points(img: np.ndarray, p0: np.ndarray, p1: np.ndarray, colours: tuple[np.ndarray, np.ndarray], S: float,
                 cfg: RefineConfig) -> tuple[np.ndarray, int, int]:
    """Sub-pixel edge points along the predicted edge ``p0 → p1`` (board on its right-hand side
    on screen, i.e. inside a clockwise quad).

    Returns:
        ``(points (n, 2), n_profiles inside the image, n_profiles attempted)``.
    """
    h, w = img.shape[:2]
    d = p1 - p0
    L = float(np.hypot(*d))
    if L < 2:
        return np.zeros((0, 2)), 0, 0
    e = d / L
    nrm = np.array([-e[1], e[0]])  # into the board
    margin = max(cfg.end_margin * L, min(S, 0.3 * L))
    usable = L - 2 * margin
    n_prof = int(min(cfg.max_profiles, max(2, usable // cfg.profile_spacing_px + 1))) if usable > 0 else 1
    s = np.linspace(margin, L - margin, n_prof) if usable > 0 else np.array([L / 2])
    T = S + 3.0
    t = np.arange(-T, T + 1e-9, _STEP)
    xy = p0 + s[:, None, None] * e + t[None, :, None] * nrm  # (P, K, 2)
    inside = ((xy[..., 0] >= 0.5) & (xy[..., 0] <= w - 0.5) & (xy[..., 1] >= 0.5) & (xy[..., 1] <= h - 0.5)).all(1)
    n_in = int(inside.sum())
    if n_in == 0:
        return np.zeros((0, 2)), 0, n_prof
    xy = xy[inside]
    s = s[inside]
    mx = (xy[..., 0] - 0.5).astype(np.float32)
    my = (xy[..., 1] - 0.5).astype(np.float32)
    prof = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)  # (P,K,3)
    k_out = t <= -S
    c_out = np.median(prof[:, k_out], axis=1)  # (P, 3)
    ground, legend = colours
    u = ground[None, :] - c_out
    contrast = np.linalg.norm(u, axis=1)
    if cfg.subpixel in ("unmix", "project"):
        frac = _front_fraction(prof, c_out, ground, legend, cfg.unmix_ridge)
    else:
        frac = np.einsum("pkc,pc->pk", prof - c_out[:, None, :], u) / np.maximum(contrast ** 2, 1e-9)[:, None]
    dist = np.linalg.norm(prof - c_out[:, None, :], axis=2)  # (P, K) distance from the background
    sm = frac.copy()
    sm[:, 1:-1] = 0.25 * frac[:, :-2] + 0.5 * frac[:, 1:-1] + 0.25 * frac[:, 2:]
    win = int(round(2.5 / _STEP))
    band = np.abs(t) <= S
    pts = []
    for pi in range(len(s)):
        if contrast[pi] < cfg.min_contrast:
            continue
        f, g = sm[pi], frac[pi]
        found = None
        df = np.diff(f)
        peaks = np.nonzero(band[:-1] & (df > 0) & (df >= np.roll(df, 1)) & (df >= np.roll(df, -1)))[0]
        for k in peaks:
            lo_k, hi_k = max(0, k - win), min(len(t), k + 2 + win)
            lo, hi = float(f[lo_k:k + 1].min()), float(f[k + 1:hi_k].max())
            if hi >= cfg.min_high and hi - lo >= cfg.min_rise:
                found = (k, lo, hi)
                break  # outermost rise into the board (from background or a side face)
        if found is None:
            continue
        k, lo, hi = found
        if cfg.subpixel in ("unmix", "project"):
            # background right outside this rise (the far end may be another object)
            sel = (t >= t[k] - 3.5) & (t <= t[k] - 1.5)
            if sel.sum() >= 2:
                c_loc = np.median(prof[pi, sel], axis=0)
                u_loc = ground - c_loc
                if np.linalg.norm(u_loc) >= cfg.min_contrast:
                    if cfg.subpixel == "unmix":
                        g = _front_fraction(prof[pi:pi + 1], c_loc[None], ground, legend, cfg.unmix_ridge)[0]
                    else:
                        g = (prof[pi] - c_loc) @ u_loc / float(u_loc @ u_loc)
            # half-way between background (0) and the board level reached; a thin rim that
            # blur keeps below 1 (white line right behind it) sets a lower level
            lo_k, hi_k = max(0, k - win), min(len(t), k + 2 + win)
            lo_l = float(np.clip(g[lo_k:k + 1].min(), 0.0, 1.0))
            hi_l = float(np.clip(g[k + 1:hi_k].max(), 0.0, 1.0))
            tt = _mid_crossing(g, g, t, k, 0.5 * (lo_l + hi_l) if cfg.adaptive_level else 0.5)
        elif cfg.subpixel == "distance":
            tt = _first_departure(dist[pi], t, k, win)
        else:
            tt = _mid_crossing(g, f, t, k, 0.5 * (lo + hi))
        pts.append(p0 + s[pi] * e + tt * nrm)
    return (np.array(pts) if pts else np.zeros((0, 2))), n_in, n_prof


def fit_edge(img: np.ndarray, quad: np.ndarray, i: int, colours: tuple[np.ndarray, np.ndarray], S: float, cfg: RefineConfig,
             rng: np.random.Generator) -> EdgeFit:
    """Fit edge ``i`` (0 top, 1 right, 2 bottom, 3 left) of ``quad`` to the image."""
    p0, p1 = quad[i], quad[(i + 1) % 4]
    name = EDGE_NAMES[i]
    pts, n_in, n_prof = _edge_points(img, p0, p1, colours, S, cfg)
    ef = EdgeFit(name, "failed", n_profiles=n_in, n_points=len(pts), points=pts)
    if n_in == 0:
        ef.reason = "edge outside the image"
        return ef
    need = max(cfg.min_inliers, int(math.ceil(cfg.min_inlier_frac * n_in)))
    if len(pts) < need:
        ef.reason = f"too few edge points ({len(pts)} of {n_in} profiles, need {need})"
        return ef
    line, inl = ransac_line(pts, cfg.inlier_px, rng)
    ef.n_inliers = int(inl.sum())
    if line is None or ef.n_inliers < need:
        ef.reason = f"too few inliers ({ef.n_inliers} of {n_in} profiles, need {need})"
        return ef
    pred = quad_lines(quad)[i]
    if line[:2] @ pred[:2] < 0:
        line = -line
    r = pts[inl] @ line[:2] - line[2]
    ef.rms_px = float(np.sqrt(np.mean(r ** 2)))
    ef.line = line
    turn = math.degrees(math.acos(float(np.clip(line[:2] @ pred[:2], -1, 1))))
    mid = 0.5 * (p0 + p1)
    move = abs(float(mid @ line[:2] - line[2]))
    along = np.array([-line[1], line[0]])
    span_in = np.ptp(pts[inl] @ along) if ef.n_inliers > 1 else 0.0
    span_all = np.ptp(pts @ along) if len(pts) > 1 else 0.0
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
    sides = [float(np.hypot(*(q[(i + 1) % 4] - q[i]))) for i in range(4)]
    return float(np.clip(0.1 * min(sides), 5.0, 9.0))


def _one_pass(img: np.ndarray, quad: np.ndarray, S: float, cfg: RefineConfig,
              ground: tuple[np.ndarray, np.ndarray] | None
              ) -> tuple[np.ndarray | None, str, list[EdgeFit], tuple[np.ndarray, np.ndarray] | None]:
    """One refinement pass → (new quad or None, reason, edge fits, (ground, legend) colours)."""
    if ground is None:
        ground = ground_colour(img, quad, S + 1.0)
    if ground is None:
        return None, "board interior too small to estimate its colour", [], None
    rng = np.random.default_rng(0)
    edges = [fit_edge(img, quad, i, ground, S, cfg, rng) for i in range(4)]
    ok = [e.status == "fitted" for e in edges]
    if sum(ok) < cfg.min_fitted_edges:
        why = "; ".join(f"{e.name}: {e.reason}" for e in edges if e.status != "fitted")
        return None, f"only {sum(ok)} of 4 edges fitted ({why})", edges, ground
    pred = quad_lines(quad)
    lines = np.array([e.line if e.status == "fitted" else pred[i] for i, e in enumerate(edges)])
    new = corners_from_lines(lines)
    if new is None or not np.all(np.isfinite(new)):
        return None, "adjacent edge lines are parallel", edges, ground
    if not is_simple_quad(new) or not is_convex_quad(new):
        return None, "refined quad is not convex", edges, ground
    shift = np.linalg.norm(new - quad, axis=1)
    lim = cfg.max_shift_factor * S
    if shift.max() > lim:
        return None, f"corner {int(shift.argmax())} would move {shift.max():.1f} px > {lim:.1f}", edges, ground
    a0, a1 = abs(quad_area(quad)), abs(quad_area(new))
    if a0 <= 0 or not (1 / cfg.area_ratio <= a1 / a0 <= cfg.area_ratio):
        return None, f"area changes by ×{a1 / max(a0, 1e-9):.2f}", edges, ground
    kept_edges = [e.name for e in edges if e.status != "fitted"]
    return new, ("predicted line kept for " + ", ".join(kept_edges)) if kept_edges else "", edges, ground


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

    if not is_simple_quad(q0) or not is_convex_quad(q0) or abs(quad_area(q0)) < 16.0:
        return kept("input quad is not a convex quad of at least 16 px²", [], None)
    new, reason, edges, ground = _one_pass(img, q0, S, cfg, None)
    if new is None:
        return kept(reason, edges, ground)
    passes = 1
    if cfg.second_pass:
        S2 = cfg.second_pass_px or max(3.0, S / 3.0)
        cfg2 = replace(cfg, max_shift_factor=cfg.max_shift_factor)
        new2, reason2, edges2, _ = _one_pass(img, new, S2, cfg2, ground)
        if new2 is not None and np.linalg.norm(new2 - q0, axis=1).max() <= cfg.max_shift_factor * S:
            new, reason, edges, passes = new2, reason2, edges2, 2
    if cfg.clamp:
        h, w = img.shape[:2]
        new = np.column_stack([new[:, 0].clip(0, w), new[:, 1].clip(0, h)])
    shift = np.linalg.norm(new - q0, axis=1)
    g = tuple(float(v) for v in ground[0])
    return RefineResult(new, "refined", reason, q0.copy(), shift, np.array([e.rms_px for e in edges], float),
                        edges, g, S, passes)
