"""Validation of parts / design catalogs: every broken row is reported with its reason."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from catalog_edits import edit_cell
from signscale import workspace
from signscale.catalogs import validate_design_catalog, validate_parts_catalog
from signscale.catalogs.validate import validate_catalog
from signscale.catalogs.design_rules import generate_design_rows
from signscale.catalogs.io import rows_to_csv_text
from signscale.catalogs.parts_rules import generate_parts_rows
from signscale.cli import main as cli_main
from flows.catalogs import catalog_validate


def _first(rows, prefix):
    return next(i for i, r in enumerate(rows) if r["design_id"].startswith(prefix))


DESIGN = generate_design_rows()
PARTS = generate_parts_rows()
I_ROAD1 = next(i for i, r in enumerate(DESIGN) if r["structure_type"] == "roadside" and r["column_count"] == 1)
I_ROAD2 = next(i for i, r in enumerate(DESIGN) if r["structure_type"] == "roadside" and r["column_count"] == 2)
I_L = _first(DESIGN, "cantilever_l")
I_F = _first(DESIGN, "cantilever_f")
I_G = _first(DESIGN, "gantry")

# (case id, row index, {column: new raw CSV text}, expected reason fragment)
DESIGN_CASES = [
    ("overhead-clearance", I_G, {"clearance_mm": "4200"}, "clearance_mm 4200 < 4500 for an overhead structure"),
    ("roadside-clearance", I_ROAD1, {"clearance_mm": "800", "column_length_mm": "3000"},
     "clearance_mm 800 < 1000 for a roadside structure"),
    ("non-number", I_L, {"board_width_mm": "wide"}, "board_width_mm 'wide' is not a number"),
    ("negative-size", I_F, {"column_diameter_mm": "-267.4"}, "column_diameter_mm -267.4 must be > 0"),
    ("zero-size", I_ROAD2, {"board_thickness_mm": "0"}, "board_thickness_mm 0 must be > 0"),
    ("missing-source", I_ROAD1, {"source": ""}, "source: missing value in a required column"),
    ("missing-width", I_G, {"board_height_mm": ""}, "board_height_mm: missing value"),
    ("unknown-structure", I_L, {"structure_type": "tower"}, "unknown structure type 'tower'"),
    ("unknown-road", I_F, {"road_class": "urban"}, "unknown road class 'urban'"),
    ("gantry-one-arm", I_G, {"arm_count": "1"}, "arm_count 1 inconsistent with structure_type gantry (expected 2)"),
    ("roadside-three-posts", I_ROAD2, {"column_count": "3"}, "column_count 3 inconsistent with structure_type roadside"),
    ("column-count-text", I_ROAD2, {"column_count": "two"}, "column_count 'two' is not an integer"),
    ("arm-reach", I_L, {"arm_length_mm": "1000"}, "board wider than the arm reach allows"),
    ("gantry-legs-narrow", I_G, {"column_spacing_mm": "1000"}, "the board does not fit between the legs"),
    ("column-too-short", I_F, {"column_length_mm": "5200"}, "the board does not fit on the column"),
    ("arm-thicker", I_L, {"arm_diameter_mm": "406.4"}, "arm_diameter_mm 406.4 > column_diameter_mm"),
    ("spacing-on-l", I_L, {"arm_spacing_mm": "900"}, "arm_spacing_mm 900 given for a structure with 1 arm(s)"),
    ("f-without-spacing", I_F, {"arm_spacing_mm": ""}, "arm_spacing_mm missing: required with two arms"),
    ("l-without-arm", I_L, {"arm_length_mm": ""}, "arm_length_mm missing: required with 1 arm(s)"),
    ("roadside-with-arm", I_ROAD1, {"arm_diameter_mm": "60.5"}, "arm_diameter_mm 60.5 given for a structure without arms"),
    ("two-posts-no-spacing", I_ROAD2, {"column_spacing_mm": ""}, "column_spacing_mm missing: required with two columns"),
    ("posts-outside", I_ROAD2, {"column_spacing_mm": "9000"}, "posts outside the board"),
    ("arm-spacing-tall", I_F, {"arm_spacing_mm": "9000"}, "the arms do not both hold the board"),
    ("unknown-size-class", I_G, {"char_height_mm": "250"}, "char_height_mm 250 is no size class of the parts catalog"),
    ("metres-typed", I_ROAD1, {"board_width_mm": "0.8", "edge_to_column_mm": "0.4"},
     "board_width_mm 0.8 < 100: implausibly small"),
    ("chars-taller-than-board", I_ROAD1, {"char_height_mm": "500", "road_class": "expressway"},
     "the characters do not fit the board"),
]

PARTS_CASES = [
    ("unknown-part", 0, {"part": "sign"}, "unknown part 'sign'"),
    ("unknown-dimension", 5, {"dimension": "depth"}, "unknown dimension 'depth' for part 'arrow'"),
    ("unknown-road", 1, {"road_class": "urban"}, "unknown road class 'urban'"),
    ("zero-value", 6, {"value_mm": "0"}, "value_mm 0 must be > 0"),
    ("negative-value", 7, {"value_mm": "-5"}, "value_mm -5 must be > 0"),
    ("non-number", 13, {"value_mm": "abc"}, "value_mm 'abc' is not a number"),
    ("negative-tolerance", 14, {"tolerance_mm": "-1"}, "tolerance_mm -1 must be >= 0"),
    ("tolerance-too-big", 15, {"tolerance_mm": "900"}, "tolerance_mm 900 >= value_mm"),
    ("bad-size-class", 16, {"size_class": "big"}, "size_class 'big' is not of the form H<"),
    ("size-class-mismatch", 17, {"size_class": "H250"}, "size_class H250 does not match char_height_mm 200"),
    ("bad-boolean", 18, {"confirmed": "maybe"}, "confirmed 'maybe' is not true or false"),
    ("missing-source", 19, {"source": " "}, "source: missing value"),
    ("char-height-mismatch", 24, {"value_mm": "290"}, "value_mm 290 differs from char_height_mm 300"),
    ("duplicate-id", 25, {"id": PARTS[24]["id"]}, "duplicate id (first at line 26)"),
    ("duplicate-entry", 26, {"id": "extra", "dimension": "latin_cap_height"},
     "duplicate entry for (general, text_line, latin_cap_height, H300)"),
]


def _csv(rows, name, edits: dict[int, dict[str, str]], path: Path) -> Path:
    lines = rows_to_csv_text(rows, name).splitlines()
    header = lines[0].split(",")
    import csv
    import io
    parsed = list(csv.reader(io.StringIO("\n".join(lines) + "\n")))
    for i, change in edits.items():
        for col, val in change.items():
            parsed[i + 1][header.index(col)] = val
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(parsed)
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


@pytest.mark.parametrize("idx,change,reason", [c[1:] for c in DESIGN_CASES], ids=[c[0] for c in DESIGN_CASES])
def test_design_problem_names_line_id_and_reason(tmp_path, idx, change, reason):
    path = _csv(DESIGN, "design_catalog", {idx: change}, tmp_path / "design_catalog.csv")
    problems = validate_design_catalog(path)
    line = idx + 2
    assert problems, "the broken row was not reported"
    assert all(p.line == line for p in problems), [str(p) for p in problems]
    text = [str(p) for p in problems]
    assert any(reason in t for t in text), text
    assert text[0].startswith(f"design_catalog.csv line {line} (id {DESIGN[idx]['design_id']}): ")


@pytest.mark.parametrize("idx,change,reason", [c[1:] for c in PARTS_CASES], ids=[c[0] for c in PARTS_CASES])
def test_parts_problem_names_line_and_reason(tmp_path, idx, change, reason):
    path = _csv(PARTS, "parts_catalog", {idx: change}, tmp_path / "parts_catalog.csv")
    problems = validate_parts_catalog(path)
    assert problems
    assert all(p.line == idx + 2 for p in problems), [str(p) for p in problems]
    assert any(reason in str(p) for p in problems), [str(p) for p in problems]


def test_duplicate_design_id(tmp_path):
    path = _csv(DESIGN, "design_catalog", {5: {"design_id": DESIGN[3]["design_id"]}}, tmp_path / "d.csv")
    text = [str(p) for p in validate_design_catalog(path)]
    assert text == [f"d.csv line 7 (id {DESIGN[3]['design_id']}): duplicate design_id (first at line 5)"]


def test_every_broken_design_row_is_listed_in_one_file(tmp_path):
    """All design cases in one file (each a broken copy of its base row): each listed, clean rows not."""
    rows = copy.deepcopy(DESIGN)
    edits: dict[int, dict[str, str]] = {}
    expected: dict[int, str] = {}
    for case, idx, change, reason in DESIGN_CASES:
        rows.append(dict(DESIGN[idx], design_id=f"broken-{case}"))
        edits[len(rows) - 1] = change
        expected[len(rows) + 1] = reason
    path = _csv(rows, "design_catalog", edits, tmp_path / "design_catalog.csv")
    problems = validate_design_catalog(path)
    assert {p.line for p in problems} == set(expected)
    for line, reason in expected.items():
        assert any(p.line == line and reason in p.reason for p in problems), (line, reason)


def test_every_broken_parts_row_is_listed_in_one_file(tmp_path):
    edits = {idx: change for _, idx, change, _ in PARTS_CASES}
    assert len(edits) == len(PARTS_CASES), "parts cases must edit distinct rows"
    path = _csv(PARTS, "parts_catalog", edits, tmp_path / "parts_catalog.csv")
    problems = validate_parts_catalog(path)
    assert {p.line for p in problems} == {idx + 2 for idx in edits}
    for _, idx, _, reason in PARTS_CASES:
        assert any(p.line == idx + 2 and reason in p.reason for p in problems), (idx, reason)


def test_cli_validate_broken_csv_exits_nonzero(tmp_path, capsys):
    edits = {I_G: {"clearance_mm": "4200"}, I_L: {"board_width_mm": "wide"}, I_ROAD2: {"column_count": "3"}}
    path = _csv(DESIGN, "design_catalog", edits, tmp_path / "design_catalog.csv")
    rc = cli_main(["catalog", "validate", str(path)])
    err = capsys.readouterr().err
    assert rc == 1
    for i, reason in ((I_G, "clearance_mm 4200 < 4500"), (I_L, "'wide' is not a number"),
                      (I_ROAD2, "column_count 3 inconsistent")):
        assert f"design_catalog.csv line {i + 2} (id {DESIGN[i]['design_id']}): " in err
        assert reason in err
    assert "3 problem(s)" in err


@pytest.mark.parametrize("kind", ["auto", "design"])
def test_cli_validate_clean_file_exits_zero(tmp_path, capsys, kind):
    path = _csv(DESIGN, "design_catalog", {}, tmp_path / "design_catalog.csv")
    assert cli_main(["catalog", "validate", str(path), "--kind", kind]) == 0
    assert "ok" in capsys.readouterr().out


@pytest.mark.parametrize("text,reason", [
    ("design_id,structure_type\nx,gantry\n", "missing column(s): road_class, board_width_mm"),
    ("", "empty file (no header row)"),
    ("foo,bar\n1,2\n", "cannot tell a parts catalog"),
], ids=["missing-columns", "empty", "unknown-kind"])
def test_file_level_problems(tmp_path, text, reason):
    path = tmp_path / "cat.csv"
    path.write_text(text)
    out = catalog_validate(str(path))
    assert out and any(reason in line for line in out), out


def test_missing_file_is_a_problem(tmp_path):
    out = catalog_validate(str(tmp_path / "nope.csv"), kind="parts")
    assert len(out) == 1 and "file not found" in out[0]


def test_short_row_reported_and_others_checked(tmp_path):
    text = rows_to_csv_text(DESIGN[:3], "design_catalog").splitlines()
    text[2] = ",".join(text[2].split(",")[:5])
    path = tmp_path / "design_catalog.csv"
    path.write_text("\n".join(text) + "\n")
    problems = validate_design_catalog(path)
    assert {p.line for p in problems} == {3}
    assert any("field(s), the header has" in p.reason for p in problems)


def test_parquet_and_table_inputs_report_rows(tmp_path):
    import pyarrow as pa

    from signscale import schema

    rows = copy.deepcopy(DESIGN)
    rows[4]["clearance_mm"] = 500.0
    path = tmp_path / "design.parquet"
    schema.write_table(rows, path, "design_catalog")
    out = catalog_validate(str(path))
    assert out == [f"design.parquet row 5 (id {rows[4]['design_id']}): clearance_mm 500 < 1000 for a roadside structure"]
    table = pa.Table.from_pylist(rows)
    assert [p.line for p in validate_design_catalog(table)] == [5]


def workspace_catalog(name: str) -> Path:
    return workspace.catalogs_dir() / name


def test_parquet_column_types_are_checked_as_loading_checks_them(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from signscale.catalogs import load_parts_catalog

    t = pq.read_table(workspace_catalog("parts_catalog.parquet"))
    bad = t.set_column(t.column_names.index("value_mm"), "value_mm", t.column("value_mm").cast(pa.string()))
    p = tmp_path / "parts_catalog.parquet"
    pq.write_table(bad, p)
    problems = [str(x) for x in validate_catalog(p)]
    assert problems == ["parts_catalog.parquet: column value_mm: type string, expected double"]
    with pytest.raises(Exception, match="type string, expected double"):
        load_parts_catalog(p)


@pytest.mark.parametrize("name", ["parts_catalog.csv", "design_catalog.csv"])
def test_a_catalog_with_no_rows_is_a_problem(tmp_path, name):
    header = workspace_catalog(name).read_text().splitlines()[0]
    (tmp_path / name).write_text(header + "\n")
    assert [str(p) for p in validate_catalog(tmp_path / name)] == [f"{name}: the catalog has no rows"]


def test_a_unicode_line_separator_inside_a_cell_is_not_a_line_break(tmp_path):
    p = tmp_path / "design_catalog.csv"
    p.write_text(workspace_catalog("design_catalog.csv").read_text())
    edit_cell(p, 2, "source", "one line\u2028and more")
    edit_cell(p, 4, "clearance_mm", "4200")
    problems = [str(p) for p in validate_catalog(tmp_path / "design_catalog.csv")]
    assert len(problems) == 1 and " line 4 " in problems[0] and "clearance_mm" in problems[0]


def test_validating_a_folder_says_it_is_a_folder(tmp_path):
    assert [str(p) for p in validate_catalog(tmp_path)] == [
        f"{tmp_path.name}: {tmp_path} is a folder, not a catalog file (give its parts_catalog.csv or design_catalog.csv)"]
