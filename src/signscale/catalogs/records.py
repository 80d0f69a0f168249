"""Dataclasses for catalog rows that cross package boundaries."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any


def _opt(v: Any) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


@dataclass(frozen=True)
class DesignRecord:
    """One structure record of the design catalog (paper §3.2, Fig. 3). Millimetres.

    Geometry conventions (also used by :mod:`signscale.assemble`):

    * ``roadside``: 1 or 2 columns standing at the road edge; the board is fixed to the
      column(s) face; ``column_spacing_mm`` is the post centre distance; no arms.
    * ``cantilever_l``: one column, one horizontal arm at the top over the carriageway, the
      board hung on the arm; ``edge_to_column_mm`` = column centre → nearest board edge.
    * ``cantilever_f``: as L with two arms, ``arm_spacing_mm`` apart vertically, the board
      fixed between them.
    * ``gantry``: two legs ``column_spacing_mm`` apart and two beams (``arm_*``, length = span)
      ``arm_spacing_mm`` apart; the board is fixed on the beams.
    """

    design_id: str
    structure_type: str
    road_class: str
    board_width_mm: float
    board_height_mm: float
    board_thickness_mm: float
    column_count: int
    column_diameter_mm: float
    column_length_mm: float
    column_spacing_mm: float | None
    arm_count: int
    arm_diameter_mm: float | None
    arm_length_mm: float | None
    arm_spacing_mm: float | None
    edge_to_column_mm: float
    clearance_mm: float
    char_height_mm: float
    source: str

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> "DesignRecord":
        kw = {}
        for f in fields(cls):
            v = row.get(f.name)
            if f.name in ("design_id", "structure_type", "road_class", "source"):
                kw[f.name] = str(v)
            elif f.name in ("column_count", "arm_count"):
                kw[f.name] = int(v)
            elif f.name in ("column_spacing_mm", "arm_diameter_mm", "arm_length_mm", "arm_spacing_mm"):
                kw[f.name] = _opt(v)
            else:
                kw[f.name] = float(v)
        return cls(**kw)

    def to_row(self) -> dict[str, Any]:
        return asdict(self)

    # convenience views in metres
    @property
    def board_width_m(self) -> float: return self.board_width_mm / 1000
    @property
    def board_height_m(self) -> float: return self.board_height_mm / 1000
    @property
    def column_diameter_m(self) -> float: return self.column_diameter_mm / 1000
    @property
    def column_length_m(self) -> float: return self.column_length_mm / 1000
    @property
    def clearance_m(self) -> float: return self.clearance_mm / 1000


@dataclass(frozen=True)
class PartsCatalogRow:
    """One row of the parts catalog: a standard dimension of a reference part."""

    id: str
    road_class: str
    part: str
    dimension: str
    value_mm: float
    tolerance_mm: float
    size_class: str
    char_height_mm: float
    source: str
    confirmed: bool
    notes: str | None = None

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> "PartsCatalogRow":
        return cls(**{f.name: row.get(f.name) for f in fields(cls)})
