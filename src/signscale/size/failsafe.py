"""Structure ratios measured in the photo and matching them to the design catalog (paper §3.2).

**Measured ratios** (scale-free, in the board's plane; the column and arms of the supported
structure stand in (or very near) the plane of the board they carry, so the board homography
maps them — this is the pinhole correction with each point's own depth, see
:func:`signscale.geometry.pnp.backproject_to_plane`):

* ``aspect`` — board W/H (from :mod:`signscale.geometry.rectify`);
* ``column_diameter`` — column diameter : board width (Δu of the column's silhouette);
* ``column_length`` — column length : board height (from the column's foot on the road to its
  top; only when the column is not occluded and lies wholly inside the image). With a camera
  pitch, along plumb lines (:func:`plumb_column_length`: the column and the board's vertical
  edges, each vertical); otherwise Δv in the board plane, which extrapolates the homography
  three or more board heights below the quad;
* ``column_spacing`` — centre distance of two columns/legs : board width;
* ``arm_spacing`` — vertical distance of two arms/beams : board height;
* ``edge_to_column`` — column centre → nearest board edge : board width;
* ``elevation`` (intrinsics only) — height of the board's bottom edge above the camera :
  board height, from the quad's two vertical edges as plumb lines
  (:func:`plumb_edge_elevations`; without a pitch prior, from the homography decomposition
  with K). Gravity comes from the camera
  pitch: without a pitch prior (camera mount ``unknown``, no measured pitch) it is the board's
  vertical axis (the pitch estimated from the board's own tilt, poorly observable on a small
  quad); with a prior (:func:`signscale.size.config.pitch_prior`: the camera file's measured
  pitch, or the fitted pitch distribution of its ``vehicle`` / ``handheld`` mount) the pitch is
  the inverse-variance combination of the prior and the board's tilt, and its σ, the roll's σ
  and the corner noise make the elevation's σ (:func:`elevation_with_pitch`). The design
  record predicts ``(clearance − camera_height) / board_height`` with the camera height prior.

**Score** of a design record: Σ over the available terms of z² = ((log measured − log record) / σ)²
(for the terms of :data:`ROBUST_TERMS`, every structure ratio, the heavy-tailed c² log(1 + z²/c²)),
σ = the measurement's σ ⊕ a per-term model slack (:data:`TERM_SLACK`), plus penalties when the
record cannot carry what is seen (more columns or arms than the record has: 16 each; a record
with fewer columns than were detected is scored on the subset of them that fits it best,
:attr:`StructureObs.column_subsets`, one of two or more arms with fewer than were detected on the
arms whose spacing fits it best, :attr:`StructureObs.arm_spacings`) and when its road class contradicts the board colour
(``colour_penalty`` × colour confidence), plus the record's prior as a term
(``record_prior`` = −2 log w, :func:`record_prior_terms`: each structure type equally likely,
:attr:`SizingConfig.record_prior`). When a size prior is given (the references' fused
board, or their robust centre in the fail-safe), ``size_w``/``size_h`` terms compare it to the
record's board.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Any

import numpy as np

from ..catalogs.records import DesignRecord
from ..geometry.homography import apply_homography
from ..geometry.pnp import backproject_to_plane
from ..geometry.rectify import BoardPlane
from .config import RECORD_PRIORS, PitchPrior, SizingConfig
from .model import Observation

#: Model slack (log σ floor) per ratio term: how far real structures may deviate from the record
#: rule for reasons the photo cannot show (rounding to 50 mm, off-plane mounting, pipe wall...).
TERM_SLACK: dict[str, float] = {"aspect": 0.02, "column_diameter": 0.10, "column_length": 0.03,
                                "column_spacing": 0.04, "arm_spacing": 0.06, "edge_to_column": 0.15,
                                "elevation": 0.05, "size_w": 0.02, "size_h": 0.02}
COUNT_PENALTY = 16.0
#: Terms scored with a heavy-tailed (Cauchy) likelihood instead of a Gaussian one: c² log(1 + z²/c²)
#: for z = (measured − predicted) / σ, which is z² for small z and grows only logarithmically past
#: about c σ. Every structure ratio: a detected column's box that stops short of the road (its
#: foot hidden, or the box cut) is an outlier its fitted σ (0.05 in log) does not cover, and so
#: are a spacing between a post and a lamp post boxed as a column (4 "columns" on a roadside
#: board: a column-spacing term of 220–900; since session 14 a record of fewer columns is also
#: scored on the subset that fits it, :attr:`StructureObs.column_subsets`) and the aspect of a
#: quad off the board; a Gaussian
#: term let one of them pick a record of another size class. c chosen on the validation scenes
#: (seed 6001), first for the column length alone (size class right 88.0 % quadratic, 89.0 /
#: 90.1 / 90.1 / 89.5 / 89.0 % for c = 3 / 4 / 5 / 7 / 10), then with every ratio at one c (90.1 %
#: with only the column length heavy-tailed; 90.1 / 91.6 / 91.1 / 90.1 % for c = 3 / 4 / 5 / 7).
#: The elevation and the size terms stay Gaussian.
ROBUST_TERMS: dict[str, float] = {k: 4.0 for k in ("aspect", "column_diameter", "column_length", "column_spacing",
                                                  "arm_spacing", "edge_to_column")}

#: The ratio terms measured on the columns (:func:`column_ratios`).
COLUMN_TERMS = ("column_diameter", "column_length", "edge_to_column", "column_spacing")
#: Up to this many columns seen, a record of fewer columns is scored on the subset of them
#: that fits it best (:attr:`StructureObs.column_subsets`); beyond, on all of them.
MAX_SUBSET_COLUMNS = 6
#: The most columns a design record carries (the catalog's records have one or two): the
#: largest subset size worked out.
MAX_RECORD_COLUMNS = 2
#: Up to this many arms seen, a record of fewer arms (two or more) is scored on those whose
#: spacing fits it best (:attr:`StructureObs.arm_spacings`); beyond, on all of them.
MAX_SUBSET_ARMS = 6
#: The most arms a design record carries (the catalog's F cantilevers and gantries have two):
#: the largest subset size worked out.
MAX_RECORD_ARMS = 2


@dataclass
class StructureObs:
    """Scale-free structure measurements of one sign (see module doc).

    ``ratios`` maps a term name to ``(log value, σ)``; ``columns`` / ``arms`` hold the measured
    part geometry in board units for the metric part estimates. ``column_subsets`` maps a
    column count k below the number of columns seen to the column terms of each k-subset of
    them, as (the columns' part ids, :func:`column_ratios`) in the order of
    :func:`itertools.combinations`: a record of k columns is scored on the subset that fits it
    best (:func:`score_record`, :func:`scored_columns`). Only for 2 to
    :data:`MAX_SUBSET_COLUMNS` columns seen, k up to :data:`MAX_RECORD_COLUMNS` and no smaller
    than the number of annotated columns (each subset keeps them); a record of a k without
    subsets is scored on all the columns. ``ratios`` keeps the column terms over all of them.
    ``arm_spacings`` likewise maps an arm count k (2 ≤ k below the number of arms seen, up to
    :data:`MAX_RECORD_ARMS`, for at most :data:`MAX_SUBSET_ARMS` arms seen) to the log arm
    spacing of each k-subset of the arms: a record of k arms is scored on the spacing
    that fits it best, the other arms being clutter (another sign's arm, one arm boxed twice);
    ``ratios['arm_spacing']`` is that of all of them.
    """

    ratios: dict[str, tuple[float, float]] = field(default_factory=dict)
    n_columns: int = 0
    n_arms: int = 0
    columns: list[dict[str, Any]] = field(default_factory=list)
    arms: list[dict[str, Any]] = field(default_factory=list)
    elevation: float | None = None  # board-bottom height above the camera / board height
    elevation_sigma: float | None = None
    pitch: dict[str, Any] | None = None  # the pitch the elevation used (source, degrees, σ)
    notes: list[str] = field(default_factory=list)
    column_subsets: dict[int, list[tuple[tuple[str, ...], dict[str, tuple[float, float]]]]] = field(
        default_factory=dict)
    arm_spacings: dict[int, list[float]] = field(default_factory=dict)


#: The ratio terms measured against each board dimension: not scored when that dimension is
#: censored (a board edge cut by an occluder, :mod:`signscale.size.extent`).
RATIOS_OF = {"width": ("aspect", "column_diameter", "column_spacing", "edge_to_column"),
             "height": ("aspect", "column_length", "arm_spacing")}


def censor_structure(s: StructureObs, censored) -> StructureObs:
    """``s`` without the ratios to a censored board dimension (:data:`RATIOS_OF`); with the
    height censored also without the elevation (the board's bottom edge in board heights)."""
    drop = {k for axis in censored for k in RATIOS_OF.get(axis, ())}
    if not drop and "height" not in censored:
        return s
    out = replace(s, ratios={k: v for k, v in s.ratios.items() if k not in drop},
                  column_subsets={n: [(ids, {k: v for k, v in sub.items() if k not in drop}) for ids, sub in subs]
                                  for n, subs in s.column_subsets.items()},
                  arm_spacings={} if "arm_spacing" in drop else s.arm_spacings,
                  notes=s.notes + [f"not scored, the board's {' and '.join(sorted(censored))} being a lower bound "
                                   f"(a cut edge): {', '.join(sorted(k for k in s.ratios if k in drop)) or 'no ratio'}"])
    if "height" in censored and s.elevation is not None:
        out = replace(out, elevation=None, elevation_sigma=None)
    return out


def _edges_uv(plane: BoardPlane, quad_px: np.ndarray) -> dict[str, Any]:
    uv = apply_homography(plane.H_inv, quad_px)
    tl, tr, br, bl = uv
    return {"uv": uv, "du": 0.5 * (abs(tr[0] - tl[0]) + abs(br[0] - bl[0])),
            "dv": 0.5 * (abs(bl[1] - tl[1]) + abs(br[1] - tr[1])),
            "cu": float(uv[:, 0].mean()), "cv": float(uv[:, 1].mean()),
            "top_v": float(min(tl[1], tr[1])), "bottom_v": float(max(bl[1], br[1]))}


def _px_sigma(length_px: float, sigma_px: float) -> float:
    return math.sqrt(2.0) * sigma_px / max(length_px, 0.5)


def elevation_ratio(h: np.ndarray, K: np.ndarray, aspect: float) -> float | None:
    """Height of the board's bottom-edge centre above the camera, in board heights.

    From K⁻¹H = λ[W r1 | Hb r2 | t_TL] with Hb = 1: λ = |K⁻¹h2|; the bottom centre is
    (K⁻¹h3 + ½ K⁻¹h1 + K⁻¹h2)/λ (sign chosen so the board is in front of the camera); gravity
    (down) is the board's y axis r2.
    """
    e = float(elevation_ratios(np.asarray(h, dtype=float)[None], K)[0])
    return e if math.isfinite(e) else None


def elevation_ratios(hs: np.ndarray, K: np.ndarray) -> np.ndarray:
    """:func:`elevation_ratio` of a stack of homographies ``(n, 3, 3)`` (NaN where undefined)."""
    m = np.linalg.solve(K, hs)
    lam = np.linalg.norm(m[:, :, 1], axis=1)
    lam = np.where(lam > 0, lam, np.nan)
    lam = np.where(m[:, 2, 2] / lam < 0, -lam, lam)
    p = (m[:, :, 2] + 0.5 * m[:, :, 0] + m[:, :, 1]) / lam[:, None]
    g = m[:, :, 1] / lam[:, None]
    g = g / np.linalg.norm(g, axis=1)[:, None]
    return -np.einsum("nc,nc->n", p, g)


def elevation_with_pitch(h: np.ndarray, hs: np.ndarray, K: np.ndarray, prior: PitchPrior,
                         min_board_sigma_deg: float = 0.5, max_z: float | None = None
                         ) -> tuple[float, float, dict[str, Any]] | None:
    """The board bottom's height above the camera (board heights) with gravity from a pitch prior.

    The camera's up direction, with pitch θ (above the horizon) and no roll, is
    (0, −cos θ, sin θ) in the camera frame (x right, y down, z forward); the elevation is that of
    the quad's two vertical edges, each a plumb line (:func:`plumb_edge_elevations`). θ is the
    inverse-variance combination of the prior and the board's tilt (the pitch at which the
    board's vertical axis is plumb; its σ is the spread over the corner-noise homographies
    ``hs``, at least ``min_board_sigma_deg``), unless the two disagree by more than ``max_z``
    combined σ: the tilt is then taken for a false one (the corners of a small or badly detected
    quad, whose Monte-Carlo spread does not cover their error) and the prior is kept, as
    :func:`signscale.size.config.with_horizon` does with a false horizon. The elevation's σ adds
    in quadrature: the pitch's
    (∂e/∂θ · σ_θ), the roll's (|x| · σ_roll) and the corner noise's (spread of the elevation
    over ``hs`` at the same θ).

    Returns:
        ``(elevation, sigma, detail)`` or None when the homography is degenerate.
    """
    ms = np.linalg.solve(K, np.concatenate([np.asarray(h, dtype=float)[None],
                                            np.asarray(hs, dtype=float).reshape(-1, 3, 3)]))
    lam = np.linalg.norm(ms[:, :, 1], axis=1)
    lam = np.where(lam > 0, lam, np.nan)
    lam = np.where(ms[:, 2, 2] / lam < 0, -lam, lam)
    g = ms[:, :, 1] / lam[:, None]
    if not np.all(np.isfinite(g[0])):
        return None
    tilt = np.degrees(np.arcsin(np.clip(-g[:, 2] / np.linalg.norm(g, axis=1), -1.0, 1.0)))
    tb = tilt[1:][np.isfinite(tilt[1:])]
    th0, s0 = prior.pitch_deg, prior.sigma_deg
    detail: dict[str, Any] = {"source": prior.source, "prior_deg": round(th0, 3), "prior_sigma_deg": round(s0, 3)}
    if math.isfinite(tilt[0]) and len(tb) > 3:
        sb = max(float(np.std(tb)), min_board_sigma_deg)
        z = abs(float(tilt[0]) - th0) / math.hypot(s0, sb)
        detail.update({"board_tilt_deg": round(float(tilt[0]), 3), "board_tilt_sigma_deg": round(sb, 3),
                       "board_tilt_z": round(z, 2)})
        if max_z is not None and z > max_z:
            th, sth = th0, s0
            detail.update({"board_tilt_weight": 0.0, "board_tilt_used": False,
                           "board_tilt_reason": f"{z:.1f} σ from the {prior.source}"})
        else:
            w0, wb = 1.0 / s0 ** 2, 1.0 / sb ** 2
            th, sth = (w0 * th0 + wb * float(tilt[0])) / (w0 + wb), 1.0 / math.sqrt(w0 + wb)
            detail["board_tilt_weight"] = round(wb / (w0 + wb), 3)
    else:
        th, sth = th0, s0
    t = math.radians(th)
    es, x_lat = plumb_edge_elevations(ms, t)
    if not math.isfinite(es[0]):
        return None
    e = float(es[0])
    dt = math.radians(0.01)  # ∂e/∂θ, numerically
    de = (float(plumb_edge_elevations(ms[:1], t + dt)[0][0]) - e) / dt
    ee = es[1:][np.isfinite(es[1:])]
    s_mc = float(np.std(ee)) if len(ee) > 3 else 0.0
    sig = math.sqrt((de * math.radians(sth)) ** 2 + (abs(x_lat) * math.radians(prior.roll_sigma_deg)) ** 2
                    + s_mc ** 2)
    detail.update({"pitch_deg": round(th, 3), "pitch_sigma_deg": round(sth, 3)})
    return e, sig, detail


#: The board corners in the homographies' board frame (TL, TR, BR, BL; columns).
_UNIT_CORNERS = np.array([[0.0, 1.0, 1.0, 0.0], [0.0, 0.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]])


def _up_forward(pitch_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The world's up and the horizontal forward direction in the camera frame (x right, y down,
    z forward) for pitch ``pitch_rad`` and no roll: (0, −cos θ, sin θ) and (0, sin θ, cos θ)."""
    return (np.array([0.0, -math.cos(pitch_rad), math.sin(pitch_rad)]),
            np.array([0.0, math.sin(pitch_rad), math.cos(pitch_rad)]))


def plumb_edge_elevations(ms: np.ndarray, pitch_rad: float) -> tuple[np.ndarray, float]:
    """The board bottom's height above the camera in board heights from its two vertical edges,
    each a plumb line, for a camera of pitch ``pitch_rad`` and no roll; ``ms`` are K⁻¹H of
    ``(n, 3, 3)`` board homographies (their corners are the quad's).

    A corner's ray r makes the elevation angle α with the horizontal, tan α = (r·up) / |r
    without its up component|. The top and bottom corner of one edge lie on one vertical line at
    one horizontal distance D, so their heights are D tan α_top and D tan α_bottom, the board's
    height is D (tan α_top − tan α_bottom) and the bottom's elevation in board heights is
    tan α_bottom / (tan α_top − tan α_bottom), whatever the board's yaw, distance or size. The
    estimate is the mean of the two edges'. It uses the corners' image positions alone, not the
    plane the homography implies, which a noisy quad tilts (a detected quad's rectangle
    constraint puts its errors into the elevation).

    Returns:
        ``(elevations (n,), lateral offset of the first quad's bottom centre in board heights)``;
        NaN where an edge's top is not above its bottom.
    """
    up = _up_forward(pitch_rad)[0]
    r = ms @ _UNIT_CORNERS  # (n, 3, 4): the corners' rays up to scale
    r = r / r[:, 2:3, :]  # K's last row is (0, 0, 1): the third component is the image point's scale
    hu = np.einsum("c,ncj->nj", up, r)
    horiz = np.linalg.norm(r - hu[:, None, :] * up[:, None], axis=1)
    ta = hu / horiz
    span_l, span_r = ta[:, 0] - ta[:, 3], ta[:, 1] - ta[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        e = 0.5 * (ta[:, 3] / span_l + ta[:, 2] / span_r)
        e = np.where((span_l > 0) & (span_r > 0), e, np.nan)
        lat = 0.5 * (r[0, 0, 3] / horiz[0, 3] / span_l[0] + r[0, 0, 2] / horiz[0, 2] / span_r[0])
    return e, float(lat)


def plumb_column_length(board_quad: np.ndarray, column_quad: np.ndarray, K: np.ndarray, pitch_rad: float,
                        u_column: float) -> float | None:
    """A column's length in board heights from plumb lines: the column and the board's two
    vertical edges are vertical, so each one's height is its forward horizontal depth z times
    the difference of tan α' = (r·up) / (r·forward) between its top and bottom (r a corner's
    ray, up and forward the camera's, for pitch ``pitch_rad`` and no roll). The board's edges
    give z / H at its left and right edge; along the board's width z is affine in the board's
    u, so the column, at ``u_column`` (its top, where the homography is near the quad), has
    z_c / H = z_left / H + u (z_right − z_left) / H, and its length z_c / H · (tan α'_top −
    tan α'_bottom) board heights. Unlike the homography's v extrapolated to the road, three or
    more board heights below the quad, it does not carry the quad's perspective error down the
    column. None when a depth or a length comes out not positive."""
    up, fwd = _up_forward(pitch_rad)
    b = np.asarray(board_quad, dtype=float).reshape(4, 2)
    c = np.asarray(column_quad, dtype=float).reshape(4, 2)
    pts = np.vstack([b, 0.5 * (c[0] + c[1]), 0.5 * (c[3] + c[2])])
    r = np.linalg.solve(K, np.c_[pts, np.ones(len(pts))].T)
    rf = fwd @ r
    if np.any(rf <= 0):
        return None
    ta = (up @ r) / rf
    span_l, span_r, span_c = ta[0] - ta[3], ta[1] - ta[2], ta[4] - ta[5]
    if span_l <= 0 or span_r <= 0 or span_c <= 0:
        return None
    z = 1.0 / span_l + float(u_column) * (1.0 / span_r - 1.0 / span_l)
    return float(z * span_c) if z > 0 else None


def plane_pose_units(plane: BoardPlane) -> tuple[np.ndarray, np.ndarray]:
    """Board pose (rvec, tvec) in board-height units from the homography and the plane's camera.

    Board object frame as :mod:`signscale.geometry.pnp` (origin at the board centre, x right,
    y down) with the board's height = 1 and width = the aspect.
    """
    import cv2

    K = plane.camera.K
    m = np.linalg.solve(K, plane.H)
    lam = np.linalg.norm(m[:, 1])
    if (m[:, 2] / lam)[2] < 0:
        lam = -lam
    r1 = m[:, 0] / np.linalg.norm(m[:, 0]) * np.sign(lam)
    r2 = m[:, 1] / lam
    r1 = r1 - (r1 @ r2) * r2 / (r2 @ r2)
    r1, r2 = r1 / np.linalg.norm(r1), r2 / np.linalg.norm(r2)
    R = np.c_[r1, r2, np.cross(r1, r2)]
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    t = (m[:, 2] + 0.5 * m[:, 0] + 0.5 * m[:, 1]) / lam
    return cv2.Rodrigues(R)[0].reshape(3), t


#: Margins on the design catalog's longest column (in board heights) and widest column (in board
#: widths) beyond which a detected column is not taken for the sign's support (:func:`support_limits`).
SUPPORT_LENGTH_MARGIN = 1.5
SUPPORT_DIAMETER_MARGIN = 2.0


def support_limits(records: list[DesignRecord]) -> tuple[float, float] | None:
    """(longest, widest) column a sign may have, in board heights and board widths: the design
    catalog's largest column length : board height and column diameter : board width, times
    :data:`SUPPORT_LENGTH_MARGIN` / :data:`SUPPORT_DIAMETER_MARGIN`; None without records."""
    if not records:
        return None
    return (SUPPORT_LENGTH_MARGIN * max(r.column_length_mm / r.board_height_mm for r in records),
            SUPPORT_DIAMETER_MARGIN * max(r.column_diameter_mm / r.board_width_mm for r in records))


def column_ratios(columns: list[dict[str, Any]], aspect: float) -> dict[str, tuple[float, float]]:
    """The column terms (``column_diameter``, ``column_length``, ``edge_to_column``,
    ``column_spacing``: (log value, σ)) of the measured columns ``columns``
    (:attr:`StructureObs.columns`): the diameter and the edge distance from the column best
    measured across, the length from the best measured full-length one, the spacing between
    the outermost two."""
    out: dict[str, tuple[float, float]] = {}
    if not columns:
        return out
    c0 = min(columns, key=lambda c: c["sigma_d"])
    dr = c0.get("diameter_units", c0["du"] * aspect) / aspect
    if dr > 0 and math.isfinite(dr):
        out["column_diameter"] = (math.log(dr), c0["sigma_d"])
    full = [c for c in columns if c["full_length"] and c["dv"] > 0]
    if full:
        c1 = min(full, key=lambda c: c["sigma_l"])
        out["column_length"] = (math.log(c1["dv"]), c1["sigma_l"])
    cu = c0["cu"]
    edge = -cu if cu < 0 else (cu - 1.0 if cu > 1 else min(cu, 1 - cu))
    if edge > 0.02:
        out["edge_to_column"] = (math.log(edge), 0.1)
    if len(columns) >= 2:
        us = sorted(c["cu"] for c in columns)
        sp = us[-1] - us[0]
        if sp > 0:
            out["column_spacing"] = (math.log(sp), 0.03)
    return out


def measure_structure(parts: list[Observation], plane: BoardPlane, image_size: tuple[int, int],
                      intrinsics: bool, config: SizingConfig, perturbed_h: np.ndarray | None = None,
                      pitch: PitchPrior | None = None, limits: tuple[float, float] | None = None) -> StructureObs:
    """Measure the structure ratios of a sign from its column/arm parts (image frame).

    Args:
        parts: all parts of the sign (only ``column`` and ``arm`` in frame ``image`` are used).
        plane: the rectified board.
        image_size: (width, height) px, to tell truncated columns.
        intrinsics: whether ``plane.camera`` holds real intrinsics (enables ``elevation``).
        config: pixel noise settings.
        perturbed_h: ``(n, 3, 3)`` board homographies under corner noise (for the elevation σ).
        pitch: the camera's pitch prior (:func:`signscale.size.config.pitch_prior`), or None:
            gravity from the board's vertical axis.
        limits: (longest, widest) column of any design (:func:`support_limits`): a detected
            column longer or wider than that, relative to the board, is something else (a lamp
            post, another sign's support, a building edge) and is left out, with a note.
    """
    s = StructureObs()
    s.ratios["aspect"] = (math.log(plane.aspect), plane.aspect_sigma)
    pitch_rad = None  # the pitch the elevation used, for the columns' plumb lengths
    if intrinsics and plane.camera is not None:
        hs = np.zeros((0, 3, 3)) if perturbed_h is None else np.asarray(perturbed_h, dtype=float).reshape(-1, 3, 3)
        if pitch is not None:
            got = elevation_with_pitch(plane.H, hs, plane.camera.K, pitch, config.pitch_min_board_sigma_deg,
                                       config.pitch_board_max_z)
            if got is not None:
                s.elevation, s.elevation_sigma, s.pitch = got
                pitch_rad = math.radians(got[2]["pitch_deg"])
        else:
            e0 = elevation_ratio(plane.H, plane.camera.K, plane.aspect)
            if e0 is not None:
                es = elevation_ratios(hs, plane.camera.K)
                es = es[np.isfinite(es)]
                sig = float(np.std(es)) if len(es) > 3 else 0.3
                s.elevation, s.elevation_sigma = e0, sig
                s.pitch = {"source": "board_tilt"}
    w_img, h_img = image_size
    cols = [p for p in parts if p.part == "column" and p.frame == "image"]
    arms = [p for p in parts if p.part == "arm" and p.frame == "image"]
    s.n_arms = len(arms)
    for c in cols:
        q = np.asarray(c.quad, dtype=float)
        e = _edges_uv(plane, q)
        if not np.all(np.isfinite(e["uv"])):
            s.notes.append(f"column {c.part_id}: maps to infinity in the board plane; ignored")
            continue
        sig_px = config.annotated_sigma_px if c.source == "annotated" else config.box_sigma_px
        width_px = 0.5 * (np.linalg.norm(q[1] - q[0]) + np.linalg.norm(q[2] - q[3]))
        length_px = 0.5 * (np.linalg.norm(q[3] - q[0]) + np.linalg.norm(q[2] - q[1]))
        # a detected box is not the silhouette: its fitted width and length fractions and scatter
        wf, ws, lf, ls = ((1.0, 0.0, 1.0, 0.0) if c.source == "annotated" else
                          (config.column_box_width, config.column_box_width_sigma, config.column_box_length,
                           config.column_box_length_sigma))
        # occlusion (e.g. by the board in front of a roadside post) does not shorten an annotated
        # silhouette; a column cut by the image border or flagged truncated does not reach the road
        occluded = bool(c.attributes.get("truncated", False)) or (
            bool(c.attributes.get("occluded", False)) and c.source != "annotated")
        inside = (q[:, 0].min() > 1 and q[:, 1].min() > 1 and q[:, 0].max() < w_img - 1
                  and q[:, 1].max() < h_img - 1)
        dv = e["dv"]
        if pitch_rad is not None:  # with a pitch, the length along plumb lines (no extrapolation)
            u_top = float(apply_homography(plane.H_inv, (0.5 * (q[0] + q[1]))[None])[0, 0])
            plumb = plumb_column_length(plane.quad_px, q, plane.camera.K, pitch_rad, u_top) \
                if math.isfinite(u_top) else None
            dv = dv if plumb is None else plumb
        du, dv = e["du"] / wf, dv / lf
        if limits is not None and c.source != "annotated" and (dv > limits[0] or du > limits[1]):
            s.notes.append(f"column {c.part_id}: {dv:.2f} board heights long, {du:.3f} board "
                           f"widths wide, beyond any design's ({limits[0]:.2f} / {limits[1]:.3f} with margins): "
                           f"not this sign's support; ignored")
            continue
        s.columns.append({"part_id": c.part_id, "du": du, "dv": dv, "cu": e["cu"],
                          "width_px": float(width_px), "length_px": float(length_px), "width_fraction": wf,
                          "full_length": inside and not occluded, "quad": q, "annotated": c.source == "annotated",
                          "sigma_d": math.hypot(_px_sigma(width_px, sig_px), ws),
                          "sigma_l": math.hypot(_px_sigma(length_px, sig_px), ls)})
    s.n_columns = len(s.columns)
    if s.columns and plane.camera is not None:
        # a column is a cylinder: its silhouette is not foreshortened, so its diameter is
        # silhouette px × its own depth / f (depth from the board plane, board-height units)
        rvec, tvec = plane_pose_units(plane)
        for c in s.columns:
            q = c["quad"]
            mids = np.array([(q[0] + q[3]) / 2, (q[1] + q[2]) / 2])
            pc, _ = backproject_to_plane(mids, plane.camera, rvec, tvec)
            depth = float(np.mean(pc[:, 2]))
            c["diameter_units"] = (float(np.linalg.norm(mids[1] - mids[0])) * depth / plane.camera.fx
                                   / c["width_fraction"] if depth > 0 else float("nan"))
    s.ratios.update(column_ratios(s.columns, plane.aspect))
    if 1 < len(s.columns) <= MAX_SUBSET_COLUMNS:
        # a record with k < n columns explains k of the n seen, the rest being clutter (a lamp
        # post, a tree trunk, another sign's support boxed as a column): each k-subset's ratios;
        # an annotated column is the sign's, so every subset keeps it
        n_ann = sum(c["annotated"] for c in s.columns)
        for k in range(max(1, n_ann), min(len(s.columns) - 1, MAX_RECORD_COLUMNS) + 1):
            s.column_subsets[k] = [(tuple(c["part_id"] for c in sub), column_ratios(list(sub), plane.aspect))
                                   for sub in combinations(s.columns, k) if sum(c["annotated"] for c in sub) == n_ann]
    for a in arms:
        q = np.asarray(a.quad, dtype=float)
        e = _edges_uv(plane, q)
        if not np.all(np.isfinite(e["uv"])):
            continue
        thick_px = 0.5 * (np.linalg.norm(q[3] - q[0]) + np.linalg.norm(q[2] - q[1]))
        s.arms.append({"part_id": a.part_id, "du": e["du"], "dv": e["dv"], "cv": e["cv"],
                       "thickness_px": float(thick_px), "quad": q})
    if len(s.arms) >= 2:
        vs = sorted(a["cv"] for a in s.arms)
        sp = vs[-1] - vs[0]
        if sp > 0:
            s.ratios["arm_spacing"] = (math.log(sp), 0.04)
            if len(vs) <= MAX_SUBSET_ARMS:  # a record of k arms explains k of those seen
                for k in range(2, min(len(vs) - 1, MAX_RECORD_ARMS) + 1):
                    sps = [sub[-1] - sub[0] for sub in combinations(vs, k)]
                    s.arm_spacings[k] = [math.log(x) for x in sps if x > 0]
    return s


def score_record(rec: DesignRecord, s: StructureObs, *, size: tuple[float, float, float, float] | None,
                 colour: dict[str, Any] | None, camera_height_m: float | None, config: SizingConfig,
                 censored: dict[str, float] | None = None, prior: dict[str, float] | None = None
                 ) -> tuple[float, dict[str, float]]:
    """Score of one design record (lower is better) and its terms (see module doc).

    Args:
        rec: the record.
        s: measured structure ratios.
        size: optional (log W, log H, σ_logW, σ_logH) board-size prior in mm.
        colour: :func:`signscale.size.references.board_colour` result or None.
        camera_height_m: camera height prior for the elevation term (None disables it).
        config: settings.
        censored: board dimensions (``width`` / ``height``) of which ``size`` is only a lower
            bound (a board edge cut by an occluder, :mod:`signscale.size.extent`), each with the
            most the board may exceed it (log): that size term is :func:`censored_nll` (a record
            anywhere from the bound to that much more fits about alike, a smaller one as usual).
        prior: the records' prior terms (:func:`record_prior_terms`): the record's is its
            ``record_prior`` term; None or a record without one: no prior term.
    """
    return _score(rec, s, _term_sigmas(s, size), size, colour, camera_height_m, config, censored=censored,
                  prior=prior)


def record_prior_terms(records: list[DesignRecord], mode: str) -> dict[str, float] | None:
    """Per design id, −2 log of the record's prior weight (a score term, :func:`score_record`),
    the weights averaging 1 over ``records`` (the whole catalog): ``mode`` ``"structure_type"``
    (:attr:`SizingConfig.record_prior`) gives each structure type the same share and splits it
    evenly between its records, w = N / (T · n_type) for N records of T types, n_type of the
    record's; ``"record"`` every record the same weight: None (no prior terms)."""
    if mode not in RECORD_PRIORS:
        raise ValueError(f"record prior must be one of {RECORD_PRIORS}, got {mode!r}")
    if mode == "record" or not records:
        return None
    n_type: dict[str, int] = {}
    for r in records:
        n_type[r.structure_type] = n_type.get(r.structure_type, 0) + 1
    return {r.design_id: -2.0 * math.log(len(records) / (len(n_type) * n_type[r.structure_type])) for r in records}


def _term_sigmas(s: StructureObs, size: tuple[float, float, float, float] | None) -> dict[str, float]:
    """σ of each ratio term and of the size terms: the same for every record."""
    sig = {k: math.hypot(sg, TERM_SLACK.get(k, 0.05)) for k, (_, sg) in s.ratios.items()}
    if size is not None:
        sig["size_w"] = math.hypot(size[2], TERM_SLACK["size_w"])
        sig["size_h"] = math.hypot(size[3], TERM_SLACK["size_h"])
    return sig


#: id(record) → (record, predicted ratios, their logs so far): a record is frozen, so what it
#: predicts is worked out once.
_PREDICTED: dict[int, tuple[DesignRecord, dict[str, float], dict[str, float]]] = {}


def _predicted(rec: DesignRecord) -> tuple[dict[str, float], dict[str, float]]:
    hit = _PREDICTED.get(id(rec))
    if hit is None or hit[0] is not rec:
        W, H = rec.board_width_mm, rec.board_height_mm
        pred: dict[str, float] = {"aspect": W / H, "column_diameter": rec.column_diameter_mm / W,
                                  "column_length": rec.column_length_mm / H}
        if rec.column_spacing_mm:
            pred["column_spacing"] = rec.column_spacing_mm / W
        if rec.arm_spacing_mm:
            pred["arm_spacing"] = rec.arm_spacing_mm / H
        if rec.edge_to_column_mm and rec.edge_to_column_mm > 0:
            pred["edge_to_column"] = rec.edge_to_column_mm / W
        if len(_PREDICTED) > 4096:
            _PREDICTED.clear()
        hit = _PREDICTED[id(rec)] = (rec, pred, {})
    return hit[1], hit[2]


def _log(logs: dict[str, float], key: str, value: float) -> float:
    """math.log(value), remembered under ``key`` (computed when first needed, as it may raise)."""
    v = logs.get(key)
    if v is None:
        v = logs[key] = math.log(value)
    return v


def _score(rec: DesignRecord, s: StructureObs, sigmas: dict[str, float], size, colour, camera_height_m,
           config: SizingConfig, round_terms: bool = True, censored: dict[str, float] | None = None,
           prior: dict[str, float] | None = None) -> tuple[float, dict[str, float]]:
    """:func:`score_record` with the term σ of :func:`_term_sigmas` (``round_terms`` False:
    the terms as computed, for :func:`rounded_terms` later)."""
    W, H = rec.board_width_mm, rec.board_height_mm
    pred, logs = _predicted(rec)
    terms: dict[str, float] = {}
    subsets = _subsets_for(rec, s)
    for k, (lv, _) in s.ratios.items():
        if k not in pred or (subsets and k in COLUMN_TERMS):
            continue
        lp = logs.get(k)  # _log, inline (the loop runs for every record of every hypothesis)
        if lp is None:
            lp = logs[k] = math.log(pred[k])
        if k == "arm_spacing" and s.n_arms > rec.arm_count and s.arm_spacings.get(rec.arm_count):
            lv = min(s.arm_spacings[rec.arm_count], key=lambda x: abs(x - lp))  # the arms that fit it best
        z2 = ((lv - lp) / sigmas[k]) ** 2
        c = ROBUST_TERMS.get(k)
        terms[k] = z2 if c is None else c * c * math.log1p(z2 / (c * c))
    if subsets:  # the record's columns are the subset of those seen that fits it best
        terms.update(_best_subset(subsets, pred, logs)[1])
    if s.elevation is not None and camera_height_m is not None:
        e_pred = (rec.clearance_mm / 1000.0 - camera_height_m) / (H / 1000.0)
        sig = math.sqrt(s.elevation_sigma ** 2 + (config.camera_height_sigma_m / (H / 1000.0)) ** 2
                        + (TERM_SLACK["elevation"] * max(abs(e_pred), 0.5)) ** 2)
        terms["elevation"] = ((s.elevation - e_pred) / sig) ** 2
    if size is not None:
        lw, lh, _, _ = size
        rw, rh = lw - _log(logs, " W", W), lh - _log(logs, " H", H)
        cw, ch = (censored or {}).get("width"), (censored or {}).get("height")
        # a lower bound (a cut edge): the censored likelihood, else Gaussian
        terms["size_w"] = (rw / sigmas["size_w"]) ** 2 if cw is None else \
            censored_nll(rw, sigmas["size_w"], cw, config.cut_false_rate)
        terms["size_h"] = (rh / sigmas["size_h"]) ** 2 if ch is None else \
            censored_nll(rh, sigmas["size_h"], ch, config.cut_false_rate)
    if s.n_columns > rec.column_count:
        terms["column_count"] = COUNT_PENALTY
    if s.n_arms > rec.arm_count:
        terms["arm_count"] = COUNT_PENALTY
    if colour and colour.get("road_class") and colour["road_class"] != rec.road_class:
        terms["colour"] = config.colour_penalty * float(colour.get("confidence", 0.0))
    if prior and prior.get(rec.design_id):
        terms["record_prior"] = prior[rec.design_id]
    return float(sum(terms.values())), rounded_terms(terms) if round_terms else terms


#: What a column term a subset does not measure (its column not seen to the road, say) costs
#: when another subset measures it: the expected z² of a measurement that fits, so that a
#: subset does not win by measuring less.
UNMEASURED_TERM = 1.0


def _best_subset(subsets: list[tuple[tuple[str, ...], dict[str, tuple[float, float]]]], pred: dict[str, float],
                 logs: dict[str, float]) -> tuple[tuple[str, ...], dict[str, float]]:
    """(part ids, column terms) of the subset of the columns seen
    (:attr:`StructureObs.column_subsets`) that fits a record best (lowest sum), against its
    predicted ratios ``pred`` (as the ratio terms of :func:`_score`); a term some subsets
    measure and this one does not counts :data:`UNMEASURED_TERM`. The first of equal subsets
    wins."""
    best: tuple[tuple[str, ...], dict[str, float]] = ((), {})
    best_sum = math.inf
    keys = [k for k in COLUMN_TERMS if k in pred and any(k in sub for _, sub in subsets)]
    for ids, sub in subsets:
        out: dict[str, float] = {}
        for k in keys:
            got = sub.get(k)
            if got is None:
                out[k] = UNMEASURED_TERM
                continue
            lp = logs.get(k)
            if lp is None:
                lp = logs[k] = math.log(pred[k])
            z2 = ((got[0] - lp) / math.hypot(got[1], TERM_SLACK[k])) ** 2
            c = ROBUST_TERMS[k]
            out[k] = c * c * math.log1p(z2 / (c * c))
        total = sum(out.values())
        if total < best_sum:
            best, best_sum = (ids, out), total
    return best


def _subsets_for(rec: DesignRecord, s: StructureObs):
    """The column subsets ``rec`` is scored on (:attr:`StructureObs.column_subsets` of its
    column count, when it carries fewer columns than were seen), or None: all the columns."""
    return s.column_subsets.get(rec.column_count) if s.n_columns > rec.column_count else None


def scored_columns(rec: DesignRecord, s: StructureObs) -> list[str] | None:
    """The part ids of the columns ``rec`` was scored on when it carries fewer columns than were
    seen (the subset that fits it best, :func:`score_record`); None when it was scored on all."""
    subsets = _subsets_for(rec, s)
    if not subsets:
        return None
    pred, logs = _predicted(rec)
    return list(_best_subset(subsets, pred, logs)[0])


def censored_residual(r: float, excess: float | None) -> float:
    """Residual ``r`` (log measured − log record) of a measurement that is a lower bound of
    the true size, which exceeds it by at most ``excess`` (log): 0 inside, else the distance
    from that range; ``r`` itself when not censored (``excess`` None)."""
    if excess is None or r > 0:
        return r
    return min(r + excess, 0.0)


def censored_nll(r: float, sigma: float, excess: float, false_rate: float) -> float:
    """−2 log likelihood, on the scale of a Gaussian term z², of the log residual ``r`` (measured
    − record) of a board dimension measured across a cut edge (:mod:`signscale.size.extent`).

    Two cases: the flag is false (probability ``false_rate``) and the measurement is the size,
    Gaussian with ``sigma``; or the board goes on behind the occluder by up to ``excess`` (log),
    any amount alike: r uniform on [−excess, 0] with Gaussian tails of ``sigma`` either side.
    The likelihood, scaled so that ``false_rate`` 1 gives z² exactly, is
    π e^(−z²/2) + (1 − π) k e^(−d²/2σ²), k = √(2π)σ / (excess + √(2π)σ), d the distance of r
    from the range. A record at the visible size scores a little better than a larger one
    within the range; a smaller one is penalised as without the cut.
    """
    sig = max(float(sigma), 1e-9)
    z2 = (r / sig) ** 2
    d = censored_residual(r, excess)
    root = math.sqrt(2.0 * math.pi) * sig
    k = root / (excess + root)
    # in logs, so that far residuals do not underflow (log 0 = −inf drops a component)
    with np.errstate(divide="ignore"):
        a = float(np.log(false_rate)) - 0.5 * z2
        b = float(np.log((1.0 - false_rate) * k)) - 0.5 * (d / sig) ** 2
    return -2.0 * float(np.logaddexp(a, b))


def rounded_terms(terms: dict[str, float]) -> dict[str, float]:
    """A record's score terms as :func:`score_record` reports them: rounded to 3 decimals."""
    return {k: round(v, 3) for k, v in terms.items()}


def rank_records(records: list[DesignRecord], s: StructureObs, *, size: tuple[float, float, float, float] | None,
                 colour: dict[str, Any] | None, camera_height_m: float | None, config: SizingConfig,
                 round_terms: bool = True, censored: dict[str, float] | None = None,
                 prior: dict[str, float] | None = None) -> list[tuple[float, DesignRecord, dict]]:
    """All records scored and sorted best first (ties broken by design id for determinism).

    ``round_terms`` False: each record's terms unrounded (the scores are the same); a caller
    that reports only a few records' terms rounds those with :func:`rounded_terms`.
    ``censored``, ``prior``: as for :func:`score_record`.
    """
    sigmas = _term_sigmas(s, size)  # :func:`score_record` of each, the term σ worked out once
    out = []
    for r in records:
        sc, t = _score(r, s, sigmas, size, colour, camera_height_m, config, round_terms, censored, prior)
        out.append((sc, r, t))
    out.sort(key=lambda x: (x[0], x[1].design_id))
    return out
