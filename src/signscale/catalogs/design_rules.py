"""Rules that generate the design catalog (paper §3.2): support-structure records.

No official table maps a guide sign to its column / arm sizes (standards.md §6.3, "Not
found"), so the records are built from a fixed list of record specifications
(:data:`RECORD_SPECS`) and the proportional rules below. ``catalogs/make_design_catalog.py``
calls :func:`generate_design_rows` and writes ``catalogs/design_catalog.csv``; each row's
``source`` names the rule set version and the board template it came from.

Board (all sizes rounded to 50 mm)::

    board_width  = template_w x H x widen      widen: place-name widening, 1.0-1.5 (Hannan
    board_height = template_h x H              ordinance: boards may be widened, up to 3x)

    template            w/H     h/H     anchor                                   status
    guide-1line         8       5       one-line roadside guide board            [P]
    guide-2line         10      7       two-line 105-type board                  [P]
    108no2              28/3    22/3    2.8 x 2.2 m at H300 (108の2, MLIT hqa04)  [C]
    108                 28/3    8       2.8 x 2.4 m at H300 (108, MLIT hqa07)     [C]
    exp-entrance        2.4     2.4     1.2 x 1.2 m at H500 (入口の方向)          [C secondary]
    exp-direction       4       2.4     2.0 x 1.2 m at H500 (方面及び方向)        [C secondary]
    exp-direction-tall  4       3       2.0 x 1.5 m at H500                       [C secondary]
    exp-exit-advance    9       3       4.5 x 1.5 m at H500 (出口の予告)          [C secondary]
    exp-exit            6.8     5.4     3.4 x 2.7 m at H500 (出口)                [C secondary]
    exp-gantry          16      5.6     8.0 x 2.8 m at H500 (gantry prop)         [P]

Board thickness: 2 mm aluminium plate (MLIT hqa07) for boards up to 6 m², 3 mm above [P].

Support rules (A = board area in m², w/h = board width/height in mm, n = column count)::

    quantity            roadside               cantilever_l / _f          gantry
    column_diameter     STK >= 60 (A/n)^(1/3)  STK >= 125 A^(1/3)         STK >= 150 (A/2)^(1/3)
    column_length       clearance + h + 100    clearance + h + 300 (L)    clearance + h + 250
                                               clearance + h + 200 (F)
    column_spacing      0.6 w (2 posts)        -                          span
    arm_diameter        -                      STK <= 0.7 column          STK <= 0.8 column
    arm_length          -                      edge + w + 200             span (beam length)
    arm_spacing         -                      0.6 h (F only)             0.5 h
    edge_to_column      w/2 (1 post),          column/2 + 500 (general)   (span - w)/2
                        (w - spacing)/2        column/2 + 1000 (expr.)    (board centred)
    clearance           1800 or 2500           5000 or 4700               5000 or 4700
    span                -                      -                          3500 x (lanes + 1)

"STK >= x" is the smallest standard STK pipe diameter (:data:`STK_DIAMETERS_MM`) not below x,
"STK <= x" the largest not above x; lengths are rounded up to 50 mm except where a rule
gives an exact sum. The diameter rule follows bending strength: the wind moment on a column
grows with board area and the section modulus of a pipe with its diameter cubed.

Ratio relationships these rules guarantee (tested; the sizing fail-safe relies on them):

* within a structure type and column count, ``column_diameter_mm`` is non-decreasing in
  board area (a step function of A);
* ``column_length_mm - clearance_mm - board_height_mm`` is a constant per structure type
  (100 / 300 / 200 / 250 mm), so column length grows 1:1 with board height;
* ``arm_spacing_mm / board_height_mm`` ≈ 0.6 (F) and 0.5 (gantry), within rounding;
* ``column_spacing_mm / board_width_mm`` ≈ 0.6 for two-post roadside structures;
* ``arm_length_mm - edge_to_column_mm - board_width_mm`` ∈ [200, 250) mm for cantilevers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

RULES_VERSION = "design-rules-v1"

#: Standard STK (JIS G 3444) outer diameters, mm. 60.5–216.3 from a maker's table,
#: 267.4–406.4 general knowledge (standards.md §6.3).
STK_DIAMETERS_MM: tuple[float, ...] = (60.5, 76.3, 89.1, 101.6, 114.3, 139.8, 165.2, 190.7,
                                       216.3, 267.4, 318.5, 355.6, 406.4)

#: template → (w/H, h/H, anchor text)
BOARD_TEMPLATES: dict[str, tuple[float, float, str]] = {
    "guide-1line": (8.0, 5.0, "one-line roadside guide board [P]"),
    "guide-2line": (10.0, 7.0, "two-line 105-type board [P]"),
    "108no2": (28 / 3, 22 / 3, "2.8x2.2 m at H300, 108の2 (MLIT hqa04) [C]"),
    "108": (28 / 3, 8.0, "2.8x2.4 m at H300, 108 (MLIT hqa07) [C]"),
    "exp-entrance": (2.4, 2.4, "1.2x1.2 m at H500, 入口の方向 [C secondary]"),
    "exp-direction": (4.0, 2.4, "2.0x1.2 m at H500, 方面及び方向 [C secondary]"),
    "exp-direction-tall": (4.0, 3.0, "2.0x1.5 m at H500, 方面及び方向 [C secondary]"),
    "exp-exit-advance": (9.0, 3.0, "4.5x1.5 m at H500, 出口の予告 [C secondary]"),
    "exp-exit": (6.8, 5.4, "3.4x2.7 m at H500, 出口 [C secondary]"),
    "exp-gantry": (16.0, 5.6, "8.0x2.8 m at H500, gantry board [P]"),
}

#: structure type → diameter coefficient c in  d >= c * (A / n)^(1/3)  (A in m², d in mm)
DIAMETER_COEFF: dict[str, float] = {"roadside": 60.0, "cantilever_l": 125.0, "cantilever_f": 125.0,
                                    "gantry": 150.0}
#: structure type → column top margin above the board top edge, mm
TOP_MARGIN_MM: dict[str, float] = {"roadside": 100.0, "cantilever_l": 300.0, "cantilever_f": 200.0,
                                   "gantry": 250.0}
#: structure type → arm diameter / column diameter upper bound
ARM_RATIO: dict[str, float] = {"cantilever_l": 0.7, "cantilever_f": 0.7, "gantry": 0.8}
#: structure type → arm spacing / board height
ARM_SPACING_RATIO: dict[str, float] = {"cantilever_f": 0.6, "gantry": 0.5}
POST_SPACING_RATIO = 0.6       # two-post roadside: post centre distance / board width
ARM_OVERHANG_MM = 200.0        # arm beyond the far board edge
EDGE_OFFSET_MM = {"general": 500.0, "expressway": 1000.0}  # column face → near board edge
LANE_SPAN_MM = 3500.0          # gantry span per lane; one extra for shoulders / offsets
THIN_BOARD_MAX_M2 = 6.0


@dataclass(frozen=True)
class RecordSpec:
    """One design record to generate: what the rules cannot derive."""

    structure_type: str
    road_class: str
    char_height_mm: int
    template: str
    widen: float = 1.0
    clearance_mm: float | None = None  # None: the standard (1800 roadside, 5000 overhead)
    columns: int = 1                   # roadside: 1 or 2 posts (other types fixed)
    lanes: int | None = None           # gantry only


def _g(h, t, widen=1.0, cl=None, columns=1, lanes=None, st="roadside"):
    return RecordSpec(st, "general", h, t, widen, cl, columns, lanes)


def _e(h, t, widen=1.0, cl=None, columns=1, lanes=None, st="roadside"):
    return RecordSpec(st, "expressway", h, t, widen, cl, columns, lanes)


_R, _L, _F, _G = "roadside", "cantilever_l", "cantilever_f", "gantry"

#: The record list. Order is the catalog order; ids are numbered per structure type.
RECORD_SPECS: tuple[RecordSpec, ...] = (
    # roadside, one post
    _g(100, "guide-1line"), _g(100, "guide-1line", 1.25, 2500), _g(100, "guide-2line"),
    _g(150, "guide-1line"), _g(150, "guide-2line", cl=2500), _g(200, "guide-1line"),
    _e(500, "exp-entrance"), _e(300, "exp-direction"),
    # roadside, two posts
    _g(150, "guide-2line", 1.25, columns=2), _g(200, "guide-2line", columns=2),
    _g(200, "108no2", cl=2500, columns=2), _g(300, "108no2", columns=2), _g(300, "108", cl=2500, columns=2),
    _e(500, "exp-direction", columns=2), _e(500, "exp-direction-tall", cl=2500, columns=2),
    _e(400, "exp-direction", columns=2),
    # cantilever L (one arm)
    _g(200, "guide-2line", st=_L), _g(200, "108no2", st=_L), _g(300, "guide-2line", st=_L),
    _g(300, "108no2", st=_L), _g(300, "108no2", cl=4700, st=_L), _g(300, "108", st=_L),
    _e(500, "exp-direction-tall", st=_L), _e(400, "exp-exit-advance", st=_L), _e(500, "exp-exit-advance", st=_L),
    # cantilever F (two arms)
    _g(200, "108", st=_F), _g(300, "108no2", st=_F), _g(300, "108", st=_F), _g(300, "108", cl=4700, st=_F),
    _g(300, "108no2", 1.25, st=_F), _g(300, "108", 1.25, st=_F), _g(300, "108", 1.5, st=_F),
    _e(400, "exp-exit", st=_F), _e(500, "exp-exit", st=_F), _e(500, "exp-exit", cl=4700, st=_F),
    _e(500, "exp-exit-advance", st=_F), _e(500, "exp-exit", 1.25, st=_F),
    # gantry (two legs, two beams)
    _g(200, "108", lanes=2, st=_G), _g(300, "108no2", lanes=2, st=_G), _g(300, "108", lanes=2, st=_G),
    _g(300, "108", 1.25, lanes=3, st=_G), _g(300, "108", 1.5, lanes=3, st=_G),
    _g(300, "108", 1.5, cl=4700, lanes=4, st=_G),
    _e(300, "exp-exit-advance", lanes=2, st=_G), _e(500, "exp-exit-advance", lanes=2, st=_G),
    _e(500, "exp-exit", lanes=3, st=_G), _e(500, "exp-exit", 1.5, lanes=3, st=_G),
    _e(400, "exp-gantry", lanes=3, st=_G), _e(500, "exp-gantry", lanes=3, st=_G),
    _e(500, "exp-gantry", cl=4700, lanes=4, st=_G), _e(500, "exp-gantry", 1.25, lanes=4, st=_G),
    _e(500, "exp-gantry", 1.25, lanes=6, st=_G),
)


def round50(x: float) -> float:
    """Nearest multiple of 50 mm (halves round up)."""
    return 50.0 * math.floor(x / 50.0 + 0.5)


def ceil50(x: float) -> float:
    return 50.0 * math.ceil(x / 50.0 - 1e-9)


def stk_at_least(d_mm: float) -> float:
    """Smallest standard STK diameter >= ``d_mm`` (the largest one if none is)."""
    for d in STK_DIAMETERS_MM:
        if d >= d_mm:
            return d
    return STK_DIAMETERS_MM[-1]


def stk_at_most(d_mm: float) -> float:
    """Largest standard STK diameter <= ``d_mm`` (the smallest one if none is)."""
    best = STK_DIAMETERS_MM[0]
    for d in STK_DIAMETERS_MM:
        if d <= d_mm:
            best = d
    return best


def board_size(spec: RecordSpec) -> tuple[float, float]:
    """(width, height) in mm of the board of ``spec``."""
    tw, th, _ = BOARD_TEMPLATES[spec.template]
    return round50(tw * spec.char_height_mm * spec.widen), round50(th * spec.char_height_mm)


def column_diameter(structure_type: str, board_area_m2: float, column_count: int) -> float:
    """Column outer diameter (STK) for a board area carried by ``column_count`` columns."""
    need = DIAMETER_COEFF[structure_type] * (board_area_m2 / column_count) ** (1 / 3)
    return stk_at_least(need)


def make_record(spec: RecordSpec, design_id: str) -> dict[str, Any]:
    """One design-catalog row (schema ``design_catalog``) from ``spec`` by the module's rules."""
    st, road = spec.structure_type, spec.road_class
    w, h = board_size(spec)
    area = w * h / 1e6
    overhead = st != "roadside"
    clearance = spec.clearance_mm if spec.clearance_mm is not None else (5000.0 if overhead else 1800.0)
    n_col = spec.columns if st == "roadside" else (2 if st == "gantry" else 1)
    n_arm = {"roadside": 0, "cantilever_l": 1, "cantilever_f": 2, "gantry": 2}[st]
    col_d = column_diameter(st, area, n_col)
    col_len = clearance + h + TOP_MARGIN_MM[st]
    col_sp = arm_d = arm_len = arm_sp = None
    span = None
    if st == "roadside":
        if n_col == 2:
            col_sp = round50(POST_SPACING_RATIO * w)
            edge = (w - col_sp) / 2
        else:
            edge = w / 2
    elif st == "gantry":
        span = LANE_SPAN_MM * ((spec.lanes or 2) + 1)
        col_sp = arm_len = span
        edge = (span - w) / 2
    else:
        edge = ceil50(col_d / 2 + EDGE_OFFSET_MM[road])
        arm_len = ceil50(edge + w + ARM_OVERHANG_MM)
    if n_arm:
        arm_d = stk_at_most(ARM_RATIO[st] * col_d)
    if st in ARM_SPACING_RATIO:
        arm_sp = round50(ARM_SPACING_RATIO[st] * h)
    thickness = 2.0 if area <= THIN_BOARD_MAX_M2 else 3.0
    tw, th, anchor = BOARD_TEMPLATES[spec.template]
    source = (f"{RULES_VERSION} (signscale.catalogs.design_rules): board template {spec.template} "
              f"({tw:.4g}H x {th:.4g}H; {anchor}) at H{spec.char_height_mm} x widen {spec.widen:g}; "
              f"column STK >= {DIAMETER_COEFF[st]:g}*(A/{n_col})^(1/3); "
              f"column length = clearance + h + {TOP_MARGIN_MM[st]:g}"
              + (f"; span {span:g} = {LANE_SPAN_MM:g}x({spec.lanes}+1) lanes" if span else "")
              + "; not an official drawing")
    return {
        "design_id": design_id,
        "structure_type": st,
        "road_class": road,
        "board_width_mm": w,
        "board_height_mm": h,
        "board_thickness_mm": thickness,
        "column_count": n_col,
        "column_diameter_mm": col_d,
        "column_length_mm": col_len,
        "column_spacing_mm": col_sp,
        "arm_count": n_arm,
        "arm_diameter_mm": arm_d,
        "arm_length_mm": arm_len,
        "arm_spacing_mm": arm_sp,
        "edge_to_column_mm": edge,
        "clearance_mm": clearance,
        "char_height_mm": float(spec.char_height_mm),
        "source": source,
    }


def generate_design_rows(specs: tuple[RecordSpec, ...] = RECORD_SPECS) -> list[dict[str, Any]]:
    """All design-catalog rows, ids ``<structure_type>-<gen|exp>-NN`` numbered per type and road.

    Returns:
        A list of dicts with the columns of :data:`signscale.schema.DESIGN_CATALOG` (mm).
    """
    counters: dict[tuple[str, str], int] = {}
    out = []
    for spec in specs:
        key = (spec.structure_type, spec.road_class)
        counters[key] = counters.get(key, 0) + 1
        did = f"{spec.structure_type}-{spec.road_class[:3]}-{counters[key]:02d}"
        out.append(make_record(spec, did))
    return out
