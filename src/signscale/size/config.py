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


def calibration_path() -> Path:
    from .. import workspace
    return workspace.data_dir() / "sizing_calibration.json"


@dataclass(frozen=True)
class SizingConfig:
    """Settings of :func:`signscale.size.estimate_sign`.

    Attributes:
        corner_sigma_px: 1-σ pixel noise of the board corners (detector keypoints or a careful
            annotation), used for the Monte-Carlo intervals and the aspect uncertainty.
        box_sigma_px: 1-σ pixel noise of each edge of a *detected* reference box.
        annotated_sigma_px: 1-σ pixel noise of annotated corners and box edges (a careful
            annotation, or synthetic truth), used instead of ``corner_sigma_px`` /
            ``box_sigma_px`` for observations with ``source == 'annotated'``.
        stroke_sigma_px: 1-σ error of a stroke width measured in the photo, px of the photo.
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
        camera_height_sigma_m: 1-σ of the camera-height prior.
        max_view_angle_deg: boards seen more obliquely are ``failed:board_edge_on``.
        min_board_side_px: boards with a shorter side are ``failed:board_too_small``.
        calibration_ok / calibration_fallback: multipliers of the 1-σ log-uncertainty so that
            90 % intervals cover ~90 % of truth (fitted, see module doc).
        calibration_detected: ``calibration_ok`` for signs whose board was *detected* (fitted
            on the shipped detector's output; ``None``: use ``calibration_ok``).
        calibration_source: where the calibration factors came from.
        seed: RNG seed of the Monte Carlo (the engine is deterministic).
    """

    corner_sigma_px: float = 1.0
    box_sigma_px: float = 1.0
    annotated_sigma_px: float = 0.3
    stroke_sigma_px: float = 0.35
    n_monte_carlo: int = 48
    reject_floor: float = 0.05
    reject_nsigma: float = 3.0
    conflict_spread: float = 0.08
    design_tolerance: float = 0.12
    ambiguity_margin: float = 2.0
    colour_penalty: float = 25.0
    camera_height_sigma_m: float = 0.15
    max_view_angle_deg: float = 80.0
    min_board_side_px: float = 4.0
    calibration_ok: float = 1.0
    calibration_fallback: float = 1.0
    calibration_detected: float | None = None
    calibration_source: str = "uncalibrated"
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def default(cls) -> "SizingConfig":
        """Defaults plus the fitted calibration from ``data/sizing_calibration.json`` if present."""
        return load_calibration(cls())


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
    k_det = doc.get("calibration_detected")
    if k_det is not None:
        try:
            k_det = float(k_det)
        except (TypeError, ValueError):
            raise ValueError(f"{p}: calibration_detected must be a number, got {k_det!r}") from None
        if not (math.isfinite(k_det) and 0.05 <= k_det <= 20):
            raise ValueError(f"{p}: calibration_detected must be within [0.05, 20], got {k_det}")
    return replace(cfg, calibration_ok=k_ok, calibration_fallback=k_fb, calibration_detected=k_det,
                   calibration_source=f"{p.name}: {doc.get('fitted_on', 'fitted')}")
