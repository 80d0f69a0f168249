"""StructureSpec and its constructors: design record, sizing estimate, table rows."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

import assemble_fixtures as fx
from signscale.assemble import SpecError, spec_from_design, spec_from_estimate, spec_from_rows
from signscale.assemble.spec import DimInfo, StructureSpec

TYPES = ["roadside", "roadside2", "cantilever_l", "cantilever_f", "gantry"]


@pytest.mark.parametrize("key", TYPES)
def test_spec_from_design_takes_every_value_from_the_record(design_by_type, key):
    rec = design_by_type[key]
    s = spec_from_design(rec)
    assert s.sign_id == rec.design_id and s.design_id == rec.design_id
    assert (s.structure_type, s.road_class) == (rec.structure_type, rec.road_class)
    assert s.board_width == pytest.approx(rec.board_width_mm / 1000)
    assert s.board_height == pytest.approx(rec.board_height_mm / 1000)
    assert s.board_thickness == pytest.approx(rec.board_thickness_mm / 1000)
    assert s.column_height == pytest.approx(rec.column_length_mm / 1000)
    assert s.column_diameter == pytest.approx(rec.column_diameter_mm / 1000)
    assert s.edge_to_column == pytest.approx(rec.edge_to_column_mm / 1000)
    assert s.clearance == pytest.approx(rec.clearance_mm / 1000)
    assert (s.column_count, s.arm_count) == (rec.column_count, rec.arm_count)
    if rec.arm_count:
        assert s.arm_length == pytest.approx(rec.arm_length_mm / 1000)
    if rec.arm_count == 2:
        assert s.arm_spacing == pytest.approx(rec.arm_spacing_mm / 1000)
    assert s.basis == f"design:{rec.design_id}"
    assert {s.info(d).source for d in s.provenance} == {"design"}
    assert s.part_source("board") == "design"


@pytest.mark.parametrize("key", TYPES)
def test_spec_from_estimate_keeps_measured_board_and_adapts_the_design(design_by_type, key):
    rec = design_by_type[key]
    w = rec.board_width_mm / 1000 * 0.9
    h = rec.board_height_mm / 1000 * 1.1
    s = spec_from_estimate(fx.make_estimate(rec, w=w, h=h))
    assert (s.board_width, s.board_height) == (pytest.approx(w), pytest.approx(h))
    assert s.info("board_width").source == "detected"
    assert s.info("board_width").interval() == pytest.approx([w * 0.95, w * 1.05])
    assert s.part_source("board") == "detected"
    assert s.part_source("column") == "design"
    # design rule: column top margin above the board top is kept
    margin = (rec.column_length_mm - rec.clearance_mm - rec.board_height_mm) / 1000
    assert s.column_height - s.clearance - s.board_height == pytest.approx(margin)
    if rec.structure_type in ("cantilever_l", "cantilever_f"):
        overhang = (rec.arm_length_mm - rec.edge_to_column_mm - rec.board_width_mm) / 1000
        assert s.arm_length - s.edge_to_column - s.board_width == pytest.approx(overhang)
        assert s.edge_to_column == pytest.approx(rec.edge_to_column_mm / 1000)
    if rec.structure_type == "gantry":  # board stays centred on the span
        assert s.edge_to_column + s.board_width / 2 == pytest.approx(rec.column_spacing_mm / 2000)
    if rec.structure_type == "roadside":  # post spacing and board centre scale with the board width
        k = w / (rec.board_width_mm / 1000)
        d_centre = rec.board_width_mm / 2000 - rec.edge_to_column_mm / 1000
        assert s.board_width / 2 - s.edge_to_column == pytest.approx(d_centre * k)
        if rec.column_count == 2:
            assert s.column_spacing == pytest.approx(rec.column_spacing_mm / 1000 * k)
            assert s.edge_to_column * 2 + s.column_spacing == pytest.approx(s.board_width)
    if rec.arm_count == 2:
        assert s.arm_spacing / s.board_height == pytest.approx(rec.arm_spacing_mm / rec.board_height_mm)


def test_spec_from_estimate_prefers_measured_column_and_clearance(design_by_type):
    rec = design_by_type["cantilever_l"]
    s = spec_from_estimate(fx.make_estimate(rec, column_height=9.25, clearance=5.4))
    assert s.column_height == 9.25 and s.info("column_height").source == "detected"
    assert s.info("column_height").interval() == [8.95, 9.55]
    assert s.clearance == 5.4 and s.info("clearance").source == "detected"
    assert s.part_source("column") == "detected"


@pytest.mark.parametrize("status, source", [("ok", "detected"), ("fallback", "design")], ids=["ok", "fallback"])
def test_board_source_follows_the_board_part(design_by_type, status, source):
    rec = design_by_type["gantry"]
    est = fx.make_estimate(rec, status=status)
    est.parts = []  # no board PartEstimate: the status decides
    assert spec_from_estimate(est).info("board_width").source == source


def test_failed_estimate_is_refused(design_by_type):
    est = fx.make_estimate(design_by_type["roadside"], status="failed")
    with pytest.raises(SpecError, match="sizing failed"):
        spec_from_estimate(est)


@pytest.mark.parametrize("key", TYPES)
@pytest.mark.parametrize("measured", [False, True], ids=["design-column", "measured-column"])
def test_rows_round_trip_equals_the_estimate(design_by_type, key, measured):
    rec = design_by_type[key]
    est = fx.make_estimate(rec, column_height=rec.column_length_mm / 1000 + 0.4 if measured else None)
    sign, parts = fx.rows_of(est)
    conflicts: list[str] = []
    a = spec_from_estimate(est)
    b = spec_from_rows(sign, parts, design=rec, conflicts=conflicts)
    assert conflicts == []
    assert a.dims() == pytest.approx(b.dims())
    assert {k: v.source for k, v in a.provenance.items()} == {k: v.source for k, v in b.provenance.items()}
    assert (a.column_count, a.arm_count, a.basis) == (b.column_count, b.arm_count, b.basis)
    assert b.basis_detail == {"references": ["arrow", "route_shield"]}


def test_rows_edit_of_column_height_wins_and_is_reported(design_by_type):
    rec = design_by_type["cantilever_f"]
    est = fx.make_estimate(rec, column_height=8.0)
    sign, parts = fx.rows_of(est)
    sign["column_height_m"] = 9.5  # the user's edit in signs.parquet
    conflicts: list[str] = []
    s = spec_from_rows(sign, parts, design=rec, conflicts=conflicts)
    assert s.column_height == 9.5
    assert s.info("column_height").source == "annotated" and s.info("column_height").interval() is None
    assert len(conflicts) == 1 and "column_height_m" in conflicts[0]


def test_rows_edit_in_parts_only_is_used_when_signs_has_none(design_by_type):
    rec = design_by_type["gantry"]
    est = fx.make_estimate(rec)
    sign, parts = fx.rows_of(est)
    parts.append({"sign_id": est.sign_id, "part_id": "arm-0", "part": "arm", "source": "annotated",
                  "diameter_m": 0.3, "length_m": rec.arm_length_mm / 1000 + 1.0})
    s = spec_from_rows(sign, parts, design=rec)
    assert s.arm_diameter == 0.3 and s.arm_length == pytest.approx(rec.arm_length_mm / 1000 + 1.0)
    assert s.part_source("arm") == "annotated"


def test_rows_value_outside_its_interval_counts_as_edited(design_by_type):
    rec = design_by_type["roadside"]
    sign, parts = fx.rows_of(fx.make_estimate(rec, w=1.0, h=0.6))
    sign["board_width_m"] = 1.4  # interval says 0.95–1.05
    s = spec_from_rows(sign, [], design=rec)
    assert s.board_width == 1.4 and s.info("board_width").source == "annotated"


def test_rows_overrides_of_layout_columns(design_by_type):
    rec = design_by_type["roadside2"]
    sign, parts = fx.rows_of(fx.make_estimate(rec, w=3.0, h=2.0))
    sign.update(column_spacing_m=1.2, edge_to_column_m=0.9, board_thickness_m=0.004)
    s = spec_from_rows(sign, parts, design=rec)
    assert (s.column_spacing, s.edge_to_column, s.board_thickness) == (1.2, 0.9, 0.004)
    assert s.info("column_spacing").source == "annotated"


def test_rows_without_design_need_every_layout_value():
    sign = {"sign_id": "x", "status": "ok", "basis": "parts:arrow", "structure_type": "roadside",
            "road_class": "general", "board_width_m": 1.2, "board_height_m": 0.8, "column_diameter_m": 0.0763,
            "column_height_m": 2.8, "clearance_m": 1.8}
    with pytest.raises(SpecError, match="board_thickness, edge_to_column unknown"):
        spec_from_rows(sign, [])
    sign.update(board_thickness_m=0.002, edge_to_column_m=0.6)
    s = spec_from_rows(sign, [])
    assert s.design_id is None and s.column_count == 1 and s.board_width == 1.2


BAD_ROWS = [
    ("no-sign-id", {"sign_id": None}, "without a sign_id"),
    ("failed", {"status": "failed"}, "status is 'failed'"),
    ("text-height", {"column_height_m": "tall"}, "column_height_m"),
    ("negative", {"column_height_m": -3.0}, "column_height must be a positive"),
    ("millimetres", {"board_width_m": 2800.0, "board_width_lo_m": None, "board_width_hi_m": None},
     "implausible"),
    ("wrong-type", {"structure_type": "tripod"}, "structure_type 'tripod'"),
    ("type-vs-design", {"structure_type": "gantry"}, "differs from design record"),
    ("road", {"road_class": "motorway"}, "road_class 'motorway'"),
    ("count", {"column_count": 1.5}, "column_count"),
    ("arm-too-short", {"arm_length_m": 0.5}, "does not reach the board's far edge"),
    ("board-in-column", {"edge_to_column_m": 0.01}, "inside the column"),
]


@pytest.mark.parametrize("name, change, message", BAD_ROWS, ids=[b[0] for b in BAD_ROWS])
def test_bad_rows_get_a_specific_error(design_by_type, name, change, message):
    rec = design_by_type["cantilever_l"]
    sign, parts = fx.rows_of(fx.make_estimate(rec))
    sign.update(change)
    with pytest.raises(SpecError, match=message):
        spec_from_rows(sign, parts, design=rec)


def test_gantry_board_wider_than_the_span_is_refused(design_by_type):
    rec = design_by_type["gantry"]
    est = fx.make_estimate(rec, w=rec.column_spacing_mm / 1000 + 1.0)
    with pytest.raises(SpecError, match="does not fit between the legs"):
        spec_from_estimate(est)


def test_spec_validation_counts_and_provenance(design_by_type):
    s = spec_from_design(design_by_type["cantilever_f"])
    with pytest.raises(SpecError, match="arm"):
        replace(s, arm_count=1)
    with pytest.raises(SpecError, match="unknown dimension"):
        replace(s, provenance={"colour": DimInfo("design")})
    with pytest.raises(SpecError, match="unknown dimension source"):
        DimInfo("guessed")
    with pytest.raises(SpecError, match="lat must be finite"):
        replace(s, lat=math.nan)
    t = s.with_dims(column_height=s.column_height + 1)
    assert t.info("column_height").source == "annotated" and isinstance(t, StructureSpec)


def test_rows_without_a_record_use_the_bundled_catalog(design_by_type):
    rec = design_by_type["cantilever_f"]
    sign, parts = fx.rows_of(fx.make_estimate(rec))
    assert spec_from_rows(sign, parts).dims() == spec_from_rows(sign, parts, design=rec).dims()
    sign["design_id"] = "cantilever_f-nowhere-00"
    with pytest.raises(SpecError, match="not in the bundled design catalog"):
        spec_from_rows(sign, parts)


def test_rows_sign_level_values_within_their_interval_are_the_builds_and_parts_are_evidence(design_by_type):
    # a build's row: the sizing's resolved arm (and column) values with their intervals; the
    # detected arm rows may differ (two detections of one arm, each its own length)
    rec = design_by_type["cantilever_l"]
    est = fx.make_estimate(rec, w=rec.board_width_mm / 1000, h=rec.board_height_mm / 1000)
    sign, parts = fx.rows_of(est)
    arm, dia = rec.arm_length_mm / 1000, rec.arm_diameter_mm / 1000
    sign.update(arm_length_m=arm, arm_length_lo_m=arm - 0.15, arm_length_hi_m=arm + 0.15,
                arm_diameter_m=dia, arm_diameter_lo_m=dia * 0.95, arm_diameter_hi_m=dia * 1.05)
    parts += [{"sign_id": est.sign_id, "part_id": f"{est.sign_id}-arm-{i}", "part": "arm", "source": "detected",
               "diameter_m": d, "length_m": n} for i, (d, n) in enumerate([(dia, arm - 0.3), (dia * 0.6, arm - 0.28)])]
    conflicts: list[str] = []
    s = spec_from_rows(sign, parts, design=rec, conflicts=conflicts)
    assert conflicts == [] and (s.arm_length, s.arm_diameter) == (arm, dia)
    assert s.info("arm_length").source == "detected"
    assert s.info("arm_length").interval() == pytest.approx([arm - 0.15, arm + 0.15])
    sign["arm_length_m"] = arm + 1.0  # an edit outside the interval: it wins, and the parts disagree
    s = spec_from_rows(sign, parts, design=rec, conflicts=conflicts)
    assert s.arm_length == arm + 1.0 and s.info("arm_length").source == "annotated"
    assert len(conflicts) == 1 and f"signs.arm_length_m = {arm + 1.0:.4f} m but parts gives {arm - 0.3:.4f} m" in conflicts[0]
    sign["arm_length_m"] = arm  # back inside; the user edits the arm's parts row instead, marked annotated
    parts[-2] = {**parts[-2], "length_m": arm + 0.5, "source": "annotated"}
    conflicts.clear()
    s = spec_from_rows(sign, parts, design=rec, conflicts=conflicts)
    assert s.arm_length == arm + 0.5 and s.info("arm_length").source == "annotated" and len(conflicts) == 1
    sign["arm_length_m"] = arm + 1.0
    del sign["arm_length_lo_m"], sign["arm_length_hi_m"]  # a value without an interval: written by hand
    s = spec_from_rows(sign, [p for p in parts if p["part"] != "arm"], design=rec)
    assert s.arm_length == arm + 1.0 and s.info("arm_length").source == "annotated"
