"""Read-side helpers over loaded catalogs: parts lookups and design-record ratios.

Parts lookups take the pyarrow Table of :func:`signscale.catalogs.load_parts_catalog`;
ratios take :class:`~signscale.catalogs.records.DesignRecord` objects of
:func:`signscale.catalogs.load_design_catalog`.

Ratios (:func:`design_ratios`, all dimensionless, None where a record lacks the part)::

    key                            numerator / denominator
    column_diameter_per_width      column_diameter_mm / board_width_mm
    column_diameter_per_height     column_diameter_mm / board_height_mm
    column_length_per_height       column_length_mm / board_height_mm
    arm_spacing_per_height         arm_spacing_mm / board_height_mm
    arm_spacing_per_width          arm_spacing_mm / board_width_mm
    column_spacing_per_width       column_spacing_mm / board_width_mm
    arm_length_per_width           arm_length_mm / board_width_mm
    edge_to_column_per_width       edge_to_column_mm / board_width_mm
    board_aspect                   board_width_mm / board_height_mm
"""

from __future__ import annotations

from typing import Iterable

import pyarrow as pa

from .records import DesignRecord, PartsCatalogRow


def size_classes(parts: pa.Table, road_class: str) -> list[tuple[str, float]]:
    """``[(size_class, char_height_mm)]`` of a road class, by increasing character height."""
    seen = {}
    for rc, sc, h in zip(parts.column("road_class").to_pylist(), parts.column("size_class").to_pylist(),
                         parts.column("char_height_mm").to_pylist()):
        if rc == road_class:
            seen[sc] = float(h)
    return sorted(seen.items(), key=lambda kv: kv[1])


def parts_rows(parts: pa.Table, road_class: str | None = None, part: str | None = None,
               dimension: str | None = None, size_class: str | None = None) -> list[PartsCatalogRow]:
    """Rows matching every given key (None = any), in catalog order."""
    out = []
    for row in parts.to_pylist():
        if road_class is not None and row["road_class"] != road_class:
            continue
        if part is not None and row["part"] != part:
            continue
        if dimension is not None and row["dimension"] != dimension:
            continue
        if size_class is not None and row["size_class"] != size_class:
            continue
        out.append(PartsCatalogRow.from_row(row))
    return out


def part_dimension(parts: pa.Table, road_class: str, part: str, dimension: str, size_class: str
                   ) -> PartsCatalogRow:
    """The one row for (road class, part, dimension, size class).

    Raises:
        KeyError: naming the key when the catalog has no such row.
    """
    rows = parts_rows(parts, road_class, part, dimension, size_class)
    if not rows:
        raise KeyError(f"parts catalog has no row for ({road_class}, {part}, {dimension}, {size_class})")
    return rows[0]


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b


def design_ratios(r: DesignRecord) -> dict[str, float | None]:
    """The dimensionless ratios of a design record (see the module table)."""
    w, h = r.board_width_mm, r.board_height_mm
    return {
        "column_diameter_per_width": _ratio(r.column_diameter_mm, w),
        "column_diameter_per_height": _ratio(r.column_diameter_mm, h),
        "column_length_per_height": _ratio(r.column_length_mm, h),
        "arm_spacing_per_height": _ratio(r.arm_spacing_mm, h),
        "arm_spacing_per_width": _ratio(r.arm_spacing_mm, w),
        "column_spacing_per_width": _ratio(r.column_spacing_mm, w),
        "arm_length_per_width": _ratio(r.arm_length_mm, w),
        "edge_to_column_per_width": _ratio(r.edge_to_column_mm, w),
        "board_aspect": _ratio(w, h),
    }


def records_of(records: Iterable[DesignRecord], structure_type: str | None = None,
               road_class: str | None = None) -> list[DesignRecord]:
    """Records filtered by structure type and / or road class (None = any)."""
    return [r for r in records if (structure_type is None or r.structure_type == structure_type)
            and (road_class is None or r.road_class == road_class)]
