"""The sizing engine: one sign's dimensions with 90 % intervals and their basis.

Steps (see the package README section "Sizing" and the modules named):

1. **Board plane** (:mod:`signscale.geometry.rectify`): homography, true aspect ratio.
2. **References** (:mod:`.references`), **size-class hypotheses and robust fusion**
   (:mod:`.fusion`): each (road class, size class) hypothesis of the parts catalog is fused;
   its score = consistency of the references (Σ (r/σ)²) + 4 per rejected reference + the
   design-catalog evidence of that class (−2 log Σ exp(−s/2) over its records' scores s: board
   size near a record, structure ratios, colour; :mod:`.failsafe`; every record equally likely
   a priori) + 9 when the design catalog has no record of that class. The lowest score wins;
   the runner-up is recorded, and the hypotheses of other character heights widen the
   interval by their score-weighted size spread (the references scale alike in every class).
3. **Fail-safe** (:mod:`.failsafe`): when there is no usable reference, the references
   conflict (spread > ``conflict_spread``, or two that disagree, or most rejected), or the
   reference-based board is not within ``design_tolerance`` of any design record of its class,
   every design record is scored on the measured ratios (plus the references' robust centre as
   a weak size prior with σ ≥ 15 % when there are any) and the best record's dimensions are
   used: status ``fallback``, basis ``design:<id>``. In the ``ok`` case the best record of the
   chosen class still supplies the column/arm dimensions that were not measured.
4. **Perspective and depth** (:mod:`signscale.geometry.pnp`), with intrinsics only: IPPE pose
   → distance (camera → board centre) and clearance = camera height prior + the board bottom's
   height above the camera. Gravity comes from the camera pitch: the camera's pitch prior
   (:func:`.config.pitch_prior`: a measured ``pitch_deg`` of the camera file, or the fitted
   prior of its ``vehicle`` / ``handheld`` mount, with the photo's horizon — the road's
   vanishing point, :mod:`signscale.geometry.horizon`, :func:`.config.with_horizon` — unless the
   pitch was measured) combined with the board's tilt, or, without any of them, the board's
   vertical axis alone (the board is assumed plumb); ``basis_detail.pitch`` and
   ``basis_detail.horizon`` say which. Columns are measured by back-projecting their
   image edges onto the board plane: diameter = silhouette px × the column's own depth / f.
5. **Uncertainty**: Monte Carlo over board-corner and box-edge pixel noise, stroke noise, the
   aspect and the catalog tolerances (uniform ±tol) for ``ok``, then combined with the class's
   standard sizes (:func:`_standard_size`; for detected boards each size weighed by how well its
   design records fit the structure seen, ``SizingConfig.snap_temperature``); the spread of the design
   candidates within ``ambiguity_margin`` for ``fallback`` (weighted by their scores at the
   fitted temperature, ``SizingConfig.fallback_temperature``); both multiplied by the fitted
   calibration factor (:mod:`.config`) and turned into 90 % intervals (± 1.645 σ in log).
6. **Basis**: :attr:`SignEstimate.basis_detail` (JSON-serialisable dict) — references with
   their implied board sizes, rejected/skipped references and why, hypothesis scores
   (chosen and runner-up), design record, score terms and candidates, aspect method, pose.

Statuses and bases:

* ``ok`` / ``parts:<kinds>`` — reference-based (``single_reference`` noted when only one);
* ``fallback`` / ``design:<id>`` — fail-safe (``status_reason`` says why: ``no_reference``,
  ``conflicting_references``, ``non_standard_size``);
* ``failed`` / ``failed:<reason>`` — ``invalid_board_quad``, ``board_too_small``,
  ``board_edge_on``, ``board_not_in_image_frame``, ``no_reference_no_design``.

Without intrinsics (``camera`` None or ``camera.source == 'default'``) the aspect comes from
the estimated focal length or the default camera, and ``distance``/``clearance`` are None.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from ..catalogs.records import DesignRecord
from ..geometry.camera import Camera
from ..geometry.homography import apply_homography
from ..geometry.horizon import Horizon, estimate_horizon
from ..geometry.pnp import PoseError, backproject_to_plane, board_pose
from ..geometry.quad import quad_sides
from ..geometry.rectify import BoardGeometryError, BoardPlane, perturbed_homographies, rectify_board
from .config import REFERENCE_PRIORITY, Z90, PitchPrior, SizingConfig, pitch_prior, with_horizon
from .extent import censored_axes, cut_edges
from .failsafe import (TERM_SLACK, censor_structure, censored_nll, censored_residual, measure_structure, rank_records,
                       record_prior_terms, rounded_terms, scored_columns, support_limits)
from .fusion import Fusion, Hypothesis, catalog_index, fuse, npmax, npmedian, npmin, solve_wls, wls_system
from .model import Interval, PartEstimate, SignEstimate, SignObservation
from .references import Measurement, board_colour, board_quad_check, box_extent, measure_references

try:  # the standard pipe sizes live with the design rules
    from ..catalogs.design_rules import STK_DIAMETERS_MM
except ImportError:  # pragma: no cover - catalogs package always ships them
    STK_DIAMETERS_MM = (60.5, 76.3, 89.1, 101.6, 114.3, 139.8, 165.2, 190.7, 216.3, 267.4, 318.5, 355.6, 406.4)

REJECT_PENALTY = 4.0
NO_CLASS_RECORD_PENALTY = 9.0
FALLBACK_PRIOR_SIGMA = 0.15
DESIGN_PIPE_PRIOR = 2.0  # log-prior bonus of the matched record's pipe size when snapping


def _r(x: float | None, n: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), n)


def _interval(value: float, sigma_log: float) -> Interval:
    return Interval(value, value * math.exp(-Z90 * sigma_log), value * math.exp(Z90 * sigma_log))


def _clearance(measured_m: float, sigma_m: float, rec: DesignRecord | None, design: list[DesignRecord],
               cfg: SizingConfig) -> tuple[Interval | None, dict[str, Any]]:
    """The board's clearance from its measured value (camera height prior + the board bottom's
    height above the camera, 1-σ ``sigma_m``) and the matched design record's clearance.

    The record is a prior (its clearance, 1-σ the spread of the clearances of the records of its
    structure type and road class, at least ``cfg.clearance_prior_sigma_m``): the two are
    combined by inverse variance, so a measurement from a well-known camera pitch counts and one
    from a small board's tilt (σ of metres) barely does. A result below the road is impossible:
    the measurement is then dropped for the prior (or, without a record, no clearance), and an
    interval's lower end is at least 0.

    Returns ``(interval or None, basis_detail["clearance"] entries)``; ``source`` there is
    ``detected`` when the measurement carries at least half the weight, else ``design``.
    """
    d: dict[str, Any] = {"measured_m": _r(measured_m, 3), "measured_sigma_m": _r(sigma_m, 3)}
    usable = math.isfinite(measured_m) and math.isfinite(sigma_m) and sigma_m >= 0
    if rec is None:
        if not usable:
            d.update(source=None, rejected="no finite measurement and no design record")
            return None, d
        if measured_m < 0:
            d.update(source=None, rejected="the measured clearance is below the road and there is no design record")
            return None, d
        d.update(source="detected", measurement_weight=1.0)
        return Interval(measured_m, max(0.0, measured_m - Z90 * sigma_m), measured_m + Z90 * sigma_m), d
    group = [r.clearance_mm / 1000.0 for r in design
             if r.structure_type == rec.structure_type and r.road_class == rec.road_class]
    prior_m = rec.clearance_mm / 1000.0
    prior_s = max(cfg.clearance_prior_sigma_m, float(np.std(group)) if len(group) > 1 else 0.0, 1e-3)
    d["design_prior"] = {"design_id": rec.design_id, "clearance_m": _r(prior_m, 3), "sigma_m": _r(prior_s, 3),
                         "sigma_from": f"spread of the {len(group)} {rec.structure_type} / {rec.road_class} "
                                       f"records' clearances, at least {cfg.clearance_prior_sigma_m} m"}
    if not usable:
        d["rejected"] = "no finite measurement: the record's clearance"
        w, value, sigma = 0.0, prior_m, prior_s
    else:  # prior_s > 0: no division by zero, even when sigma_m ** 2 underflows
        w = prior_s ** 2 / (prior_s ** 2 + sigma_m ** 2)
        value = w * measured_m + (1.0 - w) * prior_m
        sigma = prior_s * sigma_m / math.sqrt(prior_s ** 2 + sigma_m ** 2)
        if value < 0:
            d["rejected"] = "the combined clearance is below the road: the measurement is dropped for the record's"
            w, value, sigma = 0.0, prior_m, prior_s
    d.update(measurement_weight=_r(w, 4), source="detected" if w >= 0.5 else "design",
             method="inverse-variance combination of the measured clearance and the design record's")
    return Interval(value, max(0.0, value - Z90 * sigma), value + Z90 * sigma), d  # never below the road


def _failed(obs: SignObservation, reason: str, message: str, detail: dict | None = None) -> SignEstimate:
    d = {"status_reason": reason, "error": message}
    d.update(detail or {})
    return SignEstimate(sign_id=obs.sign_id, status="failed", basis=f"failed:{reason}", basis_detail=d)


def _perturbed(plane: BoardPlane, config: SizingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Corner noise ``(n, 4, 2)`` and the perturbed board homographies ``(n, 3, 3)``,
    deterministic per sign (drawn by :func:`rectify_board` when it was asked to)."""
    if plane.monte_carlo is not None:
        return plane.monte_carlo
    return perturbed_homographies(plane.quad_px, config.corner_sigma_px, config.n_monte_carlo, config.seed)


def _wls_map(groups: list[dict[str, Any]], sigma_a: float) -> np.ndarray:
    """The joint WLS of :func:`solve_wls` as a ``(2, G + 1)`` linear map:
    ``(log W, log H) = M @ (y_1, …, y_G, log A)``.

    The Monte-Carlo re-fits keep every group's axis and variance and the aspect's σ, and only
    the observed values change; the WLS solution is linear in them, so column k of M is the
    solution for the k-th unit observation vector.

    Raises:
        ValueError, numpy.linalg.LinAlgError: as :func:`solve_wls` (the references do not
            determine the board size).
    """
    a, w, cov = wls_system(groups, sigma_a)  # the same system for every unit vector
    cols = []
    for y in np.eye(len(groups) + 1):
        x = cov @ (a.T @ (w * y))
        cols.append((float(x[0]), float(x[1])))
    return np.array(cols).T


def _mc_sizes(fusion: Fusion, meas: list[Measurement], plane: BoardPlane, pert, config: SizingConfig,
              rng: np.random.Generator, aspect_sigmas: tuple[float, ...] | None = None
              ) -> np.ndarray | list[np.ndarray]:
    """Monte-Carlo (log W, log H) draws for a fusion with a fixed inlier set.

    Draw j re-measures every box reference (its box edges moved by pixel noise) through the
    j-th perturbed board homography, adds measurement noise to the other references, a uniform
    draw within its catalog tolerance to each group and noise to the aspect, and re-fits. The
    random numbers come from ``rng`` in that order, draw by draw; the geometry and the re-fits
    of all draws are computed at once. ``aspect_sigmas``: the draws again for each of these
    aspect σ instead of the plane's (the same random numbers, the aspect's noise scaled and the
    fit weighted by each σ; a list of arrays, one per σ).
    """
    _, hs = pert
    inl = set(fusion.inliers)
    ms = list({(m.part_id, m.dimension): m for m in meas if m.part_id in inl}.values())
    groups = fusion.groups
    n = len(hs)
    sigmas = (plane.aspect_sigma,) if aspect_sigmas is None else tuple(aspect_sigmas)
    none = [np.zeros((0, 2)) for _ in sigmas]
    if n == 0:
        return none[0] if aspect_sigmas is None else none
    box = np.zeros((n, len(ms), 4, 2))
    noise = np.zeros((n, len(ms)))
    is_box = [m.uv is not None for m in ms]
    sd = np.array([m.detail.get("box_sigma_px", config.box_sigma_px) if b else m.sigma for m, b in zip(ms, is_box)])
    tol = np.array([g["s_tol"] * math.sqrt(3.0) for g in groups])
    if (sd < 0).any() or min(sigmas) < 0:
        raise ValueError("scale < 0")  # as rng.normal
    # the generator's standard draws in the order of the per-draw calls rng.normal(0, s, …),
    # rng.uniform(-t, t); numpy computes those as 0 + s·z and -t + (t - -t)·u, done below at once.
    # Per draw: the references' normals (8 for a box, its 4 × 2 edge offsets, else 1), the
    # groups' uniforms, the aspect's normal. A generator fills an array draw after draw as its
    # scalar calls would, so each run of normals between two uniform blocks (the previous
    # draw's aspect, then this draw's references) is one call.
    normal, uniform01 = rng.standard_normal, rng.random
    width = [8 if b else 1 for b in is_box]
    k_ref = sum(width)
    zr, zu, za = np.empty((n, k_ref)), np.empty((n, len(tol))), np.empty(n)
    for j in range(n):
        if j:
            z = normal(k_ref + 1)
            za[j - 1], zr[j] = z[0], z[1:]
        else:
            zr[j] = normal(k_ref)
        zu[j] = uniform01(len(tol))
    za[n - 1] = normal()
    start = np.cumsum([0] + width[:-1])
    bk = np.flatnonzero(is_box)
    nk = np.flatnonzero(~np.array(is_box, dtype=bool))
    if len(bk):
        cols = (start[bk][:, None] + np.arange(8)).ravel()
        box[:, bk] = 0.0 + sd[bk][None, :, None, None] * zr[:, cols].reshape(n, len(bk), 4, 2)
    if len(nk):
        noise[:, nk] = 0.0 + sd[nk][None, :] * zr[:, start[nk]]
    uni = -tol + (tol - -tol) * zu
    try:
        wls = [_wls_map(groups, sa) for sa in sigmas]
    except (ValueError, np.linalg.LinAlgError):
        return none[0] if aspect_sigmas is None else none
    inv = np.swapaxes(np.linalg.inv(hs), 1, 2)
    for k, m in enumerate(ms):
        if m.uv is None:
            continue
        px = apply_homography(plane.H, m.uv)[None] + box[:, k]  # (n, 4, 2)
        q = np.concatenate([px, np.ones((n, 4, 1))], axis=2) @ inv
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = q[..., :2] / q[..., 2:3]
        if m.axis == "w":
            ext = 0.5 * (np.abs(uv[:, 1, 0] - uv[:, 0, 0]) + np.abs(uv[:, 2, 0] - uv[:, 3, 0]))
        else:
            ext = 0.5 * (np.abs(uv[:, 3, 1] - uv[:, 0, 1]) + np.abs(uv[:, 2, 1] - uv[:, 1, 1]))
        with np.errstate(divide="ignore", invalid="ignore"):
            noise[:, k] = -(np.log(np.maximum(ext, 1e-9)) - math.log(m.value))
    member = np.array([[m.part_id in g["parts"] and m.axis == g["axis"] for m in ms] for g in groups],
                      dtype=bool).reshape(len(groups), len(ms))
    count = member.sum(axis=1)
    mean = np.where(member[None], noise[:, None, :], 0.0).sum(axis=2) / np.maximum(count, 1)  # (n, G)
    y = np.array([g["y"] for g in groups])[None, :] + mean + uni
    out = [np.column_stack([y, math.log(plane.aspect) + (0.0 + sa * za)]) @ m.T for sa, m in zip(sigmas, wls)]
    return out[0] if aspect_sigmas is None else out


def _snap_pipe(d_mm: float, sigma: float, prior_mm: float | None) -> tuple[float, dict[str, Any]]:
    best, best_lp = None, -math.inf
    for c in STK_DIAMETERS_MM:
        lp = -0.5 * ((math.log(d_mm) - math.log(c)) / max(sigma, 0.02)) ** 2
        if prior_mm is not None and abs(c - prior_mm) < 0.5:
            lp += DESIGN_PIPE_PRIOR
        if lp > best_lp:
            best, best_lp = c, lp
    return float(best), {"measured_mm": round(d_mm, 1), "sigma": round(sigma, 3), "snapped_mm": best}


def _design_evidence(ranked: list) -> float:
    """A hypothesis's design-catalog score: −2 log Σ exp(−s/2) over its records' scores s.

    A size class is as likely as the sum of its records' prior-weighted likelihoods (the
    scores hold the records' ``record_prior`` terms, :attr:`SizingConfig.record_prior`: each
    structure type equally likely by default): the best record's score, less 2 log(the weight
    of the records that fit about as well). 0 without records.
    """
    if not ranked:
        return 0.0
    s0 = ranked[0][0]
    return s0 - 2.0 * math.log(sum(math.exp(-0.5 * (x[0] - s0)) for x in ranked))


def _class_ambiguity(hyp_rows: list) -> dict[str, Any] | None:
    """The spread of board sizes over the hypotheses of other character heights.

    Every size class scales all reference parts alike, so the references cannot tell a board
    from its 1.5× or 2× copy of the next class; only the design records and the structure can.
    Another hypothesis's board is as plausible as its score says: the score-weighted
    (exp(−Δscore/2)) RMS log distance of all of them to the chosen board is added to the
    interval (hypotheses far behind weigh nothing; a near tie adds the other board's distance).
    None when there is no other hypothesis.
    """
    best = hyp_rows[0]
    near = [(t, f) for t, h, f, _ in hyp_rows[1:] if abs(h.char_height_mm - best[1].char_height_mm) > 0.5]
    if not near:
        return None
    w = np.array([1.0] + [math.exp(-0.5 * (t - best[0])) for t, _ in near])
    dw = np.array([0.0] + [f.log_w - best[2].log_w for _, f in near])
    dh = np.array([0.0] + [f.log_h - best[2].log_h for _, f in near])
    return {"hypotheses": [f.hypothesis.key for _, f in near], "weights": [round(float(x), 3) for x in w[1:]],
            "sigma_log_w": float(math.sqrt(np.sum(w * dw ** 2) / w.sum())),
            "sigma_log_h": float(math.sqrt(np.sum(w * dh ** 2) / w.sum()))}


def _size_evidence(ranked: list[tuple[float, DesignRecord, dict]], temperature: float
                   ) -> dict[tuple[float, float], float]:
    """Per standard size (W, H mm), the log of its prior weight from the structure seen:
    log Σ exp(−s / 2T) over the size's records in ``ranked`` (:func:`~.failsafe.rank_records`'
    ``(score, record, terms)``), s the record's score without its size terms (what the
    columns, arms, clearance and aspect say; the size is the snap's own measurement)."""
    out: dict[tuple[float, float], float] = {}
    for score, rec, terms in ranked:
        key = (float(rec.board_width_mm), float(rec.board_height_mm))
        v = -(score - terms.get("size_w", 0.0) - terms.get("size_h", 0.0)) / (2.0 * temperature)
        out[key] = float(np.logaddexp(out[key], v)) if key in out else v
    return out


def _cov2(sigma: tuple[float, float], rho: float) -> np.ndarray:
    """2 × 2 covariance of per-axis σ ``sigma`` (floored at 1e-6) and correlation ``rho``
    (clipped to ±0.99; 0 when not finite)."""
    sd = np.sqrt(np.maximum(np.array(sigma, dtype=float) ** 2, 1e-12))
    r = min(max(float(rho), -0.99), 0.99) if math.isfinite(rho) else 0.0
    return np.array([[sd[0] ** 2, r * sd[0] * sd[1]], [r * sd[0] * sd[1], sd[1] ** 2]])


def _mixture_sigmas(plane: BoardPlane, config: SizingConfig) -> tuple[float, float] | None:
    """The aspect σ of the two components of :func:`_aspect_mixture`, or None when it is off
    (``aspect_core_sigma`` None, a rate outside (0, 1)) or the plane's aspect is already known
    better than the core σ."""
    sc, st, eps = config.aspect_core_sigma, config.aspect_outlier_sigma, config.aspect_outlier_rate
    if not (sc and st and 0.0 < eps < 1.0) or plane.aspect_sigma <= sc:
        return None
    return sc, st


def _aspect_mixture(fusion: Fusion, plane: BoardPlane, config: SizingConfig, draws: list[np.ndarray]
                    ) -> list[tuple[float, tuple[float, float], tuple[float, float], float]] | None:
    """The fused board as a two-component mixture over the quad's aspect: right to
    ``config.aspect_core_sigma`` (weight 1 − ``aspect_outlier_rate``) or off by
    ``aspect_outlier_sigma`` (a quad on an arm, part of the board, a sheared board).

    Detected quads have heavy-tailed aspect errors (the 171 validation quads of the fit:
    |log error| median 3.2 %, p90 21 %, p95 38 %); one Gaussian σ (the plane's, ≈ 12 %) trusts a good aspect too little
    and a bad one too much. Each component re-fits the same references with its aspect σ (the
    joint WLS of the fusion); ``draws``: the Monte Carlo's draws under each component's aspect σ
    (:func:`_mc_sizes` with ``aspect_sigmas``), for the per-axis σ and the correlation. None
    when :func:`_mixture_sigmas` is, or a component's fit fails.
    """
    sigmas = _mixture_sigmas(plane, config)
    if sigmas is None:
        return None
    eps = config.aspect_outlier_rate
    out = []
    for weight, sig_a, d in zip((1.0 - eps, eps), sigmas, draws):
        try:
            lw, lh, cov, chi2, dof = solve_wls(fusion.groups, math.log(plane.aspect), sig_a)
        except (ValueError, np.linalg.LinAlgError):
            return None
        if dof > 0 and chi2 / dof > 1.0:
            cov = cov * (chi2 / dof)
        sw = max(float(np.std(d[:, 0])) if len(d) > 3 else 0.0, math.sqrt(max(cov[0, 0], 0.0)))
        sh = max(float(np.std(d[:, 1])) if len(d) > 3 else 0.0, math.sqrt(max(cov[1, 1], 0.0)))
        out.append((weight, (lw, lh), (sw, sh), _correlation(d, cov)))
    return out


def _correlation(draws: np.ndarray, cov: np.ndarray) -> float:
    """Correlation of the fused (log W, log H): of the Monte-Carlo draws (more than 3 and both
    axes varying), else of the fusion's covariance; 0 where neither has one."""
    for c in ((np.cov(draws.T) if len(draws) > 3 else None), cov):
        if c is None:
            continue
        c = np.asarray(c, dtype=float)
        den = math.sqrt(max(float(c[0, 0]), 0.0) * max(float(c[1, 1]), 0.0))
        if den > 0 and math.isfinite(den):
            return float(c[0, 1]) / den
    return 0.0


def _tolerance_point(m: np.ndarray, s: float, w: np.ndarray, b: int, tol: float, gain: float
                     ) -> tuple[float, float, float]:
    """On one axis of the snap's posterior (components of log mean ``m``, σ ``s``, weights
    ``w``, the most probable ``b``): the log size most likely within ``tol`` (relative) of the
    true size, and its probability and that of ``m[b]``. ``m[b]`` stays unless the best point
    gains more than ``gain`` in that probability (a board between two standard sizes).

    The truth t is within ``tol`` of an estimate x when x / (1 + tol) ≤ t ≤ x / (1 − tol): the
    probability of that is Σ w_k [Φ((x − log(1 − tol) − m_k) / s) − Φ((x − log(1 + tol) − m_k) / s)]."""
    from scipy.special import ndtr

    if not (math.isfinite(s) and np.all(np.isfinite(m)) and np.all(np.isfinite(w))):
        return float(m[b]), math.nan, math.nan  # no probabilities to trade: the size stays
    lo_off, hi_off = math.log1p(tol), -math.log1p(-tol)
    s = max(float(s), 1e-6)

    def p_within(x: np.ndarray) -> np.ndarray:
        z = x[:, None] - m[None, :]
        return (ndtr((z + hi_off) / s) - ndtr((z - lo_off) / s)) @ w

    # only points within ``tol`` of m[b] itself: the board stays that size, between it and a neighbour
    grid = np.linspace(float(m[b]) - hi_off, float(m[b]) + lo_off, 161)
    pg = p_within(grid)
    best = float(pg.max())
    top = np.flatnonzero(pg >= best - 1e-9)
    x = float(grid[top[len(top) // 2]])  # the middle of a flat top
    p_b = float(p_within(np.array([m[b]]))[0])
    if best - p_b <= gain:
        return float(m[b]), p_b, p_b
    return x, best, p_b


#: Log σ of a board about its design record's size in the fail-safe (the records' slack).
RECORD_SLACK = 0.02


def _between_sizes(axes: list[tuple[str, np.ndarray, float, float]], w: np.ndarray, b: int, tol: float,
                   gain: float, standard: str) -> tuple[list[float], dict[str, Any]]:
    """:func:`_tolerance_point` on each of ``axes``, ``(axis, m, s, base)``: log sizes ``m``
    (relative to ``base``, the log mm they are measured from) with σ ``s``, weights ``w``, the
    most probable ``b``. Returns the point per axis (as ``m``) and, per axis that left ``m[b]``,
    its ``board_mm``, ``p_within`` and, as ``standard``, the probability at ``m[b]``."""
    xs, between = [], {}
    for axis, m, s, base in axes:
        x, p_x, p_b = _tolerance_point(m, s, w, b, tol, gain)
        xs.append(x)
        if x != m[b]:
            between[axis] = {"board_mm": _r(math.exp(base + x), 1), "p_within": _r(p_x, 3), standard: _r(p_b, 3)}
    return xs, between


def _standard_size(measured: tuple[float, float], sigma: tuple[float, float],
                   records: list[DesignRecord], evidence: dict[tuple[float, float], float] | None = None,
                   rho: float = 0.0, mixture: list[tuple[float, tuple[float, float], tuple[float, float], float]]
                   | None = None, censored: dict[str, float] | None = None, false_rate: float = 0.2,
                   tolerance: float | None = None, tolerance_gain: float = 0.05,
                   prior: dict[str, float] | None = None) -> dict[str, Any] | None:
    """The board size given the measurement and the chosen class's standard sizes (posterior).

    Boards are made in the design catalog's sizes, each within the records' slack s
    (:data:`~.failsafe.TERM_SLACK` ``size_w`` / ``size_h``, 2 %): the prior on (log W, log H)
    is a mixture with one component per distinct record size, weighted by its number of
    records (every record equally likely; with ``prior``, the records' prior terms of
    :func:`~.failsafe.record_prior_terms`, by the sum of their weights), or with ``evidence``
    (:func:`_size_evidence`) by
    how well its records fit the structure seen (log weights; a size without an entry gets
    none). The measurement is Gaussian with its σ per axis (the Monte Carlo's, before
    calibration) and the correlation ``rho`` of its two axes: references that fix the board's
    scale move log W and log H together, the quad's aspect fixes their difference better
    (ρ 0.3–0.85 on the detected validation signs looked at), so a size of the wrong aspect is as far from the measurement
    as its aspect error says, not as its per-axis distances do. The posterior is again a
    mixture: one component per size, weight n · N(measured; size, Σ + S) (Σ the measurement's
    2 × 2 covariance, S = diag(s²)), mean P (S⁻¹ size + Σ⁻¹ measured) with P = (S⁻¹ + Σ⁻¹)⁻¹.
    The board is the mean of the most probable component, its σ² that component's (the
    diagonal of P) plus the components' weighted spread about it. ``mixture``: the likelihood
    of each size from a mixture instead, ``[(weight, measured, sigma, rho), …]`` (the quad's
    aspect is either about right or far off, :func:`_aspect_mixture`): the weighted sum of the
    components' (with their normalisation). It decides which size the board is; the board
    within that size stays the posterior of ``measured`` (a core component trusting the aspect
    to a few % would pull the board off its standard size by about a quarter of the quad's
    aspect error). A board
    measured much more precisely than 2 % keeps its measured size (an exact non-standard board
    stays non-standard); one measured to several % (detected parts) takes the size of the
    record it matches. None without records.

    ``censored``: one board dimension (``width`` / ``height``) of which the measurement is only a
    lower bound (a quad edge cut by an occluder, :mod:`signscale.size.extent`), with the most
    (log) the board may exceed it. A size's likelihood is then the other axis' Gaussian times
    the censored likelihood on this one (:func:`~.failsafe.censored_nll`, the flag false with
    probability ``false_rate``; the measurement's σ ⊕ the slack); ``mixture`` and ``rho`` are
    not used. The censored axis' σ (``censored.sigma_log``: the slack and the sizes' weighted
    spread) is what the caller reports uncalibrated: which size the hidden board is, is not a
    measurement error. Within the chosen size the censored dimension is the size's own (σ the
    slack), the other the posterior as above.

    ``tolerance``: on each axis the board may leave the most probable size for the value most
    probably within ``tolerance`` of the true size (:func:`_tolerance_point`, at most
    ``tolerance`` from that size, when it gains more than ``tolerance_gain``): a board whose
    posterior is split between two neighbouring sizes (2800 × 2200 or 2800 × 2400 mm) is given
    between them, within ``tolerance`` of either, rather than as the one of them that is wrong
    by 9 % almost as often as it is right. Its σ is then the spread about that value. The
    ``censored`` case keeps the most probable size (its censored axis is no Gaussian).

    Returns:
        ``{"board_mm", "sigma_log", "record_mm", "posterior", "measured_mm", "n_sizes"}``
        (``record_mm`` / ``posterior``: the most probable size and its weight), and
        ``between_sizes`` (per axis moved: ``board_mm``, ``p_within`` and
        ``p_within_standard``, the probabilities of being within the tolerance) when an axis
        left its standard size; the caller adds ``prior`` (record counts, record prior weights or structure evidence).
    """
    if not records:
        return None
    slack2 = np.array([TERM_SLACK["size_w"], TERM_SLACK["size_h"]]) ** 2
    sizes: dict[tuple[float, float], float] = {}
    for r in records:
        key = (float(r.board_width_mm), float(r.board_height_mm))
        sizes[key] = sizes.get(key, 0) + (math.exp(-0.5 * prior.get(r.design_id, 0.0)) if prior else 1)
    keys = sorted(sizes)
    x = np.log(np.array(keys))  # (n, 2)
    lprior = np.array([evidence.get(kk, -np.inf) for kk in keys]) if evidence is not None else None
    if lprior is None or not np.isfinite(lprior).any():  # no evidence for any size: the counts
        lprior = np.log([sizes[kk] for kk in keys])
    s_inv = np.diag(1.0 / slack2)
    if censored:
        return _standard_size_censored(measured, sigma, keys, x, lprior, slack2, censored, false_rate)
    ll = []  # per measurement component: the log likelihood of each size
    for weight, m_c, sig_c, rho_c in (mixture or [(1.0, measured, sigma, rho)]):
        c = _cov2(sig_c, rho_c) + np.diag(slack2)
        d = x - np.array(m_c, dtype=float)
        ll.append(math.log(weight) - 0.5 * np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)
                  - 0.5 * math.log(np.linalg.det(c)))
    lw = lprior + np.logaddexp.reduce(np.array(ll), axis=0)
    w = np.exp(lw - lw.max())
    w = w / w.sum()
    # within each size: the posterior of the measurement as fused (one Gaussian)
    mu = np.array(measured, dtype=float)
    m_inv = np.linalg.inv(_cov2(sigma, rho))
    post = np.linalg.inv(s_inv + m_inv)
    means = (x @ s_inv.T + (m_inv @ mu)[None, :]) @ post.T  # (n, 2) posterior mean of each size
    b = int(np.argmax(w))
    centre, between = means[b], {}
    if tolerance is not None:
        xs, between = _between_sizes([(axis, means[:, a], math.sqrt(post[a, a]), 0.0)
                                      for a, axis in enumerate(("width", "height"))],
                                     w, b, tolerance, tolerance_gain, "p_within_standard")
        centre = np.array(xs)
    spread = np.sum(w[:, None] * (means - centre) ** 2, axis=0)
    sig = np.sqrt(np.diag(post) + spread)
    out = {"board_mm": [float(v) for v in np.exp(centre)], "sigma_log": [float(v) for v in sig],
           "record_mm": list(keys[b]), "posterior": _r(float(w[b]), 3),
           "measured_mm": [_r(math.exp(mu[0]), 1), _r(math.exp(mu[1]), 1)], "n_sizes": len(keys)}
    if between:
        out["between_sizes"] = {"tolerance": tolerance, **between}
    return out


def _standard_size_censored(measured, sigma, keys, x: np.ndarray, lprior: np.ndarray, slack2: np.ndarray,
                            censored: dict[str, float], false_rate: float) -> dict[str, Any] | None:
    """:func:`_standard_size` with one axis censored (its ``censored`` case); None when both are."""
    cen = [i for i, a in enumerate(("width", "height")) if a in censored]
    if len(cen) != 1:
        return None
    i, j = cen[0], 1 - cen[0]
    excess = float(censored[("width", "height")[i]])
    mu = np.array(measured, dtype=float)
    m2 = np.maximum(np.array(sigma, dtype=float) ** 2, 1e-12)  # the measurement's variance per axis
    v = m2 + slack2
    d_j = x[:, j] - mu[j]
    # the censored axis: measured − size (log), under the cut edge's likelihood (censored_nll)
    nll_i = np.array([censored_nll(float(mu[i] - xi), math.sqrt(v[i]), excess, false_rate) for xi in x[:, i]])
    lw = lprior - 0.5 * d_j ** 2 / v[j] - 0.5 * nll_i
    w = np.exp(lw - lw.max())
    w = w / w.sum()
    b = int(np.argmax(w))
    means = x.copy()  # the censored axis: the size's own; the other: the posterior with the measurement
    means[:, j] = (x[:, j] / slack2[j] + mu[j] / m2[j]) / (1.0 / slack2[j] + 1.0 / m2[j])
    post = slack2.copy()
    post[j] = 1.0 / (1.0 / slack2[j] + 1.0 / m2[j])
    spread = np.sum(w[:, None] * (means - means[b]) ** 2, axis=0)
    sig = np.sqrt(post + spread)
    axis = ("width", "height")[i]
    # the censored axis' 90 % interval: from the lower bound (less its error) to the 95th
    # percentile of the sizes' weights (plus the slack)
    order = np.argsort(x[:, i])
    cum = np.cumsum(w[order])
    top = float(x[order[min(int(np.searchsorted(cum, 0.95)), len(order) - 1)], i])
    lo_mm = math.exp(min(mu[i] - Z90 * math.sqrt(m2[i]), means[b, i]))
    hi_mm = math.exp(max(top, means[b, i]) + Z90 * math.sqrt(slack2[i]))
    return {"board_mm": [float(t) for t in np.exp(means[b])], "sigma_log": [float(t) for t in sig],
            "record_mm": list(keys[b]), "posterior": _r(float(w[b]), 3),
            "measured_mm": [_r(math.exp(mu[0]), 1), _r(math.exp(mu[1]), 1)], "n_sizes": len(keys),
            "censored": {"axis": axis, "lower_bound_mm": _r(math.exp(mu[i]), 1),
                         "max_excess_log": _r(excess), "sigma_log": float(sig[i]),
                         "interval_mm": [_r(lo_mm, 1), _r(hi_mm, 1)]}}


def _with_side_ratio(plane: BoardPlane, config: SizingConfig) -> tuple[BoardPlane, dict[str, Any] | None]:
    """The plane with its aspect combined with the quad's mean side ratio.

    The aspect from the homography (:mod:`signscale.geometry.rectify`) is exact for exact
    corners but amplifies corner noise through the perspective terms: for detected quads a few
    tens of px wide it is off by 10 % (median) and more. The mean side ratio (top + bottom) /
    (left + right) of the image quad ignores foreshortening but barely feels corner noise; its
    σ ``config.side_ratio_sigma`` (foreshortening and noise of detected quads) is fitted on the
    validation scenes. The two are combined by inverse variance in log space; an aspect known
    much better than that (annotated corners) is left as it is. Returns the plane and the detail
    (None when the aspect already is the side ratio).
    """
    if plane.aspect_method == "mean_side_ratio" or config.side_ratio_sigma <= 0:
        return plane, None
    sides = quad_sides(plane.quad_px)
    lm = math.log(float((sides[0] + sides[2]) / (sides[1] + sides[3])))
    la, sa, sm = math.log(plane.aspect), max(plane.aspect_sigma, 1e-6), config.side_ratio_sigma
    wa, wm = 1.0 / sa ** 2, 1.0 / sm ** 2
    comb, sig = (wa * la + wm * lm) / (wa + wm), 1.0 / math.sqrt(wa + wm)
    info = {"value": _r(math.exp(lm)), "sigma_log": _r(sm), "homography_aspect": _r(plane.aspect),
            "homography_sigma_log": _r(plane.aspect_sigma), "weight": _r(wm / (wa + wm), 3)}
    return replace(plane, aspect=math.exp(comb), aspect_sigma=sig), info


def _hypothesis_order(h: Hypothesis) -> tuple:
    return (h.road_class, h.char_height_mm)


#: :func:`estimate_sign`'s ``horizon`` default: find the photo's horizon itself.
FIND_HORIZON = "find"


def _horizon_used(camera: Camera | None, image: np.ndarray | None, cfg: SizingConfig) -> bool:
    """Whether the sizing takes the camera's pitch also from the photo's horizon: with
    ``cfg.horizon``, the photo, real intrinsics and no measured pitch in the camera."""
    return (cfg.horizon and image is not None and camera is not None and camera.source != "default"
            and getattr(camera, "pitch_deg", None) is None)


def photo_horizon(image: np.ndarray | None, camera: Camera | None, config: SizingConfig | None = None
                  ) -> Horizon | None:
    """The photo's horizon as :func:`estimate_sign` would find it (None when it finds none or does
    not use one): found once per photo, it is given to the sizing of each of its signs."""
    cfg = config or SizingConfig.default()
    return estimate_horizon(image, camera) if _horizon_used(camera, image, cfg) else None


def sizing_pitch_prior(camera: Camera | None, image: np.ndarray | None, config: SizingConfig,
                       horizon: Horizon | None | str = FIND_HORIZON) -> tuple[PitchPrior | None, dict | None]:
    """The pitch prior the sizing measures the structure with: the camera file's
    (:func:`~.config.pitch_prior`) combined with the photo's horizon where one is used
    (:func:`_horizon_used`, :func:`~.config.with_horizon`; ``horizon`` as :func:`estimate_sign`
    takes it, found here by default), and what was done with the horizon (``basis_detail.horizon``;
    None when none is used)."""
    prior = pitch_prior(camera, config)
    if not _horizon_used(camera, image, config):
        return prior, None
    hz = estimate_horizon(image, camera) if isinstance(horizon, str) else horizon
    return with_horizon(prior, hz, camera, config)


def estimate_sign(obs: SignObservation, camera: Camera | None, parts_catalog, design_catalog: list[DesignRecord],
                  image: np.ndarray | None = None, *, camera_height_m: float = 1.5,
                  config: SizingConfig | None = None, horizon: Horizon | None | str = FIND_HORIZON) -> SignEstimate:
    """Estimate one sign's dimensions (pure; no I/O).

    Args:
        obs: the sign's board quad (frame ``image``, px) and its parts: reference parts in frame
            ``board`` (normalised u, v) or ``image`` (px); ``column``/``arm`` in frame ``image``.
        camera: intrinsics, or None. A camera with ``source == 'default'`` counts as no
            intrinsics (no distance / clearance).
        parts_catalog: pyarrow Table with schema ``parts_catalog`` (or a list of row dicts).
        design_catalog: the design records.
        image: the photo as H×W×3 uint8 **BGR** (OpenCV order), needed for arrow strokes and
            the board colour; None disables both.
        camera_height_m: prior camera height above the road (documented default 1.5 m;
            σ = ``config.camera_height_sigma_m``).
        config: settings; default :meth:`SizingConfig.default` (with the fitted calibration).
        horizon: the photo's horizon (:func:`signscale.geometry.horizon.estimate_horizon`, or
            None when it has none) when the caller has found it already (once per photo for all
            its signs); by default it is found here, when it is used (``config.horizon``, the
            image and intrinsics given, no measured pitch in the camera).

    Returns:
        A :class:`SignEstimate` (never raises for bad geometry: status ``failed`` instead).

    Raises:
        ValueError: malformed catalogs (a parts-catalog row without its columns), or a
            ``horizon`` string other than :data:`FIND_HORIZON`.
    """
    if isinstance(horizon, str) and horizon != FIND_HORIZON:
        raise ValueError(f"horizon must be a Horizon, None or {FIND_HORIZON!r}, got {horizon!r}")
    cfg = config or SizingConfig.default()
    if obs.board.source == "annotated":
        # annotated corners: the snap's σ is the raw Monte Carlo's, k_ok ≈ 0.06 of what it says,
        # so its weights between sizes are no probabilities to trade against (snap_tolerance)
        cfg = replace(cfg, corner_sigma_px=cfg.annotated_sigma_px, snap_tolerance=None)
    else:  # detector output: its own fitted interval scale, fail-safe spread and snap (one copy)
        detected = {name: v for name, v in (("calibration_ok", cfg.calibration_detected),
                                            ("fallback_temperature", cfg.fallback_temperature_detected),
                                            ("snap_temperature", cfg.snap_temperature_detected)) if v is not None}
        if detected:
            cfg = replace(cfg, **detected)
    cat = catalog_index(parts_catalog)
    design = list(design_catalog or [])
    intrinsics = camera is not None and camera.source != "default"
    if obs.board.frame != "image":
        return _failed(obs, "board_not_in_image_frame", f"board quad frame is {obs.board.frame!r}, expected 'image'")
    try:
        plane = rectify_board(obs.board.quad, camera if intrinsics else None, (obs.image_width, obs.image_height),
                              corner_sigma_px=cfg.corner_sigma_px, max_view_angle_deg=cfg.max_view_angle_deg,
                              min_side_px=cfg.min_board_side_px, seed=cfg.seed, n_monte_carlo=cfg.n_monte_carlo)
    except BoardGeometryError as e:
        return _failed(obs, e.reason, str(e))
    plane, side_ratio = _with_side_ratio(plane, cfg)
    pert = _perturbed(plane, cfg)
    detail: dict[str, Any] = {
        "aspect": {"value": _r(plane.aspect), "sigma_log": _r(plane.aspect_sigma), "method": plane.aspect_method,
                   "focal_px": _r(plane.focal_px, 1), "view_angle_deg": _r(plane.view_angle_deg, 2),
                   **{k: (_r(v) if isinstance(v, float) else v) for k, v in plane.detail.items()},
                   "side_ratio": side_ratio},
        "camera": {"intrinsics": intrinsics, "source": camera.source if camera else None,
                   "mount": getattr(camera, "mount", None) if camera else None,
                   "camera_height_prior_m": camera_height_m},
        "calibration": {"ok": cfg.calibration_ok, "fallback": cfg.calibration_fallback,
                        "source": cfg.calibration_source},
    }
    colour = board_colour(image, plane) if image is not None else None
    if cfg.quad_check and image is not None and obs.board.source != "annotated":
        detail["board_quad_check"] = qc = board_quad_check(image, plane, colour, cfg)
        if qc["verdict"] == "off_edges":
            return _failed(obs, "board_quad_off_edges", qc["reason"], detail)
    meas, skipped = measure_references(obs.parts, plane, image, cfg)
    prior, hz_detail = sizing_pitch_prior(camera, image, cfg, horizon) if intrinsics else (None, None)
    if hz_detail is not None:
        detail["horizon"] = hz_detail
    struct = measure_structure(obs.parts, plane, (obs.image_width, obs.image_height), intrinsics, cfg,
                               pert[1], prior, support_limits(design))
    detail["skipped_references"] = skipped
    detail["colour"] = colour
    detail["structure_ratios"] = {k: {"value": _r(math.exp(v)), "sigma_log": _r(s)} for k, (v, s) in struct.ratios.items()}
    if struct.elevation is not None:
        detail["structure_ratios"]["elevation"] = {"value": _r(struct.elevation), "sigma": _r(struct.elevation_sigma)}
        detail["pitch"] = struct.pitch
    # an edge of the quad that cuts the legend is an occluder's, not the board's (recorded); with
    # cfg.cut_censor the dimension across it is a lower bound: its size terms and the snap under
    # the censored likelihood, its ratios not scored
    cut = cut_edges(obs.parts, plane, cfg.cut_margin, cfg.cut_min_confidence) if cfg.cut_margin is not None else {}
    censored = censored_axes(cut) if cfg.cut_censor else frozenset()
    if cut:
        detail["board_cut"] = {"edges": cut, "censored": sorted(censored)}
    if censored:
        struct = censor_structure(struct, censored)
    if struct.notes:
        detail["structure_notes"] = struct.notes
    cam_h = camera_height_m if intrinsics else None
    # terms unrounded: only the chosen record's are reported (rounded there)
    score_kw = {"colour": colour, "camera_height_m": cam_h, "config": cfg, "round_terms": False,
                "censored": {axis: -math.log(1.0 - cfg.cut_max_hidden) for axis in censored} or None,
                "prior": record_prior_terms(design, cfg.record_prior)}

    # ---- hypotheses
    hyp_rows = []
    by_road: dict[str, list[DesignRecord]] = {}  # the design records of each road class, in order
    for r in design:
        by_road.setdefault(r.road_class, []).append(r)
    for hyp in cat.hypotheses:
        f = fuse(meas, cat, hyp, plane.aspect, plane.aspect_sigma, cfg)
        if f is None:
            continue
        road_recs = by_road.get(hyp.road_class, [])
        recs = [r for r in road_recs if abs(r.char_height_mm - hyp.char_height_mm) < 0.5]
        pen = 0.0
        if not recs:
            pen = NO_CLASS_RECORD_PENALTY
            recs = road_recs or design
        ranked = rank_records(recs, struct, size=(f.log_w, f.log_h, f.sigma_w, f.sigma_h), **score_kw) if recs else []
        dscore = _design_evidence(ranked)
        total = f.consistency + REJECT_PENALTY * len(f.rejected) + dscore + pen
        hyp_rows.append((total, hyp, f, ranked))
    hyp_rows.sort(key=lambda x: (x[0], _hypothesis_order(x[1])))
    if hyp_rows:
        detail["size_class"] = {
            "chosen": hyp_rows[0][1].key, "score": _r(hyp_rows[0][0], 3),
            "runner_up": hyp_rows[1][1].key if len(hyp_rows) > 1 else None,
            "runner_up_score": _r(hyp_rows[1][0], 3) if len(hyp_rows) > 1 else None,
            "scores": {h.key: _r(t, 3) for t, h, _, _ in hyp_rows}}

    status, reason = "ok", None
    fusion: Fusion | None = hyp_rows[0][2] if hyp_rows else None
    if fusion is None:
        status, reason = "fallback", "no_reference"
    else:
        detail["references"] = fusion.references
        detail["rejected_references"] = fusion.rejected
        detail["reference_spread"] = _r(fusion.spread)
        if len(fusion.inliers) == 1:
            detail["single_reference"] = True
        if fusion.conflict:
            status, reason = "fallback", "conflicting_references"
        else:
            cls_recs = [r for r in design if r.road_class == fusion.hypothesis.road_class
                        and abs(r.char_height_mm - fusion.hypothesis.char_height_mm) < 0.5]
            cens = score_kw["censored"] or {}
            near = min((max(abs(censored_residual(fusion.log_w - math.log(r.board_width_mm), cens.get("width"))),
                            abs(censored_residual(fusion.log_h - math.log(r.board_height_mm), cens.get("height")))),
                        r.design_id) for r in cls_recs) if cls_recs else None
            detail["nearest_standard_size"] = ({"design_id": near[1], "max_log_deviation": _r(near[0])} if near else None)
            if near is None or near[0] > cfg.design_tolerance:
                status, reason = "fallback", "non_standard_size"
            elif len(censored) > 1:  # cut across both dimensions: only a record can give the size
                status, reason = "fallback", "board_cut"
    if status == "fallback" and not design and fusion is not None:
        status, reason = "ok", f"{reason}; no design catalog to fall back on"
    detail["status_reason"] = reason or "references_consistent"

    est = SignEstimate(sign_id=obs.sign_id, status=status, basis="")
    if status == "ok":
        assert fusion is not None
        hyp = fusion.hypothesis
        cls_recs = [r for r in design if r.road_class == hyp.road_class
                    and abs(r.char_height_mm - hyp.char_height_mm) < 0.5]
        # the aspect mixture is fitted to detected quads; annotated corners keep one Gaussian
        mix_sig = (_mixture_sigmas(plane, cfg)
                   if cls_recs and cfg.snap_correlated and obs.board.source != "annotated" and not censored else None)
        draws = _mc_sizes(fusion, meas, plane, pert, cfg, np.random.default_rng(cfg.seed + 1),
                          None if mix_sig is None else (plane.aspect_sigma, *mix_sig))
        if mix_sig is not None:
            draws, mix_draws = draws[0], draws[1:]
        sw = max(float(np.std(draws[:, 0])) if len(draws) > 3 else 0.0, fusion.sigma_w)
        sh = max(float(np.std(draws[:, 1])) if len(draws) > 3 else 0.0, fusion.sigma_h)
        k = cfg.calibration_ok
        evidence = (_size_evidence(hyp_rows[0][3], cfg.snap_temperature)
                    if cfg.snap_temperature is not None and cls_recs else None)
        rho = _correlation(draws, fusion.cov) if cfg.snap_correlated else 0.0
        mix = _aspect_mixture(fusion, plane, cfg, mix_draws) if mix_sig is not None else None
        std = _standard_size((fusion.log_w, fusion.log_h), (sw, sh), cls_recs, evidence, rho, mix,
                             censored=score_kw["censored"], false_rate=cfg.cut_false_rate,
                             tolerance=cfg.snap_tolerance, tolerance_gain=cfg.snap_tolerance_gain,
                             prior=score_kw["prior"])
        log_w, log_h = fusion.log_w, fusion.log_h
        if std is not None:
            std["prior"] = (("record count" if score_kw["prior"] is None else "record prior weights")
                            if evidence is None else
                            f"structure evidence of the size's records, temperature {cfg.snap_temperature:g}")
            std["correlation"] = _r(rho, 3)
            if mix is not None:  # the measurement as the aspect mixture: (weight, aspect σ, correlation)
                std["aspect_mixture"] = [{"weight": _r(wt, 3), "aspect_sigma_log": _r(sa), "correlation": _r(rc, 3)}
                                         for (wt, _, _, rc), sa in zip(mix, mix_sig)]
            detail["standard_size"] = std
            log_w, log_h = math.log(std["board_mm"][0]), math.log(std["board_mm"][1])
            sw, sh = std["sigma_log"]
        amb = _class_ambiguity(hyp_rows)
        if amb is not None:
            sw, sh = math.hypot(sw, amb["sigma_log_w"]), math.hypot(sh, amb["sigma_log_h"])
            detail["size_class"]["ambiguity"] = amb
        W, H = math.exp(log_w) / 1000.0, math.exp(log_h) / 1000.0
        sig_w, sig_h = k * sw, k * sh
        sig_quad = (sig_w, sig_h)  # what the quad's own measurements carry (parts, columns, arms)
        est.board_width, est.board_height = _interval(W, sig_w), _interval(H, sig_h)
        cs = (std or {}).get("censored")
        if cs:  # which standard size a cut board is: from the visible size to the sizes it may be
            lo, hi = (v / 1000.0 for v in cs["interval_mm"])
            if cs["axis"] == "width":
                est.board_width, sig_w = Interval(W, lo, hi), max(sig_w, cs["sigma_log"])
            else:
                est.board_height, sig_h = Interval(H, lo, hi), max(sig_h, cs["sigma_log"])
        est.road_class, est.size_class, est.char_height_mm = hyp.road_class, hyp.size_class, hyp.char_height_mm
        kinds = [p for p in REFERENCE_PRIORITY if any(r["part"] == p and r["status"] == "used" for r in fusion.references)]
        est.basis = "parts:" + "+".join(kinds)
        ranked = hyp_rows[0][3]
        if std is not None:  # the best record of the standard size the board was found to be
            ranked = sorted(ranked, key=lambda x: [x[1].board_width_mm, x[1].board_height_mm] != std["record_mm"])
        rec = ranked[0][1] if ranked else None
        detail["uncertainty"] = {"method": "monte_carlo" + ("+standard_size" if std is not None else ""), "draws": int(len(draws)), "sigma_log_w": _r(sw),
                                 "sigma_log_h": _r(sh), "calibration": k}
        if ranked:
            detail["design"] = {"design_id": rec.design_id, "score": _r(ranked[0][0], 3), "terms": rounded_terms(ranked[0][2]),
                                "role": "fills column/arm dimensions not measured",
                                "candidates": [{"design_id": r.design_id, "score": _r(s, 3)} for s, r, _ in ranked[:5]]}
    else:
        if not design:
            return _failed(obs, "no_reference_no_design", "no usable reference and an empty design catalog", detail)
        # the references' weak size prior, per size class: a record of class Hk predicts the
        # references through its own catalog rows, so it is compared with their robust centre
        # under the hypothesis Hk (one prior for all classes would favour the chosen class)
        priors: dict[tuple[str, int], tuple[float, float, float, float]] = {}
        for _, h, f, _ in hyp_rows:
            acc = [math.log(r["implied_board_height_mm"]) for r in f.references]
            lh = npmedian(acc)
            sp = max(FALLBACK_PRIOR_SIGMA, f.spread, float(npmax(*acc) - npmin(acc)) / 2 if len(acc) > 1 else 0.0)
            priors[(h.road_class, int(round(h.char_height_mm)))] = (lh + math.log(plane.aspect), lh, sp, sp)
        if fusion is not None:
            lh, sp = priors[(fusion.hypothesis.road_class, int(round(fusion.hypothesis.char_height_mm)))][1:3]
            detail["fallback_size_prior"] = {"board_height_mm": _r(math.exp(lh), 1), "sigma_log": _r(sp),
                                             "from": "median implied height of all references under each record's "
                                                     "size class (weak prior; this one: the chosen class)"}
        ranked = []
        for key in sorted({(r.road_class, int(round(r.char_height_mm))) for r in design}):
            recs = [r for r in design if (r.road_class, int(round(r.char_height_mm))) == key]
            prior = priors.get(key)
            if prior is None and priors:  # references, but none usable under this class: no size evidence for it
                prior = next(iter(priors.values()))
            ranked += rank_records(recs, struct, size=prior, **score_kw)
        ranked.sort(key=lambda x: (x[0], x[1].design_id))
        best_s, rec, terms = ranked[0]
        temp = cfg.fallback_temperature
        cands = [(s, r) for s, r, _ in ranked if s <= best_s + cfg.ambiguity_margin * temp]
        wts = np.array([math.exp(-0.5 * (s - best_s) / temp) for s, _ in cands])
        lw = np.array([math.log(r.board_width_mm / rec.board_width_mm) for _, r in cands])
        lhh = np.array([math.log(r.board_height_mm / rec.board_height_mm) for _, r in cands])
        W, H = rec.board_width_m, rec.board_height_m
        if cfg.snap_tolerance is not None and len(cands) > 1:
            (xw, xh), between = _between_sizes(
                [("width", lw, RECORD_SLACK, math.log(rec.board_width_mm)),
                 ("height", lhh, RECORD_SLACK, math.log(rec.board_height_mm))],
                wts / wts.sum(), 0, cfg.snap_tolerance, cfg.snap_tolerance_gain, "p_within_record")
            lw, lhh, W, H = lw - xw, lhh - xh, W * math.exp(xw), H * math.exp(xh)
            if between:
                detail["between_sizes"] = {"tolerance": cfg.snap_tolerance, **between}
        sw = math.sqrt(float(np.sum(wts * lw ** 2) / np.sum(wts)) + RECORD_SLACK ** 2)
        sh = math.sqrt(float(np.sum(wts * lhh ** 2) / np.sum(wts)) + RECORD_SLACK ** 2)
        k = cfg.calibration_fallback
        sig_w, sig_h = k * sw, k * sh
        sig_quad = (sig_w, sig_h)
        est.board_width, est.board_height = _interval(W, sig_w), _interval(H, sig_h)
        est.road_class, est.char_height_mm = rec.road_class, rec.char_height_mm
        est.size_class = f"H{int(round(rec.char_height_mm))}"
        est.basis = f"design:{rec.design_id}"
        detail["design"] = {"design_id": rec.design_id, "score": _r(best_s, 3), "terms": rounded_terms(terms),
                            "role": "fail-safe: dimensions taken from the record (or between it and a neighbouring "
                                    "record's, basis_detail.between_sizes)",
                            "candidates": [{"design_id": r.design_id, "score": _r(s, 3),
                                            "board_mm": [r.board_width_mm, r.board_height_mm]} for s, r, _ in ranked[:5]],
                            "n_within_margin": len(cands)}
        detail["uncertainty"] = {"method": "design_match_spread", "sigma_log_w": _r(sw), "sigma_log_h": _r(sh),
                                 "calibration": k, "temperature": _r(temp)}
    # a record of fewer columns than were seen was scored on those that fit it best: the sign's
    # column dimensions come from them (every detected column stays among its parts)
    scored = scored_columns(rec, struct) if rec is not None else None
    if scored is not None and "design" in detail:
        detail["design"]["columns_scored"] = scored
    flagged = censored_axes(cut)
    if cfg.cut_widen and len(flagged) == 1 and not censored:
        # a cut edge recorded, not censored: the size stands, its interval reaches the largest
        # board the quad's visible part may belong to (a visible part of 1 − cut_max_hidden)
        if "width" in flagged:
            top = est.board_height.value * plane.aspect / (1.0 - cfg.cut_max_hidden)
            if top > est.board_width.hi:
                est.board_width = Interval(est.board_width.value, est.board_width.lo, top)
                sig_w = max(sig_w, math.log(top / est.board_width.value) / Z90)  # the confidence below
                detail["board_cut"]["interval_up_to_m"] = _r(top, 3)
        else:
            top = est.board_width.value / plane.aspect / (1.0 - cfg.cut_max_hidden)
            if top > est.board_height.hi:
                est.board_height = Interval(est.board_height.value, est.board_height.lo, top)
                sig_h = max(sig_h, math.log(top / est.board_height.value) / Z90)
                detail["board_cut"]["interval_up_to_m"] = _r(top, 3)
    est.design = rec
    est.structure_type = rec.structure_type if rec else None
    est.confidence = _r(math.exp(-Z90 * max(sig_w, sig_h)), 4)

    # ---- perspective: pose, distance, clearance
    W_m, H_m = est.board_width.value, est.board_height.value
    # what the quad spans (metric): the board, or where an edge is cut, its visible part
    Wq, Hq = W_m, H_m
    if censored and len(censored) == 1:
        if "width" in censored:
            Wq = H_m * plane.aspect
        else:
            Hq = W_m / plane.aspect
        detail["board_cut"]["quad_mm"] = [_r(1000.0 * Wq, 1), _r(1000.0 * Hq, 1)]
    pose = None
    if intrinsics:
        try:
            pose = board_pose(plane.quad_px, Wq, Hq, camera)
        except PoseError as e:
            detail["pose_error"] = str(e)
    if pose is not None:
        est.rvec, est.tvec = pose.rvec, pose.tvec
        m = np.linalg.solve(camera.K, pert[1])  # (n, 3, 3)
        lam = np.linalg.norm(m[:, :, 1], axis=1)
        ds = np.linalg.norm((m[:, :, 2] + 0.5 * m[:, :, 0] + 0.5 * m[:, :, 1]) / lam[:, None], axis=1)
        s_d = float(np.std(np.log(ds))) if len(ds) > 3 else 0.0
        sd_tot = math.hypot(sig_h, cfg.calibration_ok * s_d)
        est.distance = _interval(pose.distance_m, sd_tot)
        detail["pose"] = {"method": "solvePnP IPPE", "reproj_rms_px": _r(pose.reproj_rms_px, 4),
                          "alt_reproj_rms_px": _r(pose.alt_reproj_rms_px, 4), "ambiguous": pose.ambiguous,
                          "distance_m": _r(pose.distance_m, 3)}
        if struct.elevation is not None:
            e = struct.elevation
            clr = camera_height_m + e * H_m
            s_c = math.sqrt((e * H_m * sig_h) ** 2 + (struct.elevation_sigma * H_m) ** 2 + cfg.camera_height_sigma_m ** 2)
            src = (struct.pitch or {}).get("source", "board_tilt")
            est.clearance, detail["clearance"] = _clearance(clr, s_c, rec, design, cfg)
            detail["clearance"].update({
                "camera_height_prior_m": camera_height_m, "bottom_above_camera_m": _r(e * H_m, 3),
                "pitch": ("estimated from the board's vertical axis (board assumed plumb)" if src == "board_tilt"
                          else f"{src} combined with the board's tilt (basis_detail.pitch)")})

    # ---- parts
    rel_w, rel_h = sig_quad
    src = "annotated" if obs.board.source == "annotated" else "detected"
    est.parts.append(PartEstimate(obs.board.part_id or f"{obs.sign_id}-board", "board", src, obs.board.confidence,
                                  plane.quad_px.copy(), {"width": est.board_width, "height": est.board_height}))
    for i, o in enumerate(obs.parts):
        if o.part in ("column", "arm"):
            continue
        try:
            uv = o.quad if o.frame == "board" else plane.px_to_uv(o.quad)
        except ValueError:
            continue
        du, dv = box_extent(np.asarray(uv, dtype=float))
        q_px = plane.uv_to_px(uv) if o.frame == "board" else np.asarray(o.quad, dtype=float)
        dims = {"width": _interval(du * Wq, rel_w), "height": _interval(dv * Hq, rel_h)}
        est.parts.append(PartEstimate(o.part_id or f"{obs.sign_id}-{o.part}-{i}", o.part,
                                      "annotated" if o.source == "annotated" else "detected",
                                      o.confidence, q_px, dims))
    col_detail = []
    for c in struct.columns:
        depth = None
        if pose is not None:
            q = c["quad"]
            mid_l, mid_r = (q[0] + q[3]) / 2, (q[1] + q[2]) / 2
            pc, _ = backproject_to_plane(np.array([mid_l, mid_r]), camera, pose.rvec, pose.tvec)
            depth = float(np.mean(pc[:, 2]))
            d_m = float(np.linalg.norm(mid_r - mid_l)) * depth / camera.fx / c["width_fraction"]
        else:
            d_m = c["du"] * Wq
        s_d = math.hypot(c["sigma_d"], rel_w, 0.05)
        snapped, sd = _snap_pipe(d_m * 1000.0, s_d, rec.column_diameter_mm if rec else None)
        sd["depth_m"] = _r(depth, 3)
        col_detail.append({"part_id": c["part_id"], **sd})
        dims = {"diameter": _interval(snapped / 1000.0, cfg.calibration_ok * 0.06)}
        if c["full_length"]:
            dims["length"] = _interval(c["dv"] * Hq, math.hypot(c["sigma_l"], rel_h))
        elif rec:
            dims["length"] = _interval(rec.column_length_m, rel_h)
        obs_c = next(o for o in obs.parts if o.part_id == c["part_id"])
        est.parts.append(PartEstimate(c["part_id"], "column", "annotated" if obs_c.source == "annotated" else "detected",
                                      obs_c.confidence, c["quad"], dims))
    if col_detail:
        detail["columns"] = col_detail
    for a in struct.arms:
        obs_a = next(o for o in obs.parts if o.part_id == a["part_id"])
        dims = {"length": _interval(a["du"] * Wq, rel_w)}
        th = a["dv"] * Hq * 1000.0
        if th > 0:
            snapped, _ = _snap_pipe(th, math.hypot(math.sqrt(2) * cfg.box_sigma_px / max(a["thickness_px"], 0.5), rel_h),
                                    rec.arm_diameter_mm if rec and rec.arm_diameter_mm else None)
            dims["diameter"] = _interval(snapped / 1000.0, cfg.calibration_ok * 0.06)
        est.parts.append(PartEstimate(a["part_id"], "arm", "annotated" if obs_a.source == "annotated" else "detected",
                                      obs_a.confidence, a["quad"], dims))
    # fill from the design record
    if rec is not None:
        n_col_seen = len(struct.columns)
        for j in range(n_col_seen, rec.column_count):
            est.parts.append(PartEstimate(f"{obs.sign_id}-column-design-{j}", "column", "design", None, None,
                                          {"diameter": _interval(rec.column_diameter_m, 0.02),
                                           "length": _interval(rec.column_length_m, max(rel_h, 0.02))}))
        for j in range(len(struct.arms), rec.arm_count):
            dims = {}
            if rec.arm_diameter_mm:
                dims["diameter"] = _interval(rec.arm_diameter_mm / 1000.0, 0.02)
            if rec.arm_length_mm:
                dims["length"] = _interval(rec.arm_length_mm / 1000.0, max(rel_w, 0.02))
            est.parts.append(PartEstimate(f"{obs.sign_id}-arm-design-{j}", "arm", "design", None, None, dims))
    cols = [p for p in est.parts if p.part == "column"]
    if scored:
        cols.sort(key=lambda p: p.part_id not in scored)
    if cols:
        est.column_diameter = cols[0].dims.get("diameter")
        est.column_height = cols[0].dims.get("length")
    arms_e = [p for p in est.parts if p.part == "arm"]
    if arms_e:
        est.arm_diameter = arms_e[0].dims.get("diameter")
        est.arm_length = (_interval(rec.arm_length_mm / 1000.0, max(rel_w, 0.02)) if rec and rec.arm_length_mm
                          else arms_e[0].dims.get("length"))
    est.basis_detail = detail
    return est


def estimate_no_failsafe(obs: SignObservation, camera: Camera | None, parts_catalog, image: np.ndarray | None = None,
                         *, config: SizingConfig | None = None, road_class: str | None = None) -> SignEstimate:
    """The paper's method without the fail-safe (a benchmark baseline, paper §3.1).

    One reference only — the most confident one (ties broken by
    :data:`~signscale.size.config.REFERENCE_PRIORITY`) — with the paper's fixed size class:
    ``H300`` on general roads, ``H500`` on expressways; the road class is taken from the board
    colour (or ``road_class`` when given, else ``general``). No rejection, no design catalog.
    """
    cfg = config or SizingConfig.default()
    cat = catalog_index(parts_catalog)
    intrinsics = camera is not None and camera.source != "default"
    try:
        plane = rectify_board(obs.board.quad, camera if intrinsics else None, (obs.image_width, obs.image_height),
                              corner_sigma_px=cfg.corner_sigma_px, max_view_angle_deg=cfg.max_view_angle_deg,
                              min_side_px=cfg.min_board_side_px, seed=cfg.seed)
    except BoardGeometryError as e:
        return _failed(obs, e.reason, str(e))
    meas, _ = measure_references(obs.parts, plane, image, cfg)
    if road_class is None:
        col = board_colour(image, plane) if image is not None else None
        road_class = (col or {}).get("road_class") or "general"
    sc = "H500" if road_class == "expressway" else "H300"
    hyp = next((h for h in cat.hypotheses if h.road_class == road_class and h.size_class == sc), None)
    if hyp is None or not meas:
        return _failed(obs, "no_reference", "no usable reference")
    prio = {p: i for i, p in enumerate(REFERENCE_PRIORITY)}
    best_id = sorted(meas, key=lambda m: (-m.confidence, prio.get(m.part, 9), m.part_id))[0].part_id
    one = [m for m in meas if m.part_id == best_id]
    f = fuse(one, cat, hyp, plane.aspect, plane.aspect_sigma, cfg)
    if f is None:
        return _failed(obs, "no_reference", "reference has no catalog row")
    W, H = f.width_mm / 1000.0, f.height_mm / 1000.0
    return SignEstimate(sign_id=obs.sign_id, status="ok", basis=f"parts:{one[0].part}",
                        board_width=_interval(W, f.sigma_w), board_height=_interval(H, f.sigma_h),
                        road_class=road_class, size_class=sc, char_height_mm=hyp.char_height_mm,
                        basis_detail={"reference": best_id, "method": "paper, no fail-safe"})
