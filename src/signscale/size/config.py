"""Tunable settings of the sizing engine, with their documented defaults.

The interval calibration factors are not hand-set: they are fitted on synthetic validation
scenes by ``bench/bench_sizing.py --calibrate`` and stored in ``data/sizing_calibration.json``
(see :func:`load_calibration`); without that file the factors are 1.0 and
``SizingConfig.calibration_source`` says ``uncalibrated``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

#: z of a two-sided 90 % normal interval.
Z90 = 1.6448536269514722

#: Order in which the no-fail-safe baseline (paper §3.1 "the part with the highest confidence in
#: size information") breaks ties between equally confident references: the route shield has a
#: fixed, large outline; a text line's box height is the character height; the arrow stroke is
#: small in the image.
REFERENCE_PRIORITY: tuple[str, ...] = ("route_shield", "text_line", "arrow")


#: The values of :attr:`SizingConfig.record_prior`.
RECORD_PRIORS = ("structure_type", "record")


@dataclass(frozen=True)
class InkModel:
    """How tall a text line's ink, measured in the photo, is relative to its nominal height.

    ``fraction`` is a property of the typeface (how far its glyphs reach into the character
    frame) and of how the ink edge is cut (:func:`signscale.size.references.measure_text_line`);
    ``sigma_at(px) = hypot(spread, (scatter_px / px)³)`` is the 1-σ (log) scatter from line to
    line: which glyphs a line holds, plus blur and sampling, which dominate below ~10 px of ink
    (``px``: the measured ink height in photo pixels). ``shared`` is the part of ``spread``
    common to all lines of one photo (its blur): it does not average out over a sign's lines.
    Fitted on rendered scenes by ``bench/bench_ink_fraction.py`` (``bench/results/ink_fraction.md``).
    """

    fraction: float
    spread: float
    scatter_px: float
    shared: float = 0.0

    def sigma_at(self, px: float) -> float:
        return math.hypot(self.spread, (self.scatter_px / px) ** 3)


@dataclass(frozen=True)
class PitchPrior:
    """What is known of a camera's pitch before the board is seen (degrees, positive above the
    horizon): a Gaussian ``pitch_deg`` ± ``sigma_deg`` and the roll's 1-σ ``roll_sigma_deg``
    (the roll is taken as 0). ``source``: ``camera_pitch`` (measured, from the camera file),
    ``vehicle_prior`` or ``handheld_prior`` (the mount's fitted prior)."""

    pitch_deg: float
    sigma_deg: float
    roll_sigma_deg: float
    source: str


def pitch_prior(camera, config: "SizingConfig") -> PitchPrior | None:
    """The camera's pitch prior from what its camera-file row says (``mount``, ``pitch_deg``,
    ``pitch_sigma_deg``), or None (``unknown`` mount, no measured pitch, or no camera): the pitch
    is then estimated from the board's own tilt alone."""
    if camera is None:
        return None
    mount = getattr(camera, "mount", "unknown")
    roll = config.vehicle_roll_sigma_deg if mount == "vehicle" else config.handheld_roll_sigma_deg
    pd = getattr(camera, "pitch_deg", None)
    if pd is not None:
        sg = getattr(camera, "pitch_sigma_deg", None)
        return PitchPrior(float(pd), float(sg if sg is not None else config.measured_pitch_sigma_deg), roll,
                          "camera_pitch")
    if mount == "vehicle":
        return PitchPrior(config.vehicle_pitch_deg, config.vehicle_pitch_sigma_deg, roll, "vehicle_prior")
    if mount == "handheld":
        return PitchPrior(config.handheld_pitch_deg, config.handheld_pitch_sigma_deg, roll, "handheld_prior")
    return None


def with_horizon(prior: PitchPrior | None, horizon, camera, config: "SizingConfig"
                 ) -> tuple[PitchPrior | None, dict[str, Any]]:
    """The pitch prior with the photo's horizon (:func:`signscale.geometry.horizon.estimate_horizon`)
    taken into account, and what was done (``basis_detail.horizon``).

    The horizon's pitch assumes no roll: a roll of σ_roll moves the horizon at the image centre by
    |cx − x_vp| / fx · tan σ_roll (normalised), which is added to its σ. A measured pitch of the camera file is kept
    as it is; without a mount prior the horizon is the prior (source ``horizon``); otherwise the
    two are combined by inverse variance (source ``horizon+<prior>``), unless they disagree by
    more than ``config.horizon_max_z`` combined σ: the horizon is then taken for a false one
    (lines of something else meeting by chance) and the prior is kept.
    """
    if horizon is None:
        return prior, {"found": False, "used": False}
    detail: dict[str, Any] = {"found": True, "pitch_deg": round(horizon.pitch_deg, 3), **horizon.detail,
                              "horizon_sigma_deg": round(horizon.sigma_deg, 3)}
    if prior is not None and prior.source == "camera_pitch":
        return prior, {**detail, "used": False, "reason": "the camera file gives a measured pitch"}
    roll = prior.roll_sigma_deg if prior is not None else config.handheld_roll_sigma_deg
    off = abs(float(camera.cx) - horizon.vp_px[0]) * math.tan(math.radians(roll))
    sh = math.hypot(horizon.sigma_deg, math.degrees(math.atan2(off, float(camera.fx))))  # normalised offset
    detail["sigma_deg"] = round(sh, 3)
    if prior is None:
        return PitchPrior(horizon.pitch_deg, sh, roll, "horizon"), {**detail, "used": True}
    z = abs(horizon.pitch_deg - prior.pitch_deg) / math.hypot(prior.sigma_deg, sh)
    detail["z_vs_prior"] = round(z, 2)
    if z > config.horizon_max_z:
        return prior, {**detail, "used": False, "reason": f"{z:.1f} σ from the {prior.source}"}
    w0, w1 = 1.0 / prior.sigma_deg ** 2, 1.0 / sh ** 2
    th = (w0 * prior.pitch_deg + w1 * horizon.pitch_deg) / (w0 + w1)
    return (PitchPrior(th, 1.0 / math.sqrt(w0 + w1), roll, f"horizon+{prior.source}"),
            {**detail, "used": True, "weight": round(w1 / (w0 + w1), 3)})


def calibration_path() -> Path:
    from .. import workspace
    return workspace.data_dir() / "sizing_calibration.json"


@dataclass(frozen=True)
class SizingConfig:
    """Settings of :func:`signscale.size.estimate_sign`.

    Attributes:
        corner_sigma_px: 1-σ pixel noise of *detected* board corners, used for the Monte-Carlo
            intervals, the aspect and the elevation uncertainty. Fitted on the shipped detector's
            quads of the validation scenes (``bench/bench_sizing.py --fit-detected``): the σ at
            which 90 % of their aspect ratios lie within ±1.645 σ of the truth (their corner
            errors are heavy-tailed: median 0.62 px per axis, 90th percentile 2.5 px, over the quads
            that pass the quad check).
        box_sigma_px: 1-σ pixel noise of each edge of a *detected* reference box.
        annotated_sigma_px: 1-σ pixel noise of annotated corners and box edges (a careful
            annotation, or synthetic truth), used instead of ``corner_sigma_px`` /
            ``box_sigma_px`` for observations with ``source == 'annotated'``.
        stroke_sigma_px: 1-σ error of a stroke width measured in the photo, px of the photo.
        text_roi_margin: a detected text line's box is widened by this fraction of its height
            above and below before its ink is measured (the box is only a region of interest).
        text_min_ink_px: text lines whose ink is shorter than this in the photo are not
            measured from pixels (their box is used).
        text_max_box_ratio: a text line whose ink (as nominal height) is more than this many
            times its detected box's height has merged with a neighbour: its box is used.
        kanji_ink / latin_ink: :class:`InkModel` of a Japanese line (ink height : H) and of a
            romaji line (capital/ascender top to baseline : the capital height H/2).
        shield_roi_margin: a detected route shield's box is widened by this fraction of its
            size on each side before its rim is measured.
        shield_min_px: shields smaller than this in the photo are not measured from pixels.
        shield_max_box_ratio: a measured outline more than this many times larger (or smaller)
            than the detected box is not the shield: its box is used.
        shield_ink / shield_ink_h: :class:`InkModel` of a shield's measured outline width /
            height : its catalog width / height (``scatter_px`` / ``px``: the outline in photo px).
        column_box_width / column_box_length: a *detected* column's box is this many times its
            silhouette's width / its length (the box has a margin around a column a few px wide;
            its foot on the road is often missed), with the 1-σ log scatter
            ``column_box_width_sigma`` / ``column_box_length_sigma`` (median and robust σ of
            log(box / truth) of the shipped structure detector on the validation scenes,
            ``bench/bench_sizing.py --fit-detected``). Annotated columns are their silhouettes.
        side_ratio_sigma: 1-σ log error of a board quad's mean side ratio as its aspect
            (foreshortening and corner noise); it is combined with the homography's aspect
            (:func:`signscale.size.estimate._with_side_ratio`). Fitted as q90(|log error|) / 1.645
            over the shipped detector's quads of the validation scenes that pass the quad check
            (``bench/bench_sizing.py --fit-detected``).
        quad_check: check a *detected* board quad against the photo's colour edges
            (:func:`signscale.size.references.board_quad_check`); a quad off the board's edges
            gets ``failed:board_quad_off_edges`` instead of a size.
        quad_min_inside / quad_max_outside: an edge is off when less than ``quad_min_inside``
            of the strip just inside it is board-coloured, or more than ``quad_max_outside`` of
            the strip just outside it is board ground. Chosen on the shipped detector's quads of
            the validation scenes (seed 6001): 0.4 / 0.3 refuse 47 of the 76 quads off by more
            than 10 % of the board's side and 4 of the 105 within 5 % (0.3 / 0.5: 37 and 2).
        cut_margin: a quad edge that a legend part's box (arrow, route shield, text line) of
            confidence ≥ ``cut_min_confidence`` reaches within this many board heights of is
            cut by an occluder in front (:mod:`signscale.size.extent`; recorded in
            ``basis_detail.board_cut``); ``None`` turns the test off. On the validation scenes
            (seed 6001, the 197 sized detected signs, their sized quads) 0.01 and 0.5 flag 9
            signs: 7 of the 17 edges lying more than 8 % of the board inside the true board and
            1 of the 674 within 2 % of its edge (at confidence 0.25, the board stage's
            threshold, its false arrows on the board's rim flagged 7 more signs).
        cut_widen: without ``cut_censor``, a board with one dimension across cut edges keeps its
            size, and that dimension's interval reaches the largest board its quad may be the
            visible part of (``cut_max_hidden`` hidden; ``basis_detail.board_cut.interval_up_to_m``).
        cut_censor: treat the board dimension across a cut edge as a lower bound: the design
            match's size term and the snap to the standard sizes under the censored likelihood
            (:func:`signscale.size.failsafe.censored_nll`), the ratios to that dimension not
            scored, the pose from the visible part. Off by default: measured neutral
            (docs/benchmarks/sizing.md, **Boards cut by an occluder**). ``cut_max_hidden``: the most of the
            board an occluder may hide across a cut edge (the cut validation boards: up to
            46 %). ``cut_false_rate``: the weight of "the flagged edge is the board's own" in
            that likelihood (2 of the 9 flagged validation signs have no edge more than 1 % inside
            the true board).
        n_monte_carlo: draws of the corner/box/catalog Monte Carlo.
        reject_floor: smallest log-residual at which a reference is rejected (≈ 5 %).
        reject_nsigma: a reference is rejected when its residual from the consensus exceeds
            this many of its own σ (measurement ⊕ catalog tolerance), and ``reject_floor``.
        conflict_spread: robust relative spread (log) of the accepted references above which
            they are "conflicting" → fail-safe.
        design_tolerance: the reference-based board must lie within this relative distance
            (log, on both W and H) of a design record of its class; otherwise fail-safe.
        ambiguity_margin: design candidates whose score is within this of the best define
            the fail-safe's match spread (interval).
        colour_penalty: hypothesis-score penalty for a road class contradicting the board colour.
        record_prior: the prior over the design records in every score that weighs records
            against each other (the size class's evidence, the snap's size prior, the
            fail-safe's match; :func:`signscale.size.failsafe.record_prior_terms`):
            ``"structure_type"`` every structure type equally likely and its records equally
            likely within it, so a type is not made likelier by the number of variants the
            catalog lists of it; ``"record"`` every record equally likely.
        camera_height_sigma_m: 1-σ of the camera-height prior.
        clearance_prior_sigma_m: smallest 1-σ of a design record's clearance as the prior of a
            measured clearance (:func:`signscale.size.estimate._clearance`; the catalog's
            clearances of one structure type and road class spread by 0.1–0.3 m, and a real
            installation also differs from its drawing with the road's crossfall and profile).
        vehicle_pitch_deg / vehicle_pitch_sigma_deg / vehicle_roll_sigma_deg: the camera-pitch
            prior (mean and 1-σ, degrees, positive above the horizon) and the roll's 1-σ of a
            camera whose ``mount`` is ``vehicle`` (a dash camera looking down the road). Fitted
            on the validation scenes' dash cameras (seed 6001, ``bench/bench_sizing.py
            --fit-pitch``: mean and standard deviation of their pitch and roll).
        handheld_pitch_deg / handheld_pitch_sigma_deg / handheld_roll_sigma_deg: the same for
            ``mount == 'handheld'`` (phones aimed at the sign by hand; a broad prior), fitted on
            the validation scenes' phones.
        measured_pitch_sigma_deg: 1-σ of a camera's measured ``pitch_deg`` when the camera file
            gives none; its roll σ is the mount's (``handheld`` for an ``unknown`` mount).
        pitch_min_board_sigma_deg: floor of the board-tilt pitch estimate's 1-σ (its corner-noise
            Monte-Carlo spread) when it is combined with a pitch prior.
        pitch_board_max_z: a board tilt further than this many combined σ from the pitch prior
            (the mount's, with the horizon) is not used (``None``: always combined).
        horizon: with intrinsics and the photo, take the camera's pitch also from the horizon
            (the road's vanishing point, :mod:`signscale.geometry.horizon`; :func:`with_horizon`).
        horizon_max_z: a horizon further than this many combined σ from the mount's pitch prior
            is not used.
        max_view_angle_deg: boards seen more obliquely are ``failed:board_edge_on``.
        min_board_side_px: boards with a shorter side are ``failed:board_too_small``.
        calibration_ok / calibration_fallback: multipliers of the 1-σ log-uncertainty so that
            90 % intervals cover ~90 % of truth (fitted, see module doc).
        calibration_detected: ``calibration_ok`` for signs whose board was *detected* (fitted
            on the shipped detector's output; ``None``: use ``calibration_ok``).
        fallback_temperature: temperature T of the fail-safe's match spread: the design
            candidates within ``ambiguity_margin`` × T of the best score are weighted
            exp(−Δscore / 2T) (T = 1: the scores as likelihoods). A T above 1 says the scores
            are overconfident: more of the near records share the weight, and the interval widens
            where there are plausible alternatives, not where one record fits clearly.
        fallback_temperature_detected: ``fallback_temperature`` for signs whose board was
            *detected* (fitted on the shipped detector's output; ``None``: use
            ``fallback_temperature``).
        snap_temperature: temperature T of the structure's evidence in the snap of a sized
            board to its class's standard sizes (:func:`signscale.size.estimate._standard_size`):
            each size's prior weight is the sum over its design records of exp(−s / 2T), s the
            record's design-match score without its two size terms (the columns, arms, clearance
            and aspect seen in the photo). ``None``: every record weighs 1 (the sizes weighted by
            their number of records, the structure not used).
        snap_temperature_detected: ``snap_temperature`` for signs whose board was *detected*
            (fitted on the shipped detector's output; ``None``: use ``snap_temperature``).
        snap_correlated: the snap compares the standard sizes with the measurement under its
            full 2 × 2 covariance (the correlation of log W and log H from the Monte Carlo),
            so a size whose aspect the quad contradicts is far from it; ``False``: the per-axis
            σ alone (independent axes, as before).
        snap_tolerance: the relative accuracy the point estimate of a *detected* board is
            chosen for (the issue's 8 %): where the snap's posterior (or the fail-safe's
            candidate records) puts real weight on two neighbouring standard sizes, each axis
            takes the value most probably within this of the true size, at most this far from
            the most probable size, instead of that size itself
            (:func:`signscale.size.estimate._tolerance_point`;
            ``basis_detail.standard_size.between_sizes`` / ``basis_detail.between_sizes``).
            ``None``: the most probable size. Annotated boards always keep it: their snap's
            σ is the raw Monte Carlo's, about 16× what they are off (``calibration_ok``), so
            its weights between two sizes are not probabilities.
        snap_tolerance_gain: the least gain in that probability for which a board leaves its
            most probable size (below it, the standard size stays).
        aspect_core_sigma, aspect_outlier_sigma, aspect_outlier_rate: the quad's aspect in the
            snap of a detected board is right to ``aspect_core_sigma`` (log) or, with
            probability ``aspect_outlier_rate``, off by ``aspect_outlier_sigma``
            (:func:`signscale.size.estimate._aspect_mixture`); ``aspect_core_sigma=None``: one
            Gaussian with the plane's σ.
        calibration_source: where the calibration factors came from.
        seed: RNG seed of the Monte Carlo (the engine is deterministic).
    """

    corner_sigma_px: float = 1.75
    box_sigma_px: float = 1.0
    annotated_sigma_px: float = 0.3
    stroke_sigma_px: float = 0.35
    text_roi_margin: float = 0.35
    text_min_ink_px: float = 10.0
    text_max_box_ratio: float = 1.2
    # fitted by bench/bench_ink_fraction.py on the validation scenes (seed 6001, 200 scenes)
    kanji_ink: InkModel = InkModel(0.9989, 0.0386, 3.9, 0.0288)
    latin_ink: InkModel = InkModel(1.1414, 0.0181, 3.75, 0.0125)
    shield_roi_margin: float = 0.25
    shield_min_px: float = 10.0
    shield_max_box_ratio: float = 1.35
    shield_ink: InkModel = InkModel(1.009, 0.0195, 3.85, 0.0)
    shield_ink_h: InkModel = InkModel(1.0369, 0.0245, 0.0, 0.0156)
    # fitted by bench/bench_sizing.py --fit-detected on the validation scenes (seed 6001, 200 scenes);
    # the column box model refitted for the structure model structure-20261213T003444-d97dc4
    column_box_width: float = 1.612
    column_box_width_sigma: float = 0.297
    # the length refitted for its measurement along plumb lines (session 18; 0.979 / 0.049 before)
    column_box_length: float = 0.977
    column_box_length_sigma: float = 0.044
    side_ratio_sigma: float = 0.13
    quad_check: bool = True
    quad_min_inside: float = 0.4
    quad_max_outside: float = 0.3
    cut_margin: float | None = 0.01
    cut_censor: bool = False
    cut_widen: bool = True
    cut_min_confidence: float = 0.5
    cut_max_hidden: float = 0.5
    cut_false_rate: float = 0.2
    n_monte_carlo: int = 48
    reject_floor: float = 0.05
    reject_nsigma: float = 3.0
    conflict_spread: float = 0.08
    design_tolerance: float = 0.12
    ambiguity_margin: float = 2.0
    colour_penalty: float = 25.0
    record_prior: str = "structure_type"
    camera_height_sigma_m: float = 0.15
    clearance_prior_sigma_m: float = 0.25
    # fitted by bench/bench_sizing.py --fit-pitch on the validation scenes (seed 6001, 200 scenes)
    vehicle_pitch_deg: float = 2.25
    vehicle_pitch_sigma_deg: float = 2.30
    vehicle_roll_sigma_deg: float = 0.92
    handheld_pitch_deg: float = 10.61
    handheld_pitch_sigma_deg: float = 8.48
    handheld_roll_sigma_deg: float = 2.39
    measured_pitch_sigma_deg: float = 1.0
    pitch_min_board_sigma_deg: float = 0.5
    pitch_board_max_z: float | None = 3.0
    horizon: bool = True
    horizon_max_z: float = 3.0
    max_view_angle_deg: float = 80.0
    min_board_side_px: float = 4.0
    calibration_ok: float = 1.0
    calibration_fallback: float = 1.0
    calibration_detected: float | None = None
    fallback_temperature: float = 1.0
    fallback_temperature_detected: float | None = None
    snap_temperature: float | None = None
    snap_temperature_detected: float | None = None
    snap_correlated: bool = True
    # chosen on the validation scenes (seed 6001, 200 scenes; docs/benchmarks/sizing.md, Between two standard sizes)
    snap_tolerance: float | None = 0.08
    snap_tolerance_gain: float = 0.05
    # fitted by bench/bench_sizing.py --fit-detected on the validation scenes (seed 6001, 200 scenes;
    # 171 detected quads that pass the quad check): a zero-mean two-component Gaussian mixture of
    # log(engine aspect / true aspect), EM (bench/results/detected/fit_detected.json, "aspect_mixture")
    aspect_core_sigma: float | None = 0.045
    aspect_outlier_sigma: float = 0.348
    aspect_outlier_rate: float = 0.202
    calibration_source: str = "uncalibrated"
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.snap_tolerance is not None and not (isinstance(self.snap_tolerance, (int, float))
                                                    and 0.0 < self.snap_tolerance < 0.5):
            raise ValueError(f"SizingConfig.snap_tolerance must be None or within (0, 0.5), got {self.snap_tolerance!r}")
        if not (isinstance(self.snap_tolerance_gain, (int, float)) and 0.0 <= self.snap_tolerance_gain <= 1.0):
            raise ValueError(f"SizingConfig.snap_tolerance_gain must be within [0, 1], got {self.snap_tolerance_gain!r}")
        if self.record_prior not in RECORD_PRIORS:
            raise ValueError(f"SizingConfig.record_prior must be one of {RECORD_PRIORS}, got {self.record_prior!r}")
        for name in ("fallback_temperature", "fallback_temperature_detected", "snap_temperature",
                     "snap_temperature_detected"):
            t = getattr(self, name)
            if t is not None and not (isinstance(t, (int, float)) and math.isfinite(t) and t > 0):
                raise ValueError(f"SizingConfig.{name} must be a positive number, got {t!r}")

    @classmethod
    def default(cls) -> "SizingConfig":
        """Defaults plus the fitted calibration from ``data/sizing_calibration.json`` if present."""
        return load_calibration(cls())


def _optional_number(doc: dict, key: str, lo: float, hi: float, path: Path) -> float | None:
    """``doc[key]`` as a float within [lo, hi], or None when absent; a ValueError naming the
    file and the key otherwise."""
    v = doc.get(key)
    if v is None:
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: {key} must be a number, got {v!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{path}: {key} must be within [{lo:g}, {hi:g}], got {v}")
    return v


def load_calibration(cfg: SizingConfig, path: str | Path | None = None) -> SizingConfig:
    """Return ``cfg`` with the calibration factors of the JSON file (if it exists and is valid).

    File format::

        {"calibration_ok": 1.23, "calibration_fallback": 0.98, "calibration_detected": 1.1,
         "fitted_on": "...", "n_scenes": 300, "seed": 1001, "target_coverage": 0.9}
    """
    p = Path(path) if path is not None else calibration_path()
    if not p.is_file():
        return cfg
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        k_ok, k_fb = float(doc["calibration_ok"]), float(doc["calibration_fallback"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{p}: invalid sizing calibration file ({e})") from None
    for name, k in (("calibration_ok", k_ok), ("calibration_fallback", k_fb)):
        if not (math.isfinite(k) and 0.05 <= k <= 20):
            raise ValueError(f"{p}: {name} must be within [0.05, 20], got {k}")
    k_det = _optional_number(doc, "calibration_detected", 0.05, 20, p)
    t_det = _optional_number(doc, "fallback_temperature_detected", 0.1, 1000, p)
    snap_det = _optional_number(doc, "snap_temperature_detected", 0.1, 1000, p)
    return replace(cfg, calibration_ok=k_ok, calibration_fallback=k_fb, calibration_detected=k_det,
                   fallback_temperature_detected=t_det, snap_temperature_detected=snap_det,
                   calibration_source=f"{p.name}: {doc.get('fitted_on', 'fitted')}")
