"""The parameters of one sign's 3D asset: :class:`StructureSpec` and its three constructors.

A :class:`StructureSpec` holds every number the assembly needs (metres) plus, per
dimension, where the number came from (:class:`DimInfo`: ``detected`` / ``design`` /
``annotated`` and the 90 % interval when one is known). It is built from

* the sizing engine's answer (:func:`spec_from_estimate`),
* a design-catalog record alone (:func:`spec_from_design`), or
* the rows of ``signs.parquet`` / ``parts.parquet`` (:func:`spec_from_rows`) — the
  editable source of a run's assets.

Precedence, the same in :func:`spec_from_estimate` and :func:`spec_from_rows` so that a
rebuild from unedited tables reproduces the bulk build's asset:

1. the sign-level value (``SignEstimate.column_height`` / ``signs.column_height_m`` ...),
2. the part-level value (a ``PartEstimate`` / ``parts`` row of that part),
3. the matched design record, *adapted* to the estimated board by the design rules of
   :mod:`signscale.catalogs.design_rules` (see :func:`_design_layout`).

Layout values the tables do not carry (column count and spacing, arm count and spacing,
board-edge-to-column distance, board thickness) come from the design record; a
``signs.parquet`` row may override them with the optional extra columns listed in
:data:`ROW_OVERRIDES`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from typing import Any, Iterable, Mapping

from ..catalogs.records import DesignRecord
from ..vocab import PART_SOURCES, ROAD_CLASSES, STRUCTURE_TYPES

#: Arm count implied by each structure type (the design-catalog conventions).
ARM_COUNT: dict[str, tuple[int, ...]] = {"roadside": (0,), "cantilever_l": (1,), "cantilever_f": (2,),
                                         "gantry": (1, 2)}
#: Column count allowed for each structure type.
COLUMN_COUNT: dict[str, tuple[int, ...]] = {"roadside": (1, 2), "cantilever_l": (1,), "cantilever_f": (1,),
                                            "gantry": (2,)}

#: Optional extra columns of a ``signs.parquet`` row that :func:`spec_from_rows` honours
#: (metres / counts); they override the design record's layout values.
ROW_OVERRIDES: dict[str, str] = {
    "board_thickness_m": "board_thickness",
    "column_count": "column_count",
    "column_spacing_m": "column_spacing",
    "arm_count": "arm_count",
    "arm_spacing_m": "arm_spacing",
    "edge_to_column_m": "edge_to_column",
}

#: The float dimensions of a spec (metres), in the order they appear in extras.
DIMENSIONS: tuple[str, ...] = (
    "board_width", "board_height", "board_thickness",
    "column_diameter", "column_height", "column_spacing",
    "arm_diameter", "arm_length", "arm_spacing",
    "edge_to_column", "clearance",
)

#: Which part each dimension belongs to (for the per-part provenance in node extras).
DIMENSION_PART: dict[str, str] = {
    "board_width": "board", "board_height": "board", "board_thickness": "board",
    "column_diameter": "column", "column_height": "column", "column_spacing": "column",
    "arm_diameter": "arm", "arm_length": "arm", "arm_spacing": "arm",
    "edge_to_column": "board", "clearance": "board",
}

_VALUE_TOL = 1e-6  # m; two values closer than this are "the same number"


class SpecError(ValueError):
    """A sign cannot be assembled: names the sign, the dimension and the problem."""


@dataclass(frozen=True)
class DimInfo:
    """Provenance of one dimension.

    Attributes:
        source: ``detected`` (measured on the photo), ``design`` (from the design record or
            derived from it by a design rule) or ``annotated`` (given by a person: an
            annotation, or an edit of the run's tables).
        lo, hi: the 90 % interval in metres, when known (else ``None``).
        note: how a derived value was obtained (e.g. ``"design rule: top margin kept"``).
    """

    source: str
    lo: float | None = None
    hi: float | None = None
    note: str | None = None

    def __post_init__(self) -> None:
        if self.source not in PART_SOURCES:
            raise SpecError(f"unknown dimension source {self.source!r}; expected one of {PART_SOURCES}")

    def interval(self) -> list[float] | None:
        if self.lo is None or self.hi is None:
            return None
        return [float(self.lo), float(self.hi)]


@dataclass(frozen=True)
class StructureSpec:
    """Everything needed to assemble one sign's asset. Metres; counts are integers.

    Geometry (see :mod:`signscale.assemble.layout` for the placement rules): the origin is
    the foot of column 0 on the road surface, +Y up, the board front faces +Z, X runs
    along the board width (to a viewer facing the board front, +X is to the right; arms
    and gantry beams reach from column 0 towards +X, over the carriageway of left-hand
    traffic).

    Attributes:
        sign_id: stable sign id (root node name of the GLB).
        structure_type: one of :data:`signscale.vocab.STRUCTURE_TYPES`.
        road_class: ``general`` (blue board) or ``expressway`` (green board).
        board_width, board_height, board_thickness: the board plate.
        column_count: 1 or 2 (gantry: 2 legs).
        column_diameter, column_height: outer diameter, height above the road.
        column_spacing: centre distance of the two columns / legs (``None`` for one).
        arm_count: 0 (roadside), 1 (L), 2 (F, gantry beams; a gantry may have 1).
        arm_diameter, arm_length: arm outer diameter; column-0 centre to arm tip (gantry:
            beam length). ``None`` when ``arm_count == 0``.
        arm_spacing: vertical centre distance of two arms / beams (``None`` for < 2).
        edge_to_column: horizontal distance column-0 centre → nearest board edge (roadside:
            to the board's left edge, which lies left of the column).
        clearance: board bottom edge above the road.
        basis: the sign's basis string (``parts:...``, ``design:<id>`` ...).
        basis_detail: the sign's basis detail (JSON-able dict).
        design_id: the design record used for the layout, if any.
        status: the sign's status (``ok`` / ``fallback``).
        provenance: dimension name (of :data:`DIMENSIONS`) → :class:`DimInfo`.
        lat, lon, heading_deg: the sign's geo-placement (``None`` when unknown).
    """

    sign_id: str
    structure_type: str
    road_class: str
    board_width: float
    board_height: float
    board_thickness: float
    column_count: int
    column_diameter: float
    column_height: float
    column_spacing: float | None
    arm_count: int
    arm_diameter: float | None
    arm_length: float | None
    arm_spacing: float | None
    edge_to_column: float
    clearance: float
    basis: str = ""
    basis_detail: dict[str, Any] = field(default_factory=dict)
    design_id: str | None = None
    status: str = "ok"
    provenance: dict[str, DimInfo] = field(default_factory=dict)
    lat: float | None = None
    lon: float | None = None
    heading_deg: float | None = None

    def __post_init__(self) -> None:
        who = f"sign {self.sign_id!r}"
        if not isinstance(self.sign_id, str) or not self.sign_id:
            raise SpecError(f"sign id must be a non-empty string, got {self.sign_id!r}")
        if self.structure_type not in STRUCTURE_TYPES:
            raise SpecError(f"{who}: structure_type {self.structure_type!r} is not one of {STRUCTURE_TYPES}")
        if self.road_class not in ROAD_CLASSES:
            raise SpecError(f"{who}: road_class {self.road_class!r} is not one of {ROAD_CLASSES}")
        for name in ("column_count", "arm_count"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise SpecError(f"{who}: {name} must be an integer, got {v!r}")
        if self.column_count not in COLUMN_COUNT[self.structure_type]:
            raise SpecError(f"{who}: a {self.structure_type} structure has {COLUMN_COUNT[self.structure_type]} "
                            f"column(s), got column_count={self.column_count}")
        if self.arm_count not in ARM_COUNT[self.structure_type]:
            raise SpecError(f"{who}: a {self.structure_type} structure has {ARM_COUNT[self.structure_type]} "
                            f"arm(s), got arm_count={self.arm_count}")
        required = ["board_width", "board_height", "board_thickness", "column_diameter", "column_height"]
        if self.column_count == 2:
            required.append("column_spacing")
        if self.arm_count:
            required += ["arm_diameter", "arm_length"]
        if self.arm_count == 2:
            required.append("arm_spacing")
        for name in required:
            v = getattr(self, name)
            if v is None:
                raise SpecError(f"{who}: {name} is required for a {self.structure_type} "
                                f"with {self.column_count} column(s) and {self.arm_count} arm(s)")
            if not _finite(v) or v <= 0:
                raise SpecError(f"{who}: {name} must be a positive finite length in metres, got {v!r}")
        if not _finite(self.clearance) or self.clearance < 0:
            raise SpecError(f"{who}: clearance must be a finite length >= 0 m, got {self.clearance!r}")
        if not _finite(self.edge_to_column):
            raise SpecError(f"{who}: edge_to_column must be a finite length in metres, got {self.edge_to_column!r}")
        for name in DIMENSIONS:
            v = getattr(self, name)
            if v is not None and _finite(v) and v > 100.0:
                raise SpecError(f"{who}: {name} = {v:g} m is implausible (> 100 m); metres expected, not mm")
        self._check_fit(who)
        for k, info in self.provenance.items():
            if k not in DIMENSIONS:
                raise SpecError(f"{who}: provenance for unknown dimension {k!r}")
            if not isinstance(info, DimInfo):
                raise SpecError(f"{who}: provenance[{k!r}] must be a DimInfo, got {type(info).__name__}")
        for name in ("lat", "lon", "heading_deg"):
            v = getattr(self, name)
            if v is not None and not _finite(v):
                raise SpecError(f"{who}: {name} must be finite or None, got {v!r}")

    def _check_fit(self, who: str) -> None:
        """Refuse layouts whose parts cannot meet (board off the arm, board through a leg)."""
        w, e = self.board_width, self.edge_to_column
        if self.structure_type in ("cantilever_l", "cantilever_f"):
            if e < self.column_diameter / 2:
                raise SpecError(f"{who}: edge_to_column {e:.3f} m puts the board inside the column "
                                f"(radius {self.column_diameter / 2:.3f} m)")
            if self.arm_length + 1e-9 < e + w:
                raise SpecError(f"{who}: arm_length {self.arm_length:.3f} m does not reach the board's far edge "
                                f"at {e + w:.3f} m from the column")
        if self.structure_type == "gantry":
            inner = self.column_spacing - self.column_diameter / 2
            if e < self.column_diameter / 2 or e + w > inner + 1e-9:
                raise SpecError(f"{who}: the board ({e:.3f}–{e + w:.3f} m from leg 0) does not fit between the legs "
                                f"({self.column_diameter / 2:.3f}–{inner:.3f} m)")
            if self.arm_length + 1e-9 < self.column_spacing:
                raise SpecError(f"{who}: beam length {self.arm_length:.3f} m is shorter than the leg spacing "
                                f"{self.column_spacing:.3f} m")
        if self.structure_type == "roadside":
            if e < 0 or e > w:
                raise SpecError(f"{who}: edge_to_column {e:.3f} m is outside [0, board width {w:.3f} m]: "
                                f"a roadside board must cover its column")
            if self.column_count == 2 and self.column_spacing > w - e + 1e-9:
                raise SpecError(f"{who}: column 1 at {self.column_spacing:.3f} m lies beyond the board's right edge "
                                f"at {w - e:.3f} m")
        if self.arm_count == 2 and self.arm_spacing >= self.column_height:
            raise SpecError(f"{who}: arm_spacing {self.arm_spacing:.3f} m is not below the column height "
                            f"{self.column_height:.3f} m")

    # ------------------------------------------------------------------ views
    def dims(self) -> dict[str, float | None]:
        """Dimension name → value in metres (``None`` where not applicable)."""
        return {k: getattr(self, k) for k in DIMENSIONS}

    def info(self, dim: str) -> DimInfo:
        """Provenance of ``dim``; ``design`` when none was recorded."""
        return self.provenance.get(dim) or DimInfo("design")

    def part_source(self, part: str) -> str:
        """The source of a part: ``detected`` / ``annotated`` if any of its own sizes is, else ``design``."""
        own = {"board": ("board_width", "board_height"), "column": ("column_diameter", "column_height"),
               "arm": ("arm_diameter", "arm_length")}.get(part, ())
        sources = {self.info(d).source for d in own}
        for s in ("annotated", "detected"):
            if s in sources:
                return s
        return "design"

    def with_dims(self, **changes: Any) -> "StructureSpec":
        """A copy with some values changed; changed dimensions become ``annotated`` without interval."""
        prov = dict(self.provenance)
        for k in changes:
            if k in DIMENSIONS:
                prov[k] = DimInfo("annotated", note="set explicitly")
        return replace(self, provenance=prov, **changes)


# ====================================================================== helpers
def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _num(v: Any) -> float | None:
    """A float from a table cell (None / NaN / non-numbers → None)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _int(v: Any) -> int | None:
    f = _num(v)
    if f is None:
        return None
    if abs(f - round(f)) > 1e-9:
        raise SpecError(f"count must be an integer, got {v!r}")
    return int(round(f))


def _iv_info(iv: Any, source: str, note: str | None = None) -> DimInfo:
    lo = _num(getattr(iv, "lo", None))
    hi = _num(getattr(iv, "hi", None))
    return DimInfo(source, lo, hi, note)


def _design_layout(rec: DesignRecord, board_w: float, board_h: float, clearance: float) -> dict[str, float | None]:
    """The design record's layout adapted to a board of ``board_w`` × ``board_h`` m.

    Rules (those of :mod:`signscale.catalogs.design_rules`, applied to the estimated board
    instead of the record's own; with the record's board they give the record's values):

    * column height keeps the record's top margin above the board top edge
      (``column_length - clearance - board_height``), so it grows 1:1 with board height;
    * arm / beam spacing keeps its ratio to the board height;
    * roadside: post spacing and the board centre's offset from column 0 (``w/2 - edge``)
      keep their ratio to the board width (rule: spacing = 0.6 w, board centred on the posts);
      gantry: the span stays (it is set by the road) and the board centre keeps its place;
      cantilevers: the near board edge keeps its distance from the column, and the arm keeps
      its overhang beyond the far board edge (``arm_length - edge - board_width``).
    """
    w_d, h_d = rec.board_width_mm / 1000, rec.board_height_mm / 1000
    e_d, c_d = rec.edge_to_column_mm / 1000, rec.clearance_mm / 1000
    col_len_d = rec.column_length_mm / 1000
    margin = col_len_d - c_d - h_d
    out: dict[str, float | None] = {"column_height": clearance + board_h + margin}
    out["arm_spacing"] = None if rec.arm_spacing_mm is None else rec.arm_spacing_mm / 1000 * board_h / h_d
    arm_len_d = None if rec.arm_length_mm is None else rec.arm_length_mm / 1000
    st = rec.structure_type
    sp_d = None if rec.column_spacing_mm is None else rec.column_spacing_mm / 1000
    out["column_spacing"] = sp_d
    if st == "roadside":
        k = board_w / w_d
        centre = (w_d / 2 - e_d) * k  # board centre, measured from column 0
        out["edge_to_column"] = max(0.0, board_w / 2 - centre)
        out["column_spacing"] = None if sp_d is None else sp_d * k
        out["arm_length"] = arm_len_d
    elif st == "gantry":
        centre = e_d + w_d / 2
        out["edge_to_column"] = centre - board_w / 2
        out["arm_length"] = arm_len_d
    else:
        out["edge_to_column"] = e_d
        overhang = max(0.0, (arm_len_d or 0.0) - e_d - w_d)
        out["arm_length"] = e_d + board_w + overhang
    return out


def _json_default(o: Any) -> Any:
    """JSON for what a basis detail may hold besides plain values: NumPy arrays and numbers."""
    if hasattr(o, "tolist"):  # a NumPy array or number
        return o.tolist()
    return str(o)


def basis_detail_json(detail: Mapping[str, Any] | None) -> str:
    """A basis detail as ``signs.basis_detail`` stores it: JSON, keys sorted. The build's asset
    takes its extras from this same text (:func:`spec_from_estimate`), so a rebuild from the
    tables writes the same extras."""
    return json.dumps(dict(detail or {}), default=_json_default, sort_keys=True)


def _basis_detail(v: Any) -> dict[str, Any]:
    if v is None:
        return {}
    if isinstance(v, dict):
        return v
    if isinstance(v, str):
        if not v.strip():
            return {}
        try:
            d = json.loads(v)
        except json.JSONDecodeError:
            return {"text": v}
        return d if isinstance(d, dict) else {"value": d}
    return {"value": str(v)}


def _applies(dim: str, column_count: int, arm_count: int) -> bool:
    """Whether ``dim`` exists for a structure with these counts (spacing needs two, arms need one)."""
    if dim == "column_spacing":
        return column_count == 2
    if dim == "arm_spacing":
        return arm_count == 2
    if dim.startswith("arm_"):
        return arm_count > 0
    return dim in DIMENSIONS


class _Builder:
    """Collects values with provenance, then fills the rest from the (adapted) design record."""

    def __init__(self, sign_id: str) -> None:
        self.sign_id = sign_id
        self.values: dict[str, Any] = {}
        self.prov: dict[str, DimInfo] = {}

    def put(self, dim: str, value: float | None, info: DimInfo) -> None:
        if value is None or dim in self.values:
            return
        self.values[dim] = float(value)
        self.prov[dim] = info

    def finish(self, structure_type: str | None, road_class: str | None, rec: DesignRecord | None,
               counts: Mapping[str, int | None], **meta: Any) -> StructureSpec:
        who = f"sign {self.sign_id!r}"
        st = structure_type or (rec.structure_type if rec else None)
        road = road_class or (rec.road_class if rec else None)
        if st is None:
            raise SpecError(f"{who}: no structure_type and no design record to take it from")
        if road is None:
            raise SpecError(f"{who}: no road_class and no design record to take it from")
        if rec is not None and rec.structure_type != st:
            raise SpecError(f"{who}: structure_type {st!r} differs from design record {rec.design_id!r} "
                            f"({rec.structure_type!r}); the record's layout does not apply")
        for dim in ("board_width", "board_height"):
            if dim not in self.values:
                if rec is None:
                    raise SpecError(f"{who}: {dim} unknown and no design record to take it from")
                self.put(dim, getattr(rec, f"{dim}_mm") / 1000, DimInfo("design", note=f"design:{rec.design_id}"))
        if rec is not None:
            note = f"design:{rec.design_id}"
            self.put("clearance", rec.clearance_mm / 1000, DimInfo("design", note=note))
            adapted = _design_layout(rec, self.values["board_width"], self.values["board_height"],
                                     self.values["clearance"])
            same_board = (abs(self.values["board_width"] - rec.board_width_mm / 1000) < _VALUE_TOL
                          and abs(self.values["board_height"] - rec.board_height_mm / 1000) < _VALUE_TOL
                          and abs(self.values["clearance"] - rec.clearance_mm / 1000) < _VALUE_TOL)
            rule = note if same_board else f"{note}, adapted to the board by the design rules"
            self.put("board_thickness", rec.board_thickness_mm / 1000, DimInfo("design", note=note))
            self.put("column_diameter", rec.column_diameter_mm / 1000, DimInfo("design", note=note))
            self.put("arm_diameter", None if rec.arm_diameter_mm is None else rec.arm_diameter_mm / 1000,
                     DimInfo("design", note=note))
            for dim in ("column_height", "column_spacing", "arm_spacing", "edge_to_column", "arm_length"):
                self.put(dim, adapted[dim], DimInfo("design", note=rule))
        column_count = counts.get("column_count")
        arm_count = counts.get("arm_count")
        if column_count is None:
            column_count = rec.column_count if rec else (2 if st == "gantry" else 1)
        if arm_count is None:
            arm_count = rec.arm_count if rec else ARM_COUNT[st][-1]
        missing = [d for d in ("board_thickness", "column_diameter", "column_height", "edge_to_column", "clearance")
                   if d not in self.values]
        if missing:
            raise SpecError(f"{who}: {', '.join(missing)} unknown and no design record to take "
                            f"{'it' if len(missing) == 1 else 'them'} from")
        v = self.values
        spec = StructureSpec(
            sign_id=self.sign_id, structure_type=st, road_class=road,
            board_width=v["board_width"], board_height=v["board_height"], board_thickness=v["board_thickness"],
            column_count=int(column_count), column_diameter=v["column_diameter"], column_height=v["column_height"],
            column_spacing=v.get("column_spacing") if column_count == 2 else None,
            arm_count=int(arm_count),
            arm_diameter=v.get("arm_diameter") if arm_count else None,
            arm_length=v.get("arm_length") if arm_count else None,
            arm_spacing=v.get("arm_spacing") if arm_count == 2 else None,
            edge_to_column=v["edge_to_column"], clearance=v["clearance"],
            design_id=rec.design_id if rec else None,
            provenance={k: p for k, p in self.prov.items() if _applies(k, int(column_count), int(arm_count))},
            **meta,
        )
        return spec


# ====================================================================== constructors
def spec_from_design(rec: DesignRecord, *, sign_id: str | None = None) -> StructureSpec:
    """The asset spec of a design-catalog record alone (every dimension ``design``).

    Args:
        rec: a design record (millimetres).
        sign_id: node name of the asset's root; defaults to ``rec.design_id``.
    """
    b = _Builder(sign_id or rec.design_id)
    return b.finish(rec.structure_type, rec.road_class, rec, {}, basis=f"design:{rec.design_id}",
                    basis_detail={"design_id": rec.design_id, "source": rec.source}, status="fallback")


#: The sign-level dimensions (the sizing engine's resolved values, ``SignEstimate`` attributes of
#: these names): their ``signs`` column and the part whose first row's source they carry.
SIGN_LEVEL: dict[str, tuple[str, str]] = {
    "board_width": ("board_width_m", "board"), "board_height": ("board_height_m", "board"),
    "column_diameter": ("column_diameter_m", "column"), "column_height": ("column_height_m", "column"),
    "arm_diameter": ("arm_diameter_m", "arm"), "arm_length": ("arm_length_m", "arm"),
    "clearance": ("clearance_m", "board"),
}


def _sign_level_source(dim: str, src: str, detail: Mapping[str, Any]) -> tuple[str, str | None]:
    """The source and note of a sign-level value whose part gives ``src``: a measured
    clearance combined with the design record's (see ``size.estimate._clearance``) is the
    record's when it carries most of the weight, else the board's own source."""
    clr = detail.get("clearance") if dim == "clearance" else None
    if not (isinstance(clr, Mapping) and clr.get("source") in PART_SOURCES):
        return src, None
    note = (f"measured, weight {clr.get('measurement_weight')} against the design record's"
            if clr.get("design_prior") else "measured (no design record to combine it with)")
    return ("design" if clr["source"] == "design" else src), note


def spec_from_estimate(est: Any, *, lat: float | None = None, lon: float | None = None,
                       heading_deg: float | None = None) -> StructureSpec:
    """The asset spec of a :class:`signscale.size.model.SignEstimate`.

    Sign-level intervals (``est.board_width`` ...) come first, then the dimensions of the
    estimate's ``parts`` (``PartEstimate.dims`` keys ``width``/``height``/``diameter``/
    ``length``; for a column ``length`` is its height), then ``est.design`` adapted to the
    estimated board (see :func:`_design_layout`).

    Raises:
        SpecError: the estimate failed, or a needed value is missing with no design record.
    """
    sid = getattr(est, "sign_id", None) or "sign"
    if getattr(est, "status", None) == "failed":
        raise SpecError(f"sign {sid!r}: the sizing failed ({est.basis}); there is nothing to assemble")
    rec: DesignRecord | None = getattr(est, "design", None)
    fallback = getattr(est, "status", "ok") == "fallback"
    board_src = "design" if fallback else "detected"
    parts = list(getattr(est, "parts", None) or [])

    def part_src(part: str, default: str) -> str:
        p = next((p for p in parts if p.part == part), None)
        return p.source if p is not None and p.source in PART_SOURCES else default

    b = _Builder(sid)
    detail = getattr(est, "basis_detail", None) or {}
    for dim, (_, part) in SIGN_LEVEL.items():
        iv = getattr(est, dim, None)
        if iv is not None and _num(iv.value) is not None:
            src, note = _sign_level_source(dim, part_src(part, board_src if part == "board" else "detected"), detail)
            b.put(dim, _num(iv.value), _iv_info(iv, src, note))
    part_dims = {"column": (("diameter", "column_diameter"), ("length", "column_height"),
                            ("height", "column_height")),
                 "arm": (("diameter", "arm_diameter"), ("length", "arm_length"))}
    for p in sorted(parts, key=lambda p: p.part_id):
        for key, dim in part_dims.get(p.part, ()):
            iv = (p.dims or {}).get(key)
            if iv is not None and _num(iv.value) is not None:
                src = p.source if p.source in PART_SOURCES else "detected"
                b.put(dim, _num(iv.value), _iv_info(iv, src, note=f"part {p.part_id}"))
    return b.finish(getattr(est, "structure_type", None), getattr(est, "road_class", None), rec, {},
                    basis=est.basis or "", basis_detail=json.loads(basis_detail_json(detail)),
                    status=getattr(est, "status", "ok"), lat=_num(lat), lon=_num(lon),
                    heading_deg=_num(heading_deg))


def spec_from_rows(sign_row: Mapping[str, Any], part_rows: Iterable[Mapping[str, Any]] = (), *,
                   design: DesignRecord | None = None,
                   conflicts: list[str] | None = None) -> StructureSpec:
    """The asset spec of one ``signs.parquet`` row and its ``parts.parquet`` rows.

    Args:
        sign_row: a row of schema ``signs`` (dict). Used: ``sign_id, structure_type,
            road_class, design_id, basis, basis_detail, status``, the sign-level values of
            :data:`SIGN_LEVEL` (``board_width_m`` ... ``arm_length_m``, ``clearance_m``, each
            with ``_lo_m/_hi_m``), ``lat, lon, heading_deg`` and the optional overrides of
            :data:`ROW_OVERRIDES`. A sign-level value within its own interval is the sizing's
            resolved value, as the build made its asset from it (the build's source and
            interval; parts rows that differ are the evidence it was resolved from, unless a
            row's ``source`` is ``annotated``: an edit, which wins); one outside it, or
            without an interval, is compared with the parts rows (below).
        part_rows: rows of schema ``parts``; rows of other signs are ignored. Used: rows
            with ``part`` ``column`` (``diameter_m``, ``length_m`` or ``height_m`` = its
            height) and ``arm`` (``diameter_m``, ``length_m``), with their ``_lo_m/_hi_m``
            and ``source``.
        design: the design record named by ``sign_row['design_id']``; needed for every
            layout value the rows do not give. ``None``: looked up by id in the bundled
            design catalog (:func:`bundled_design`).
        conflicts: if given, one message is appended per dimension whose sign-level value
            (outside its interval, or without one) and part-level value differ (the
            sign-level value wins; it is then treated as an edit: source ``annotated``, no
            interval).

    Raises:
        SpecError: naming the sign and the column that is missing or unusable.
    """
    sid = sign_row.get("sign_id")
    if not sid:
        raise SpecError("signs row without a sign_id")
    who = f"sign {sid!r}"
    if sign_row.get("status") == "failed":
        raise SpecError(f"{who}: status is 'failed'; there is nothing to assemble")
    did = sign_row.get("design_id")
    if design is None and did:
        design = bundled_design(str(did))
        if design is None:
            raise SpecError(f"{who}: design_id {did!r} is not in the bundled design catalog")
    if design is not None and did and design.design_id != did:
        raise SpecError(f"{who}: design record {design.design_id!r} passed, but the row names {did!r}")
    status = sign_row.get("status") or "ok"
    fallback = status == "fallback"
    mine = [dict(r) for r in part_rows if r.get("sign_id") == sid]
    first_src: dict[str, str] = {}  # part → the source of its first row in table order, as the build takes it
    for r in mine:
        if r.get("source") in PART_SOURCES:
            first_src.setdefault(str(r.get("part")), r["source"])
    mine.sort(key=lambda r: str(r.get("part_id") or ""))

    # part-level values: dim -> (value, DimInfo)
    part_vals: dict[str, tuple[float, DimInfo]] = {}
    for r in mine:
        part = r.get("part")
        src = r.get("source") if r.get("source") in PART_SOURCES else "detected"
        keys = {"column": (("diameter", "column_diameter"), ("length", "column_height"),
                           ("height", "column_height")),
                "arm": (("diameter", "arm_diameter"), ("length", "arm_length")),
                "board": (("width", "board_width"), ("height", "board_height"))}.get(part, ())
        for key, dim in keys:
            v = _num(r.get(f"{key}_m"))
            if v is None or dim in part_vals:
                continue
            part_vals[dim] = (v, DimInfo(src, _num(r.get(f"{key}_lo_m")), _num(r.get(f"{key}_hi_m")),
                                         note=f"part {r.get('part_id')}"))

    b = _Builder(str(sid))
    detail = _basis_detail(sign_row.get("basis_detail"))
    # sign-level values
    for dim, (col, kind) in SIGN_LEVEL.items():
        v = _num(sign_row.get(col))
        if col in sign_row and sign_row.get(col) is not None and v is None:
            raise SpecError(f"{who}: column {col!r} = {sign_row.get(col)!r} is not a finite number")
        if v is None:
            continue
        lo, hi = _num(sign_row.get(col.replace("_m", "_lo_m"))), _num(sign_row.get(col.replace("_m", "_hi_m")))
        pv = part_vals.get(dim)
        if lo is not None and hi is not None and lo - _VALUE_TOL <= v <= hi + _VALUE_TOL:
            if pv is not None and pv[1].source == "annotated" and abs(pv[0] - v) > _VALUE_TOL:
                # a parts row marked as the user's edit (builds write none) wins over the build's value
                if conflicts is not None:
                    conflicts.append(f"{who}: parts gives {pv[0]:.4f} m ({pv[1].note}, source annotated) where "
                                     f"signs.{col} = {v:.4f} m; the annotated parts value is used")
                b.put(dim, pv[0], pv[1])
                continue
            # the sizing's resolved value with its interval, as a build writes it: the parts rows
            # are the evidence it was resolved from, and may differ from it
            default = ("design" if fallback else "detected") if kind == "board" else "detected"
            src, note = _sign_level_source(dim, first_src.get(kind, default), detail)
            b.put(dim, v, DimInfo(src, lo, hi, note))
            continue
        if pv is not None and abs(pv[0] - v) > _VALUE_TOL:
            if conflicts is not None:
                conflicts.append(f"{who}: signs.{col} = {v:.4f} m but parts gives {pv[0]:.4f} m "
                                 f"({pv[1].note}); the signs value is used")
            info = DimInfo("annotated", note=f"signs.{col} (differs from the parts table)")
        elif pv is not None:
            info = pv[1]
        else:
            if dim.startswith("board"):
                src = "design" if fallback else "detected"
            elif dim.startswith("arm") and (lo is None or hi is None):
                src = "annotated"  # builds write arm values with their interval (since session 28): an edit
            elif design is not None and abs(v - _design_value(design, dim)) < _VALUE_TOL:
                src = "design"
            else:
                src = "detected"
            info = DimInfo(src, lo, hi, note=f"signs.{col}")
        if info.lo is not None and info.hi is not None and not (info.lo - _VALUE_TOL <= v <= info.hi + _VALUE_TOL):
            # the interval no longer brackets the value: the value was edited
            info = DimInfo("annotated", note=f"signs.{col} (outside its former interval)")
        b.put(dim, v, info)
    for dim, (v, info) in part_vals.items():
        b.put(dim, v, info)
    counts: dict[str, int | None] = {}
    for col, dim in ROW_OVERRIDES.items():
        if col not in sign_row or sign_row.get(col) is None:
            continue
        if dim in ("column_count", "arm_count"):
            try:
                counts[dim] = _int(sign_row.get(col))
            except SpecError as exc:
                raise SpecError(f"{who}: column {col!r}: {exc}") from None
            continue
        v = _num(sign_row.get(col))
        if v is None:
            raise SpecError(f"{who}: column {col!r} = {sign_row.get(col)!r} is not a finite number")
        b.values.pop(dim, None)
        b.put(dim, v, DimInfo("annotated", note=f"signs.{col}"))
    geo = {k: _num(sign_row.get(k)) for k in ("lat", "lon", "heading_deg")}
    return b.finish(sign_row.get("structure_type") or None, sign_row.get("road_class") or None, design, counts,
                    basis=str(sign_row.get("basis") or ""), basis_detail=_basis_detail(sign_row.get("basis_detail")),
                    status=status, **geo)


@lru_cache(maxsize=1)
def _bundled_designs() -> dict[str, DesignRecord]:
    from ..catalogs import load_design_catalog

    return {r.design_id: r for r in load_design_catalog()}


def bundled_design(design_id: str) -> DesignRecord | None:
    """The record ``design_id`` of the bundled design catalog (loaded once), or ``None``."""
    return _bundled_designs().get(design_id)


def _design_value(rec: DesignRecord, dim: str) -> float:
    return {"column_diameter": rec.column_diameter_mm, "column_height": rec.column_length_mm,
            "clearance": rec.clearance_mm}.get(dim, math.nan) / 1000


def spec_to_dict(spec: StructureSpec) -> dict[str, Any]:
    """A JSON-able dict of the spec (provenance as nested dicts)."""
    out = {f.name: getattr(spec, f.name) for f in fields(spec) if f.name != "provenance"}
    out["provenance"] = {k: {"source": v.source, "lo": v.lo, "hi": v.hi, "note": v.note}
                         for k, v in spec.provenance.items()}
    return out
