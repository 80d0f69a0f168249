"""Inputs and outputs of the sizing engine (the dataclasses that cross package boundaries)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..catalogs.records import DesignRecord


@dataclass
class Observation:
    """One detected (or annotated) part of a sign.

    ``quad`` holds 4 corners TL, TR, BR, BL: image pixels for ``frame='image'``, normalised
    board coordinates (u, v) ∈ [0, 1]² for ``frame='board'`` (relative to the sign's board quad).
    Detectors that give only a box give its 4 corners.
    """

    part: str
    quad: np.ndarray
    frame: str = "image"
    confidence: float = 1.0
    source: str = "detected"  # detected | annotated
    part_id: str = ""
    attributes: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.quad = np.asarray(self.quad, dtype=float).reshape(4, 2)


@dataclass
class SignObservation:
    """Everything seen of one sign: its board quad (image px) and its other parts."""

    sign_id: str
    board: Observation
    parts: list[Observation]
    image_width: int
    image_height: int


@dataclass(frozen=True)
class Interval:
    """An estimate with its 90 % interval, metres unless stated."""

    value: float
    lo: float
    hi: float

    def scaled(self, k: float) -> "Interval":
        return Interval(self.value * k, self.lo * k, self.hi * k)


@dataclass
class PartEstimate:
    part_id: str
    part: str
    source: str  # detected | design | annotated
    confidence: float | None
    quad: np.ndarray | None  # image px, None for inferred parts
    dims: dict[str, Interval]  # keys among width, height, diameter, length


@dataclass
class SignEstimate:
    """The sizing engine's answer for one sign (see README "Sizing")."""

    sign_id: str
    status: str  # ok | fallback | failed
    basis: str  # e.g. parts:arrow+route_shield, design:<id>, failed:<reason>
    board_width: Interval | None = None
    board_height: Interval | None = None
    road_class: str | None = None
    size_class: str | None = None
    char_height_mm: float | None = None
    structure_type: str | None = None
    design: DesignRecord | None = None
    column_diameter: Interval | None = None
    column_height: Interval | None = None
    arm_diameter: Interval | None = None
    arm_length: Interval | None = None
    distance: Interval | None = None
    clearance: Interval | None = None
    confidence: float | None = None
    parts: list[PartEstimate] = field(default_factory=list)
    basis_detail: dict[str, Any] = field(default_factory=dict)
    rvec: np.ndarray | None = None  # board → camera rotation (Rodrigues), when intrinsics known
    tvec: np.ndarray | None = None  # board centre in camera frame, metres

    @property
    def design_id(self) -> str | None:
        return self.design.design_id if self.design else None
