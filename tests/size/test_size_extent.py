"""Boards cut by an occluder: the legend test, the censored likelihood, the censored snap, the engine."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from conftest import CAM, make_scene
from signscale.geometry.rectify import rectify_board
from signscale.size import SizingConfig, estimate_sign
from signscale.size.extent import censored_axes, cut_edges
from signscale.size.failsafe import censor_structure, censored_nll, StructureObs
from signscale.size.model import Observation, SignObservation

QUAD = np.array([[100.0, 100.0], [400.0, 100.0], [400.0, 250.0], [100.0, 250.0]])  # frontal, aspect 2


def _box(part, u0, v0, u1, v1, conf=None, pid=None):
    return Observation(part, [[u0, v0], [u1, v0], [u1, v1], [u0, v1]], "board", confidence=conf,
                       source="detected" if conf is not None else "annotated", part_id=pid or f"{part}-{u0}")


def test_a_legend_part_reaching_an_edge_cuts_it():
    plane = rectify_board(QUAD, None, (640, 480))
    parts = [_box("route_shield", 0.05, 0.1, 0.2, 0.5, 0.9), _box("text_line", 0.4, 0.55, 1.0, 0.75, 0.8, "t")]
    cut = cut_edges(parts, plane, 0.01, 0.5)
    assert list(cut) == ["right"] and cut["right"]["part_id"] == "t" and cut["right"]["margin_h"] == 0.0
    assert censored_axes(cut) == frozenset({"width"})
    # the same part off the edge by 0.05 board widths (0.1 board heights here): no cut
    assert cut_edges([_box("text_line", 0.4, 0.55, 0.95, 0.75, 0.8)], plane, 0.01, 0.5) == {}


def test_the_margin_is_in_board_heights_on_every_edge():
    plane = rectify_board(QUAD, None, (640, 480))
    # 0.004 of the width from the left edge is 0.008 board heights (aspect 2): within 0.01
    assert list(cut_edges([_box("arrow", 0.004, 0.3, 0.3, 0.6, 0.9)], plane, 0.01)) == ["left"]
    # 0.008 of the height from the top: within 0.01 too; 0.012 is not
    assert list(cut_edges([_box("arrow", 0.3, 0.008, 0.5, 0.6, 0.9)], plane, 0.01)) == ["top"]
    assert cut_edges([_box("arrow", 0.3, 0.012, 0.5, 0.6, 0.9)], plane, 0.01) == {}


def test_unsure_parts_sub_panels_and_image_frame_parts():
    plane = rectify_board(QUAD, None, (640, 480))
    unsure = _box("arrow", 0.0, 0.3, 0.2, 0.6, 0.3)
    assert cut_edges([unsure], plane, 0.01, 0.5) == {}
    assert list(cut_edges([unsure], plane, 0.01, 0.25)) == ["left"]
    assert list(cut_edges([_box("arrow", 0.0, 0.3, 0.2, 0.6)], plane, 0.01, 0.5)) == ["left"]  # annotated
    assert cut_edges([_box("sub_panel", 0.0, 0.0, 0.5, 1.0, 0.9)], plane, 0.01, 0.5) == {}
    # a part in image px that reaches past the bottom edge (y 250)
    img_part = Observation("text_line", [[200, 200], [300, 200], [300, 260], [200, 260]], "image", confidence=0.9)
    cut = cut_edges([img_part], plane, 0.01, 0.5)
    assert list(cut) == ["bottom"] and cut["bottom"]["margin_h"] < 0


def test_censored_likelihood():
    sig, excess = 0.03, -math.log(0.5)
    for r in (-0.3, -0.05, 0.0, 0.04):  # every flag false: the Gaussian term
        assert censored_nll(r, sig, excess, 1.0) == pytest.approx((r / sig) ** 2)
    at_bound, inside, far, smaller = (censored_nll(r, sig, excess, 0.2) for r in (0.0, -0.3, -1.2, 0.2))
    assert at_bound < inside < far and inside < smaller  # a record larger than the bound fits
    # the flag surely right: flat over the range, Gaussian outside it
    assert censored_nll(-0.1, sig, excess, 0.0) == pytest.approx(censored_nll(-0.5, sig, excess, 0.0))
    assert censored_nll(0.06, sig, excess, 0.0) - censored_nll(0.0, sig, excess, 0.0) == pytest.approx(4.0)
    # far outside: finite and growing (computed in logs, no underflow)
    assert math.isfinite(censored_nll(-50.0, sig, excess, 0.2)) and censored_nll(-50.0, sig, excess, 0.2) > far


def test_censoring_drops_the_ratios_to_the_censored_dimension():
    s = StructureObs(ratios={"aspect": (0.5, 0.1), "column_diameter": (-3.0, 0.2), "column_length": (0.9, 0.05),
                             "arm_spacing": (-1.0, 0.04)}, elevation=1.2, elevation_sigma=0.3)
    w = censor_structure(s, frozenset({"width"}))
    assert set(w.ratios) == {"column_length", "arm_spacing"} and w.elevation == 1.2 and w.notes
    h = censor_structure(s, frozenset({"height"}))
    assert set(h.ratios) == {"column_diameter"} and h.elevation is None
    assert censor_structure(s, frozenset()) is s


def _records(design, road, h):
    return [r for r in design if r.road_class == road and abs(r.char_height_mm - h) < 0.5]


def test_censored_snap_takes_a_size_at_least_the_visible_one(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = _records(design_catalog, "general", 300.0)
    widths = sorted({r.board_width_mm for r in recs if r.board_height_mm == 2400.0})
    assert len(widths) >= 2, widths
    true_w = widths[-1]
    seen = (math.log(0.6 * true_w), math.log(2400.0))  # 40 % of the width hidden
    plain = _standard_size(seen, (0.03, 0.02), recs)
    cens = _standard_size(seen, (0.03, 0.02), recs, censored={"width": -math.log(0.5)})
    assert plain["record_mm"][0] < 0.75 * true_w  # the visible width snaps to a small board
    assert cens["record_mm"][1] == 2400.0 and cens["record_mm"][0] >= 0.6 * true_w
    assert cens["board_mm"][0] == pytest.approx(cens["record_mm"][0]) and cens["censored"]["axis"] == "width"
    assert _standard_size(seen, (0.03, 0.02), recs, censored={"width": 0.7, "height": 0.7}) is None


def _cut_right(obs: SignObservation, keep: float) -> SignObservation:
    """``obs`` with its board hidden right of board coordinate ``keep``: the quad of the visible
    part, its board-frame parts in that quad's coordinates and cut at its edge (as detected)."""
    tl, tr, br, bl = np.asarray(obs.board.quad, float)
    quad = np.array([tl, tl + keep * (tr - tl), bl + keep * (br - bl), bl])
    parts = []
    for p in obs.parts:
        if p.frame != "board":
            parts.append(p)
            continue
        q = np.asarray(p.quad, float).copy()
        q[:, 0] = np.minimum(q[:, 0] / keep, 1.0)
        if q[:, 0].min() < 1.0:
            parts.append(replace(p, quad=q))
    return replace(obs, board=replace(obs.board, quad=quad), parts=parts)


def test_engine_records_a_cut_board_and_censors_it_when_asked(parts_catalog, design_catalog):
    rec = next(r for r in design_catalog if r.design_id == "cantilever_f-gen-07")  # 4200 x 2400 mm
    obs, truth = make_scene(rec, refs=("route_shield", "text_line", "text_line2"), with_column=False, with_arms=False)
    keep = 0.55  # the text lines (u 0.4-0.9 and 0.4-0.8) reach the cut
    cut = _cut_right(obs, keep)
    base = SizingConfig.default()
    off = estimate_sign(cut, CAM, parts_catalog, design_catalog, config=base)
    on = estimate_sign(cut, CAM, parts_catalog, design_catalog, config=replace(base, cut_censor=True))
    assert off.basis_detail["board_cut"]["edges"].keys() == {"right"}
    assert off.basis_detail["board_cut"]["censored"] == []
    assert on.basis_detail["board_cut"]["censored"] == ["width"]
    visible = keep * truth["W"]
    # not censored: sized from the visible part (here as a smaller class's board), the truth far outside
    assert off.board_width.hi < 0.8 * truth["W"]
    # recorded only, its interval still reaches twice the visible width (cut_widen) where it fell short
    narrow = _cut_right(obs, 0.8)
    w0 = estimate_sign(narrow, CAM, parts_catalog, design_catalog, config=replace(base, cut_widen=False))
    w1 = estimate_sign(narrow, CAM, parts_catalog, design_catalog, config=base)
    assert w1.board_width.value == w0.board_width.value and w1.board_width.lo == w0.board_width.lo
    assert w0.board_width.hi < 1.5 * w0.board_width.value
    up = w1.basis_detail["board_cut"]["interval_up_to_m"]
    assert w1.board_width.hi == pytest.approx(up, abs=1e-3) and up == pytest.approx(2 * 0.8 * truth["W"], rel=0.05)
    assert w1.confidence < w0.confidence
    # censored: a standard board at least as wide as the visible part, the interval up to the truth
    assert on.board_width.value >= 0.98 * visible and on.board_width.hi >= truth["W"]
    assert on.basis_detail["standard_size"]["censored"]["axis"] == "width"
    assert on.board_height.value == pytest.approx(truth["H"], rel=0.02)
    q = on.basis_detail["board_cut"]["quad_mm"]
    assert q[0] == pytest.approx(1000.0 * visible, rel=0.03)  # the pose and parts use the visible part
    assert on.distance is not None and on.distance.value == pytest.approx(truth["distance"], rel=0.03)
    # a part measured on the visible quad keeps the measurement's interval, not the hidden board's spread
    text = next(p for p in on.parts if p.part == "text_line")
    assert text.dims["width"].hi / text.dims["width"].value < 1.1 < on.board_width.hi / on.board_width.value
    full = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=replace(base, cut_censor=True))
    assert "board_cut" not in full.basis_detail  # the whole board: its legend is off every edge
