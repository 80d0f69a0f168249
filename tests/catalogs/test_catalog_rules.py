"""The bundled catalogs: load through the schema module, validate clean, keep their ratios."""

from __future__ import annotations

from collections import defaultdict

import pyarrow.parquet as pq
import pytest

from signscale import schema, vocab, workspace
from signscale.catalogs import CatalogError, DesignRecord, load_design_catalog, load_parts_catalog, \
    validate_design_catalog, validate_parts_catalog
from signscale.catalogs import design_rules as dr
from signscale.catalogs.io import rows_to_csv_text
from signscale.catalogs.parts_rules import PART_DIMENSIONS, generate_parts_rows


@pytest.fixture(scope="module")
def records() -> list[DesignRecord]:
    return load_design_catalog()


@pytest.fixture(scope="module")
def parts():
    return load_parts_catalog()


# ------------------------------------------------------------------ loading + validation
@pytest.mark.parametrize("path_fn,name", [
    (workspace.parts_catalog_csv, "parts_catalog"), (workspace.parts_catalog_parquet, "parts_catalog"),
    (workspace.design_catalog_csv, "design_catalog"), (workspace.design_catalog_parquet, "design_catalog"),
], ids=["parts-csv", "parts-parquet", "design-csv", "design-parquet"])
def test_bundled_catalogs_load_through_schema_and_validate_clean(path_fn, name):
    path = path_fn()
    table = schema.read_table(path, name)
    assert table.num_rows > 0
    validator = validate_parts_catalog if name == "parts_catalog" else validate_design_catalog
    assert [str(p) for p in validator(path)] == []
    if path.suffix == ".parquet":
        assert schema.table_name(path) == name


@pytest.mark.parametrize("name,generate", [
    ("parts_catalog", generate_parts_rows), ("design_catalog", dr.generate_design_rows),
], ids=["parts", "design"])
def test_bundled_csv_is_reproduced_by_its_rules_and_parquet_is_compiled_from_it(name, generate):
    csv_path = workspace.catalogs_dir() / f"{name}.csv"
    assert csv_path.read_text(encoding="utf-8") == rows_to_csv_text(generate(), name), \
        f"{csv_path} differs from its generator: run catalogs/make_{name}.py"
    from_csv = schema.read_table(csv_path, name)
    from_pq = pq.read_table(csv_path.with_suffix(".parquet"))
    assert from_pq.select(from_csv.column_names).to_pylist() == from_csv.to_pylist(), \
        "stale Parquet: run `signscale catalog build`"


def test_loaders_return_typed_objects(records, parts):
    assert all(isinstance(r, DesignRecord) for r in records)
    assert parts.schema.names[: len(schema.PARTS_CATALOG)] == schema.PARTS_CATALOG.names


def test_loader_refuses_a_broken_catalog_with_every_problem(tmp_path):
    rows = dr.generate_design_rows()
    rows[0]["clearance_mm"] = 500.0
    rows[3]["board_width_mm"] = -1.0
    path = tmp_path / "design.parquet"
    schema.write_table(rows, path, "design_catalog")
    with pytest.raises(CatalogError) as ei:
        load_design_catalog(path)
    assert {p.line for p in ei.value.problems} == {1, 4}
    assert "row 1" in str(ei.value) and "row 4" in str(ei.value)


# ------------------------------------------------------------------ design catalog coverage
def test_design_catalog_coverage(records):
    assert len(records) >= 40
    kinds = {(r.structure_type, r.column_count, r.arm_count) for r in records}
    for k in [("roadside", 1, 0), ("roadside", 2, 0), ("cantilever_l", 1, 1), ("cantilever_f", 1, 2),
              ("gantry", 2, 2)]:
        assert k in kinds, k
    assert {r.road_class for r in records} == set(vocab.ROAD_CLASSES)
    for st in vocab.STRUCTURE_TYPES:
        assert {r.road_class for r in records if r.structure_type == st} == set(vocab.ROAD_CLASSES), st
    widths = [r.board_width_mm for r in records]
    assert min(widths) <= 1000 and max(widths) >= 9500
    spans = [r.arm_length_mm for r in records if r.structure_type == "gantry"]
    assert 10000 <= min(spans) and max(spans) <= 25000
    assert all(r.column_diameter_mm in dr.STK_DIAMETERS_MM for r in records)
    assert all(r.arm_diameter_mm in dr.STK_DIAMETERS_MM for r in records if r.arm_count)
    assert len({r.design_id for r in records}) == len(records)
    assert all(dr.RULES_VERSION in r.source for r in records)


def test_clearances_follow_the_standards(records):
    for r in records:
        if r.structure_type in vocab.OVERHEAD_STRUCTURES:
            assert r.clearance_mm in (4700.0, 5000.0), r.design_id
        else:
            assert 1800.0 <= r.clearance_mm <= 2500.0, r.design_id
    assert {r.clearance_mm for r in records if r.structure_type != "roadside"} == {4700.0, 5000.0}


def test_char_height_ties_each_record_to_a_parts_size_class(records, parts):
    classes = defaultdict(set)
    for row in parts.to_pylist():
        classes[row["road_class"]].add(row["char_height_mm"])
    for r in records:
        assert r.char_height_mm in classes[r.road_class], r.design_id


# ------------------------------------------------------------------ ratio relationships
def _groups(records):
    g = defaultdict(list)
    for r in records:
        g[(r.structure_type, r.column_count)].append(r)
    return g


def test_column_diameter_non_decreasing_in_board_area(records):
    for key, rs in _groups(records).items():
        rs = sorted(rs, key=lambda r: (r.board_width_mm * r.board_height_mm, r.column_diameter_mm))
        ds = [r.column_diameter_mm for r in rs]
        assert ds == sorted(ds), key
        if len(rs) > 2:
            assert ds[-1] > ds[0], f"{key}: diameter does not grow with board area"


def test_column_length_grows_one_to_one_with_board_height(records):
    for r in records:
        margin = r.column_length_mm - r.clearance_mm - r.board_height_mm
        assert margin == dr.TOP_MARGIN_MM[r.structure_type], r.design_id


@pytest.mark.parametrize("structure_type", ["cantilever_f", "gantry"])
def test_arm_spacing_is_a_fixed_fraction_of_board_height(records, structure_type):
    ratio = dr.ARM_SPACING_RATIO[structure_type]
    rs = [r for r in records if r.structure_type == structure_type]
    assert rs
    for r in rs:
        assert abs(r.arm_spacing_mm - ratio * r.board_height_mm) <= 25.0, r.design_id


def test_post_spacing_is_a_fixed_fraction_of_board_width(records):
    rs = [r for r in records if r.structure_type == "roadside" and r.column_count == 2]
    assert rs
    for r in rs:
        assert abs(r.column_spacing_mm - dr.POST_SPACING_RATIO * r.board_width_mm) <= 25.0, r.design_id
        assert r.edge_to_column_mm * 2 + r.column_spacing_mm == pytest.approx(r.board_width_mm)


def test_cantilever_arm_length_is_edge_plus_width_plus_overhang(records):
    rs = [r for r in records if r.structure_type in ("cantilever_l", "cantilever_f")]
    for r in rs:
        extra = r.arm_length_mm - r.edge_to_column_mm - r.board_width_mm
        assert dr.ARM_OVERHANG_MM <= extra < dr.ARM_OVERHANG_MM + 50, r.design_id
        assert r.arm_diameter_mm <= dr.ARM_RATIO[r.structure_type] * r.column_diameter_mm


def test_gantry_board_is_centred_in_the_span(records):
    for r in (r for r in records if r.structure_type == "gantry"):
        assert r.column_spacing_mm == r.arm_length_mm
        assert 2 * r.edge_to_column_mm + r.board_width_mm == pytest.approx(r.column_spacing_mm)


# ------------------------------------------------------------------ rule helpers
@pytest.mark.parametrize("need,at_least,at_most", [
    (10.0, 60.5, 60.5), (60.5, 60.5, 60.5), (60.6, 76.3, 60.5), (200.0, 216.3, 190.7),
    (318.5, 318.5, 318.5), (500.0, 406.4, 406.4),
], ids=["below-smallest", "exact-small", "just-above", "middle", "exact-large", "above-largest"])
def test_stk_snapping(need, at_least, at_most):
    assert dr.stk_at_least(need) == at_least
    assert dr.stk_at_most(need) == at_most


@pytest.mark.parametrize("template,h,widen,expected", [
    ("108no2", 300, 1.0, (2800.0, 2200.0)), ("108", 300, 1.0, (2800.0, 2400.0)),
    ("108", 300, 1.5, (4200.0, 2400.0)), ("exp-exit", 500, 1.0, (3400.0, 2700.0)),
    ("exp-gantry", 500, 1.25, (10000.0, 2800.0)), ("guide-1line", 100, 1.0, (800.0, 500.0)),
], ids=["108no2-H300", "108-H300", "108-widened", "exp-exit-H500", "exp-gantry-widened", "small-H100"])
def test_board_templates(template, h, widen, expected):
    spec = dr.RecordSpec("cantilever_f", "general", h, template, widen)
    assert dr.board_size(spec) == expected


# ------------------------------------------------------------------ parts catalog content
@pytest.mark.parametrize("road,part,dim,sc,value", [
    ("general", "arrow", "shaft_width", "H300", 150.0),
    ("expressway", "arrow", "shaft_width", "H500", 180.0),
    ("general", "route_shield", "width", "H300", 400.0),
    ("general", "route_shield", "height", "H300", 400.0),
    ("expressway", "route_shield", "width", "H500", 500.0),
    ("expressway", "route_shield", "height", "H500", 500.0),
    ("general", "text_line", "char_height", "H300", 300.0),
    ("expressway", "text_line", "char_height", "H500", 500.0),
    ("general", "text_line", "latin_cap_height", "H200", 100.0),
    ("general", "border", "line_width", "H300", 15.0),
    ("expressway", "border", "line_width", "H500", 25.0),
    ("general", "arrow", "shaft_width", "H200", 100.0),
], ids=lambda v: str(v))
def test_parts_catalog_values(parts, road, part, dim, sc, value):
    hits = [r for r in parts.to_pylist() if (r["road_class"], r["part"], r["dimension"], r["size_class"])
            == (road, part, dim, sc)]
    assert len(hits) == 1
    assert hits[0]["value_mm"] == value
    assert hits[0]["source"]


def test_parts_catalog_size_classes_and_confirmation(parts):
    rows = parts.to_pylist()
    classes = defaultdict(set)
    for r in rows:
        classes[r["road_class"]].add(r["size_class"])
    assert {"H100", "H150", "H200", "H300"} <= classes["general"]
    assert "H500" in classes["expressway"]
    for road, scs in classes.items():
        for sc in scs:
            have = {(r["part"], r["dimension"]) for r in rows if r["road_class"] == road and r["size_class"] == sc}
            assert ("text_line", "char_height") in have and ("arrow", "shaft_width") in have
            assert ("route_shield", "width") in have and ("border", "line_width") in have
    # the paper's arrow / shield values are not in any standard read: never confirmed
    assert not any(r["confirmed"] for r in rows if r["part"] == "arrow")
    assert not any(r["confirmed"] for r in rows if r["part"] == "route_shield" and r["road_class"] == "general")
    assert all(r["dimension"] in PART_DIMENSIONS[r["part"]] for r in rows)
    for r in rows:
        if not r["confirmed"]:
            assert r["notes"], r["id"]
        assert 0 < r["tolerance_mm"] < r["value_mm"]


# ------------------------------------------------------------------ lookups
def test_size_classes_and_part_dimension(parts):
    from signscale.catalogs import part_dimension, size_classes

    gen = size_classes(parts, "general")
    assert [h for _, h in gen] == sorted(h for _, h in gen)
    assert ("H300", 300.0) in gen and ("H100", 100.0) in gen
    row = part_dimension(parts, "expressway", "arrow", "shaft_width", "H500")
    assert row.value_mm == 180.0 and row.confirmed is False
    with pytest.raises(KeyError, match="general, arrow, shaft_width, H999"):
        part_dimension(parts, "general", "arrow", "shaft_width", "H999")


@pytest.mark.parametrize("structure_type,key,expected", [
    ("cantilever_f", "arm_spacing_per_height", dr.ARM_SPACING_RATIO["cantilever_f"]),
    ("gantry", "arm_spacing_per_height", dr.ARM_SPACING_RATIO["gantry"]),
    ("roadside", "arm_spacing_per_height", None),
    ("cantilever_l", "column_spacing_per_width", None),
], ids=["f-arms", "gantry-beams", "roadside-no-arms", "l-no-spacing"])
def test_design_ratios(records, structure_type, key, expected):
    from signscale.catalogs import design_ratios, records_of

    rs = records_of(records, structure_type=structure_type)
    assert rs
    for r in rs:
        v = design_ratios(r)[key]
        if expected is None:
            assert v is None
        else:
            assert v == pytest.approx(expected, abs=25.0 / r.board_height_mm)
