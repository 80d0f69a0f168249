"""Board layouts, part-size lookup, structures and font lookup (incl. failure cases)."""

from __future__ import annotations

import numpy as np
import pytest

from signscale.catalogs import load_design_catalog, load_parts_catalog
from signscale.catalogs.records import DesignRecord
from signscale.synth import fonts
from signscale.synth.layout import LayoutError, make_layout, part_sizes
from signscale.synth.structure import StructureError, build_structure


@pytest.fixture(scope="module")
def parts():
    return load_parts_catalog()


@pytest.mark.parametrize("road_class, h, shaft, shield", [
    pytest.param("general", 300, 150.0, 400.0, id="general-H300-paper-values"),
    pytest.param("expressway", 500, 180.0, 500.0, id="expressway-H500-paper-values"),
])
def test_part_sizes_come_from_the_catalog(parts, road_class, h, shaft, shield):
    sz = part_sizes(parts, road_class, h)
    assert (sz.shaft_width_mm, sz.shield_width_mm, sz.shield_height_mm) == (shaft, shield, shield)
    assert sz.size_class == f"H{h}"
    assert all(v.startswith("catalog:") for v in sz.sources.values())


def test_part_sizes_fall_back_to_ratios_without_a_row(parts):
    sz = part_sizes(parts, "general", 250)  # no H250 class in the catalog
    assert sz.shaft_width_mm == pytest.approx(125.0)
    assert sz.sources["shaft_width"].startswith("ratio:")


@pytest.mark.parametrize("road_class, h, match", [
    pytest.param("motorway", 300, "unknown road class", id="bad-road-class"),
    pytest.param("general", 0, "must be positive", id="zero-char-height"),
])
def test_part_sizes_rejects_bad_input(parts, road_class, h, match):
    with pytest.raises(ValueError, match=match):
        part_sizes(parts, road_class, h)


def test_every_catalog_board_gets_parts_inside_it(parts):
    rng = np.random.default_rng(0)
    for rec in load_design_catalog():
        lay = make_layout(rec.board_width_mm, rec.board_height_mm, part_sizes(parts, rec.road_class, rec.char_height_mm), rng)
        assert lay.parts, rec.design_id
        for p in lay.parts:
            x1, y1, x2, y2 = p.box
            assert 0 <= x1 < x2 <= rec.board_width_mm and 0 <= y1 < y2 <= rec.board_height_mm, (rec.design_id, p)


def test_layout_rejects_non_positive_board(parts):
    with pytest.raises(LayoutError, match="must be positive"):
        make_layout(0, 1000, part_sizes(parts, "general", 300), np.random.default_rng(0))


def _rec(**kw) -> DesignRecord:
    base = dict(design_id="t", structure_type="cantilever_l", road_class="general", board_width_mm=2800,
                board_height_mm=2200, board_thickness_mm=3, column_count=1, column_diameter_mm=267.4,
                column_length_mm=7500, column_spacing_mm=None, arm_count=1, arm_diameter_mm=165.2,
                arm_length_mm=3650, arm_spacing_mm=None, edge_to_column_mm=650, clearance_mm=5000,
                char_height_mm=300, source="test")
    base.update(kw)
    return DesignRecord(**base)


@pytest.mark.parametrize("kw, match", [
    pytest.param({"structure_type": "tower"}, "unknown structure_type", id="bad-type"),
    pytest.param({"arm_diameter_mm": None}, "needs arm_diameter_mm", id="cantilever-without-arm"),
    pytest.param({"column_diameter_mm": 0.0}, "must be positive", id="zero-column"),
])
def test_build_structure_rejects_bad_records(kw, match):
    with pytest.raises(StructureError, match=match):
        build_structure(_rec(**kw))


def test_structure_follows_the_record():
    st = build_structure(_rec(), x=1.0, y=30.0)
    corners = st.board_points()
    assert corners[:, 2].min() == pytest.approx(5.0)  # clearance
    assert np.linalg.norm(corners[1] - corners[0]) == pytest.approx(2.8)
    col = next(c for c in st.cylinders if c.part == "column")
    arm = next(c for c in st.cylinders if c.part == "arm")
    assert col.length == pytest.approx(7.5) and 2 * col.radius == pytest.approx(0.2674)
    assert arm.length == pytest.approx(3.65)
    # column centre to the nearest board edge = edge_to_column
    assert abs(col.p0[0] - corners[0][0]) == pytest.approx(0.65)


def test_font_lookup_names_the_package(tmp_path):
    with pytest.raises(fonts.FontNotFoundError, match="fonts-ipafont-gothic"):
        fonts.find_font(("nope.ttf",), search=(tmp_path,))
    (tmp_path / "nope.ttf").write_bytes(b"x")
    assert fonts.find_font(("nope.ttf",), search=(tmp_path,)) == tmp_path / "nope.ttf"
