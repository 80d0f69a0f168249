"""Noise models of *detected* parts: column boxes wider and shorter than the silhouette, and
text lines whose script was guessed from their height (re-read in the other script by the fusion)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from conftest import CAM, make_scene
from signscale.geometry.rectify import rectify_board
from signscale.size import SizingConfig
from signscale.size.failsafe import measure_structure
from signscale.size.fusion import CatalogIndex, Hypothesis, fuse
from signscale.size.model import Observation
from signscale.size.references import Measurement

CFG = SizingConfig()


def _rec(design, did):
    return next(r for r in design if r.design_id == did)


def _as_detected_box(o: Observation, width_factor: float, length_factor: float) -> Observation:
    """The column's silhouette as a detector's box: widened about its axis, its foot cut."""
    q = o.quad.copy()
    cx = q[:, 0].mean()
    q[:, 0] = cx + (q[:, 0] - cx) * width_factor
    top = q[:2, 1].mean()
    q[2:, 1] = top + (q[2:, 1] - top) * length_factor
    return Observation("column", q, "image", 0.9, "detected", o.part_id)


def _detected_column_scene(design, did):
    """(record, rectified board, support limits, its column as a detector's box) of an exact
    scene of design ``did`` without references."""
    from signscale.size.failsafe import support_limits

    rec = _rec(design, did)
    obs, _ = make_scene(rec, refs=())
    col = next(p for p in obs.parts if p.part == "column")
    plane = rectify_board(obs.board.quad, CAM, (CAM.width, CAM.height), corner_sigma_px=0.3)
    return rec, plane, support_limits(design), _as_detected_box(col, CFG.column_box_width, CFG.column_box_length)


def _clutter_beside(real: Observation, shift_widths: float, width_factor: float, part_id: str = "post",
                    confidence: float = 0.9, length_factor: float = 1.0) -> Observation:
    """A post boxed as a column beside ``real``: moved by ``shift_widths`` of its box widths,
    widened about its axis by ``width_factor``, ``length_factor`` as long (its foot where
    ``real``'s is)."""
    q = real.quad.copy()
    q[:, 0] += shift_widths * (q[1, 0] - q[0, 0])
    cx = q[:, 0].mean()
    q[:, 0] = cx + (q[:, 0] - cx) * width_factor
    foot = q[2:, 1].mean()
    q[:, 1] = foot + (q[:, 1] - foot) * length_factor
    return Observation("column", q, "image", confidence, "detected", part_id)


@pytest.mark.parametrize("did", ["roadside-gen-01", "cantilever_l-gen-04"])
def test_detected_column_box_is_debiased(did, design_catalog):
    rec = _rec(design_catalog, did)
    obs, truth = make_scene(rec, refs=())
    col = next(p for p in obs.parts if p.part == "column")
    plane = rectify_board(obs.board.quad, CAM, (CAM.width, CAM.height), corner_sigma_px=0.3)
    exact = measure_structure([col], plane, (CAM.width, CAM.height), True, CFG)
    det = _as_detected_box(col, CFG.column_box_width, CFG.column_box_length)
    s = measure_structure([det], plane, (CAM.width, CAM.height), True, CFG)
    # the fitted box fractions bring the box back to the silhouette's diameter and length
    assert s.ratios["column_diameter"][0] == pytest.approx(exact.ratios["column_diameter"][0], abs=0.02)
    assert s.ratios["column_length"][0] == pytest.approx(exact.ratios["column_length"][0], abs=0.02)
    assert math.exp(s.ratios["column_diameter"][0]) * truth["W"] == pytest.approx(rec.column_diameter_m, rel=0.05)
    # and the σ holds the boxes' scatter, not only their pixel noise
    assert s.ratios["column_diameter"][1] >= CFG.column_box_width_sigma
    assert s.ratios["column_length"][1] >= CFG.column_box_length_sigma
    assert exact.ratios["column_diameter"][1] < CFG.column_box_width_sigma
    # the raw box, read as a silhouette, is 1.5x too wide
    raw = measure_structure([det], plane, (CAM.width, CAM.height), True,
                            replace(CFG, column_box_width=1.0, column_box_length=1.0))
    assert math.exp(raw.ratios["column_diameter"][0] - exact.ratios["column_diameter"][0]) == pytest.approx(
        CFG.column_box_width, rel=0.03)


def test_a_detected_column_no_design_could_have_is_left_out(design_catalog):
    """A lamp post or another sign's support boxed as this sign's column (longer or wider,
    relative to the board, than any design's column) is not measured nor counted; the real one is."""
    from signscale.size.failsafe import support_limits

    rec, plane, limits, real = _detected_column_scene(design_catalog, "roadside-gen-01")
    wide = _clutter_beside(real, 3.0, 4.0, confidence=0.95)  # beside it: a post 4 x as wide, as tall
    alone = measure_structure([real], plane, (CAM.width, CAM.height), True, CFG, limits=limits)
    both = measure_structure([real, wide], plane, (CAM.width, CAM.height), True, CFG, limits=limits)
    assert [c["part_id"] for c in both.columns] == [real.part_id] and both.n_columns == 1
    assert both.ratios["column_diameter"] == alone.ratios["column_diameter"]
    assert "column_spacing" not in both.ratios
    assert any(n.startswith("column post:") and "ignored" in n for n in both.notes)
    # without the limits (no design catalog) it is measured: the wider box sets the diameter
    loose = measure_structure([real, wide], plane, (CAM.width, CAM.height), True, CFG)
    assert loose.n_columns == 2 and loose.ratios["column_diameter"][0] > alone.ratios["column_diameter"][0] + 1.0
    # an annotated column is taken as it is
    ann = replace(wide, source="annotated")
    assert measure_structure([ann], plane, (CAM.width, CAM.height), True, CFG, limits=limits).n_columns == 1
    assert support_limits([]) is None


def test_a_record_of_fewer_columns_than_seen_is_scored_on_those_that_fit_it(design_catalog):
    """A one-column roadside board with a second post boxed beside it (within any design's
    limits, so measured): a one-column record is scored on the column that fits it, as if the
    post were not there (plus the count penalty), and says which; a two-column record on both."""
    from signscale.size.failsafe import COUNT_PENALTY, COLUMN_TERMS, score_record, scored_columns

    rec, plane, limits, real = _detected_column_scene(design_catalog, "roadside-gen-05")
    post = _clutter_beside(real, 6.0, 1.8)
    kw = {"size": None, "colour": None, "camera_height_m": None, "config": CFG}
    alone = measure_structure([real], plane, (CAM.width, CAM.height), True, CFG, limits=limits)
    for order in ([real, post], [post, real]):
        both = measure_structure(order, plane, (CAM.width, CAM.height), True, CFG, limits=limits)
        assert both.n_columns == 2 and sorted(both.column_subsets) == [1]
        # over both, the wider post sets the diameter and the pair a spacing this record lacks
        assert both.ratios["column_diameter"][0] > alone.ratios["column_diameter"][0] + 0.3
        _, t_alone = score_record(rec, alone, **kw)
        _, t_both = score_record(rec, both, **kw)
        assert {k: t_both[k] for k in COLUMN_TERMS if k in t_both} == {k: t_alone[k] for k in COLUMN_TERMS
                                                                        if k in t_alone}
        assert t_both["column_count"] == COUNT_PENALTY
        assert scored_columns(rec, both) == [real.part_id]
        two = _rec(design_catalog, "roadside-gen-08")
        assert scored_columns(two, both) is None and scored_columns(rec, alone) is None
    # without the subsets (as before them) the post's diameter costs the record
    both.column_subsets = {}
    _, t_all = score_record(rec, both, **kw)
    assert sum(t_all[k] for k in COLUMN_TERMS if k in t_all) > sum(t_alone[k] for k in COLUMN_TERMS if k in t_alone) + 2.0


def test_a_column_subset_does_not_win_by_measuring_less(design_catalog):
    """A subset without a term another subset measures (its column not seen to the road) pays
    UNMEASURED_TERM for it: a fitting full-length column beats it, one far off loses to it."""
    from signscale.size.failsafe import (UNMEASURED_TERM, StructureObs, _predicted, score_record,
                                         scored_columns)

    rec = _rec(design_catalog, "roadside-gen-02")
    pred = _predicted(rec)[0]
    d, ln = math.log(pred["column_diameter"]), math.log(pred["column_length"])
    for z_len, want in ((0.5, "full"), (4.0, "cut")):
        s = StructureObs(n_columns=2)
        s.column_subsets = {1: [(("full",), {"column_diameter": (d, 0.05), "column_length": (ln + z_len * 0.05, 0.04)}),
                                (("cut",), {"column_diameter": (d, 0.05)})]}
        _, terms = score_record(rec, s, size=None, colour=None, camera_height_m=None, config=CFG)
        assert scored_columns(rec, s) == [want]
        if want == "cut":
            assert terms["column_length"] == UNMEASURED_TERM


def test_column_subsets_keep_every_annotated_column_and_go_up_to_two(design_catalog):
    """Subsets of 1 and 2 of 3 detected columns; an annotated column is in every subset (it is
    the sign's own), so with one annotated no single column but it is tried; none beyond
    MAX_SUBSET_COLUMNS columns seen."""
    from signscale.size.failsafe import MAX_SUBSET_COLUMNS

    _, plane, limits, real = _detected_column_scene(design_catalog, "roadside-gen-05")
    a, b = _clutter_beside(real, 6.0, 1.2, "a"), _clutter_beside(real, -6.0, 1.2, "b")
    s = measure_structure([real, a, b], plane, (CAM.width, CAM.height), True, CFG, limits=limits)
    assert {k: [ids for ids, _ in v] for k, v in s.column_subsets.items()} == {
        1: [(real.part_id,), ("a",), ("b",)], 2: [(real.part_id, "a"), (real.part_id, "b"), ("a", "b")]}
    ann = replace(real, source="annotated")
    s = measure_structure([ann, a, b], plane, (CAM.width, CAM.height), True, CFG, limits=limits)
    assert {k: [ids for ids, _ in v] for k, v in s.column_subsets.items()} == {
        1: [(real.part_id,)], 2: [(real.part_id, "a"), (real.part_id, "b")]}
    assert measure_structure([ann, replace(a, source="annotated")], plane, (CAM.width, CAM.height), True, CFG,
                             limits=limits).column_subsets == {}
    many = [_clutter_beside(real, 2.5 * i, 1.0, f"p{i}") for i in range(MAX_SUBSET_COLUMNS + 1)]
    s = measure_structure(many, plane, (CAM.width, CAM.height), True, CFG)
    assert s.n_columns == MAX_SUBSET_COLUMNS + 1 and s.column_subsets == {}


def test_a_censored_dimension_drops_its_ratios_from_the_column_subsets_too():
    from signscale.size.failsafe import StructureObs, censor_structure

    s = StructureObs(n_columns=2, ratios={"column_diameter": (-3.0, 0.1), "column_length": (1.0, 0.05)})
    s.column_subsets = {1: [(("a",), {"column_diameter": (-3.0, 0.1), "column_length": (1.0, 0.05)}),
                            (("b",), {"column_diameter": (-2.5, 0.1)})]}
    out = censor_structure(s, {"width"})
    assert out.column_subsets == {1: [(("a",), {"column_length": (1.0, 0.05)}), (("b",), {})]}
    assert s.column_subsets[1][1][1] == {"column_diameter": (-2.5, 0.1)}  # the input is left as it was


def test_the_sign_takes_its_column_from_those_its_record_was_scored_on(parts_catalog, design_catalog):
    """End to end: a roadside board with a post boxed beside its column. The basis names the
    columns the matched record was scored on, and the sign's column diameter is theirs."""
    from signscale.size import estimate_sign

    rec = _rec(design_catalog, "roadside-gen-05")
    obs, _ = make_scene(rec, refs=("route_shield", "text_line"))
    col = next(p for p in obs.parts if p.part == "column")
    real = _as_detected_box(col, CFG.column_box_width, CFG.column_box_length)
    post = _clutter_beside(real, -6.0, 1.8, length_factor=1.4)  # a taller, wider post, listed first
    obs = replace(obs, parts=[p for p in obs.parts if p.part != "column"] + [post, real])
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "ok" and est.design_id == rec.design_id
    assert est.basis_detail["design"]["columns_scored"] == [real.part_id]
    assert est.column_diameter.value == pytest.approx(rec.column_diameter_m, rel=0.01)
    # the length is measured (the column reaches the road): the real column's, not the post's
    assert est.column_height.value == pytest.approx(rec.column_length_m, rel=0.05)
    assert {p.part_id for p in est.parts if p.part == "column"} == {real.part_id, post.part_id}


def _line(pid: str, dv: float, dim: str, source: str = "relative_height") -> Measurement:
    return Measurement(pid, "text_line", dim, "h", dv, 0.02, 0.9, "box_height",
                       {"script": "latin" if dim == "latin_cap_height" else "ja", "script_source": source})


def _fuse(meas, parts_catalog):
    cat = CatalogIndex.from_table(parts_catalog)
    hyp = next(h for h in cat.hypotheses if h.road_class == "general" and h.size_class == "H300")
    return fuse(meas, cat, hyp, 1.27, 0.01, CFG)


def test_text_line_guessed_in_the_wrong_script_is_reread(parts_catalog):
    # a 2200 mm board, H = 300 mm: kanji lines 0.1364 of the board, romaji capitals half that
    h = 300.0 / 2200.0
    meas = [_line("k1", h, "char_height"), _line("k2", h, "char_height"), _line("l1", h / 2, "latin_cap_height"),
            _line("k3", h, "latin_cap_height")]  # a kanji line taken for romaji (its height guessed wrongly)
    f = _fuse(meas, parts_catalog)
    assert not f.rejected and set(f.inliers) == {"k1", "k2", "l1", "k3"}
    assert f.height_mm == pytest.approx(2200.0, rel=1e-6)
    row = next(r for r in f.references if r["part_id"] == "k3")
    assert row["script_reread"] == "latin_cap_height -> char_height"
    assert row["implied_board_height_mm"] == pytest.approx(2200.0, rel=1e-3)
    assert "script_reread" not in next(r for r in f.references if r["part_id"] == "l1")


def test_text_line_with_a_script_attribute_is_not_reread(parts_catalog):
    h = 300.0 / 2200.0
    meas = [_line("k1", h, "char_height"), _line("k2", h, "char_height"), _line("l1", h / 2, "latin_cap_height"),
            _line("k3", h, "latin_cap_height", source="attribute")]  # the annotation says romaji: trusted
    f = _fuse(meas, parts_catalog)
    assert [r["part_id"] for r in f.rejected] == ["k3"]
    assert f.height_mm == pytest.approx(2200.0, rel=1e-6)
    assert all("script_reread" not in r for r in f.references)


def test_reread_only_when_the_other_script_fits(parts_catalog):
    # a line 1.4x the others fits neither script (a merged box): rejected, not re-read
    h = 300.0 / 2200.0
    meas = [_line("k1", h, "char_height"), _line("k2", h, "char_height"), _line("k3", h, "char_height"),
            _line("m", 1.4 * h, "char_height")]
    f = _fuse(meas, parts_catalog)
    assert [r["part_id"] for r in f.rejected] == ["m"]
    assert all("script_reread" not in r for r in f.references)


def _records(design, road, h):
    return [r for r in design if r.road_class == road and abs(r.char_height_mm - h) < 0.5]


def test_standard_size_takes_the_record_a_noisy_board_matches(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = _records(design_catalog, "general", 300.0)
    # measured 4 % off a 2800 x 2200 board, with detected-part noise (6 % W, 4 % H)
    out = _standard_size((math.log(2800 * 1.04), math.log(2200 * 0.96)), (0.06, 0.04), recs)
    assert out["record_mm"] == [2800.0, 2200.0]
    assert out["board_mm"][0] == pytest.approx(2800.0, rel=0.015)
    assert out["board_mm"][1] == pytest.approx(2200.0, rel=0.015)
    assert out["sigma_log"][1] < 0.04  # more certain than the measurement alone


def test_standard_size_keeps_a_precise_measurement(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = _records(design_catalog, "general", 300.0)
    # an annotated board measured to 0.2 %: a non-standard 2900 x 2300 board stays what it is
    out = _standard_size((math.log(2900.0), math.log(2300.0)), (0.002, 0.002), recs)
    assert out["board_mm"][0] == pytest.approx(2900.0, rel=0.001)
    assert out["board_mm"][1] == pytest.approx(2300.0, rel=0.001)


def test_standard_size_of_a_poorly_known_width_keeps_its_spread(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = _records(design_catalog, "general", 300.0)
    # the height picks the 2200 mm boards; a width known to 40 % leaves 2800 / 3500 mm open:
    # the most probable one is taken, and the interval holds the other
    out = _standard_size((math.log(3150.0), math.log(2200.0)), (0.4, 0.01), recs)
    assert out["record_mm"][1] == 2200.0 and out["record_mm"][0] in (2800.0, 3500.0)
    assert out["board_mm"][1] == pytest.approx(2200.0, rel=0.01)
    assert out["sigma_log"][0] > 0.05 and out["posterior"] < 0.9


def _two_sizes(design):
    recs = [r for r in _records(design, "general", 300.0)
            if (r.board_width_mm, r.board_height_mm) in ((2800.0, 2200.0), (3500.0, 2400.0))]
    assert {(r.board_width_mm, r.board_height_mm) for r in recs} == {(2800.0, 2200.0), (3500.0, 2400.0)}
    return recs


def test_standard_size_weighs_the_aspect_by_the_correlation(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = _two_sizes(design_catalog)
    # 3150 x 2200 mm, both axes known to 10 %: per axis 2800 x 2200 is nearer (12 % in W) than
    # 3500 x 2400 (10 % in W and 9 % in H), but the aspect 1.43 is that of 3500 x 2400 (1.46;
    # 2800 x 2200: 1.27). When the scale error moves both axes together (rho 0.95), the
    # aspect decides; with independent axes it does not.
    m, s = (math.log(3150.0), math.log(2200.0)), (0.10, 0.10)
    assert _standard_size(m, s, recs)["record_mm"] == [2800.0, 2200.0]
    assert _standard_size(m, s, recs, rho=0.95)["record_mm"] == [3500.0, 2400.0]


def test_standard_size_of_a_mixture(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = _two_sizes(design_catalog)
    m, s = (math.log(3150.0), math.log(2200.0)), (0.10, 0.10)
    one = _standard_size(m, s, recs, rho=0.95)
    # two equal halves of one measurement are that measurement
    same = _standard_size(m, s, recs, rho=0.95, mixture=[(0.5, m, s, 0.95), (0.5, m, s, 0.95)])
    assert same["record_mm"] == one["record_mm"] and same["posterior"] == one["posterior"]
    assert same["board_mm"] == pytest.approx(one["board_mm"], rel=1e-9)
    assert same["sigma_log"] == pytest.approx(one["sigma_log"], rel=1e-9)
    # an aspect that is right (rho 0.95) with weight 0.8, or off (independent axes, 0.2): the
    # right aspect's size wins, with a posterior below the right aspect's alone (the other
    # component, the width alone, barely tells the two sizes apart)
    mix = _standard_size(m, s, recs, rho=0.95, mixture=[(0.8, m, s, 0.95), (0.2, m, (0.1, 0.3), 0.0)])
    assert mix["record_mm"] == [3500.0, 2400.0]
    assert 0.5 < mix["posterior"] < one["posterior"]
    # the mixture decides the size; the board within it is the fused measurement's posterior
    assert mix["board_mm"] == pytest.approx(one["board_mm"], rel=1e-9)
    assert mix["sigma_log"][0] >= one["sigma_log"][0]  # the less decisive choice, the wider


def test_tolerance_point_between_two_equally_likely_sizes():
    import numpy as np

    from signscale.size.estimate import _tolerance_point
    m = np.log([2200.0, 2400.0])  # 9 % apart: one estimate can be within 8 % of both
    x, p_x, p_b = _tolerance_point(m, 0.02, np.array([0.5, 0.5]), 1, 0.08, 0.05)
    assert 0.5 < p_b < 0.7 and p_x > 0.95  # (σ 2 %: some of 2200 lies within 8 % of 2400)
    assert abs(math.exp(x) / 2200.0 - 1) < 0.08 and abs(math.exp(x) / 2400.0 - 1) < 0.08
    assert 2250.0 < math.exp(x) < 2350.0  # about halfway
    # the more probable size pulls the point towards it, and it stays within 8 % of that size
    x2, _, _ = _tolerance_point(m, 0.02, np.array([0.3, 0.7]), 1, 0.08, 0.05)
    assert math.exp(x) < math.exp(x2) and abs(math.exp(x2) / 2400.0 - 1) <= 0.08


def test_tolerance_point_keeps_a_clear_or_an_unreachable_size():
    import numpy as np

    from signscale.size.estimate import _tolerance_point
    # one size clearly more probable: leaving it would gain less than the 0.05 asked
    m = np.log([2200.0, 2400.0])
    x, p_x, p_b = _tolerance_point(m, 0.02, np.array([0.02, 0.98]), 1, 0.08, 0.05)
    assert x == m[1] and p_x == p_b
    # two sizes 25 % apart cannot share one estimate within 8 %: the most probable one stays
    m = np.log([2800.0, 3500.0])
    x, _, _ = _tolerance_point(m, 0.02, np.array([0.45, 0.55]), 1, 0.08, 0.05)
    assert x == m[1]


def test_tolerance_point_stays_within_the_tolerance_of_the_most_probable_size():
    import numpy as np

    from signscale.size.estimate import _tolerance_point
    # 0.4 on 1000 mm, 0.6 on two sizes 25-28 % larger: one estimate near them would be within
    # 8 % of the truth more often (0.6), but it would be another size than the most probable
    # one; within 8 % of 1000 mm nothing gains, so 1000 mm stays
    m = np.log([1000.0, 1250.0, 1280.0])
    x, p_x, p_b = _tolerance_point(m, 0.01, np.array([0.4, 0.3, 0.3]), 0, 0.08, 0.05)
    assert x == m[0] and p_x == pytest.approx(0.4, abs=0.01)


def test_tolerance_point_takes_the_middle_of_a_flat_top():
    import numpy as np

    from signscale.size.estimate import _tolerance_point
    # two sizes 11 % apart, known exactly: every estimate from 0.92 × 2450 to 1.08 × 2200 mm is
    # within 8 % of both (probability 1); the middle of that range is taken, not an end of it
    m = np.log([2200.0, 2450.0])
    x, p_x, _ = _tolerance_point(m, 1e-4, np.array([0.5, 0.5]), 0, 0.08, 0.05)
    lo, hi = 0.92 * 2450.0, 2200.0 * 1.08
    assert p_x == pytest.approx(1.0) and math.exp(x) == pytest.approx(math.sqrt(lo * hi), rel=0.003)
    # no probabilities (a NaN σ or weight): the most probable size stays
    assert _tolerance_point(m, float("nan"), np.array([0.5, 0.5]), 1, 0.08, 0.05)[0] == m[1]
    assert _tolerance_point(m, 0.02, np.array([np.nan, 1.0]), 1, 0.08, 0.05)[0] == m[1]


def test_standard_size_between_two_heights(design_catalog):
    from signscale.size.estimate import _standard_size
    recs = [r for r in _records(design_catalog, "general", 300.0) if r.board_width_mm == 2800.0]
    assert {r.board_height_mm for r in recs} == {2200.0, 2400.0}
    # measured 2800 x 2300 mm to 5 %: the width is 2800 mm, the height either of two sizes
    m, s = (math.log(2800.0), math.log(2300.0)), (0.05, 0.05)
    snapped = _standard_size(m, s, recs)
    assert snapped["board_mm"][1] in (pytest.approx(2200.0, rel=0.02), pytest.approx(2400.0, rel=0.02))
    out = _standard_size(m, s, recs, tolerance=0.08, tolerance_gain=0.05)
    assert out["record_mm"] == snapped["record_mm"]  # the most probable size is still named
    assert out["board_mm"][0] == snapped["board_mm"][0]  # the width was not in doubt
    h = out["board_mm"][1]
    assert abs(h / 2200.0 - 1) < 0.08 and abs(h / 2400.0 - 1) < 0.08
    between = out["between_sizes"]
    assert set(between) == {"tolerance", "height"} and between["height"]["p_within"] > 0.9
    assert between["height"]["p_within"] - between["height"]["p_within_standard"] > 0.05
    # σ about the value between the sizes: narrower than about either size
    assert out["sigma_log"][1] < snapped["sigma_log"][1]


def test_snap_tolerance_is_checked():
    with pytest.raises(ValueError, match="snap_tolerance"):
        SizingConfig(snap_tolerance=0.0)
    with pytest.raises(ValueError, match="snap_tolerance_gain"):
        SizingConfig(snap_tolerance_gain=-0.1)
    assert SizingConfig(snap_tolerance=None).snap_tolerance is None


def test_standard_size_without_records_is_none():
    from signscale.size.estimate import _standard_size
    assert _standard_size((8.0, 7.7), (0.05, 0.05), []) is None


def test_side_ratio_steadies_the_aspect_of_a_noisy_small_quad(design_catalog):
    from signscale.size.estimate import _with_side_ratio
    rec = _rec(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec, distance=90.0, yaw=8.0, refs=())
    true_log_a = math.log(truth["W"] / truth["H"])
    q = obs.board.quad.copy()
    q[1, 1] -= 2.0  # a keypoint 2 px off on each corner of the right edge: false perspective
    q[2, 1] += 2.0
    plane = rectify_board(q, CAM, (CAM.width, CAM.height), corner_sigma_px=CFG.corner_sigma_px)
    combined, info = _with_side_ratio(plane, CFG)
    assert info["weight"] > 0.5
    assert abs(math.log(combined.aspect) - true_log_a) < 0.5 * abs(math.log(plane.aspect) - true_log_a)
    assert combined.aspect_sigma < plane.aspect_sigma


def test_side_ratio_barely_moves_an_exact_aspect(design_catalog):
    from signscale.size.estimate import _with_side_ratio
    rec = _rec(design_catalog, "cantilever_f-exp-02")
    obs, truth = make_scene(rec, yaw=30.0, refs=())  # foreshortened: the side ratio alone is 13 % off
    plane = rectify_board(obs.board.quad, CAM, (CAM.width, CAM.height), corner_sigma_px=CFG.annotated_sigma_px)
    combined, info = _with_side_ratio(plane, CFG)
    assert abs(math.log(info["value"]) - math.log(truth["W"] / truth["H"])) > 0.1
    # within the 0.5 % for exact geometry: the exact aspect outweighs the side ratio
    assert combined.aspect == pytest.approx(truth["W"] / truth["H"], rel=5e-3)
    assert info["weight"] < 0.05


def test_class_ambiguity_weighs_every_other_character_height():
    from types import SimpleNamespace as NS

    from signscale.size.estimate import _class_ambiguity

    def row(score, road, sc, h, lh):
        hyp = Hypothesis(road, sc, h)
        return (score, hyp, NS(log_w=lh + 0.25, log_h=lh, hypothesis=hyp), [])
    h300 = row(0.0, "general", "H300", 300.0, math.log(2200.0))
    h200 = row(3.0, "general", "H200", 200.0, math.log(2200.0 / 1.5))  # 3 score units behind
    far = row(40.0, "expressway", "H500", 500.0, math.log(2200.0 * 5 / 3))
    same = row(0.5, "expressway", "H300", 300.0, math.log(2200.0))  # same character height: not a size doubt
    amb = _class_ambiguity([h300, same, h200, far])
    assert amb["hypotheses"] == ["general/H200", "expressway/H500"]
    w = math.exp(-1.5)
    assert amb["sigma_log_h"] == pytest.approx(math.sqrt(w * math.log(1.5) ** 2 / (1 + w + math.exp(-20))), rel=1e-3)
    assert _class_ambiguity([h300, same]) is None


@pytest.mark.parametrize("term", ["column_length", "column_spacing", "column_diameter", "edge_to_column",
                                  "arm_spacing", "aspect"])
def test_a_structure_ratio_far_off_costs_a_record_little_more_than_a_fair_miss(term, design_catalog):
    """A detected column box cut short, a lamp post boxed as a second column, a quad off the
    board: outliers their fitted σ does not cover. Every structure ratio's term is heavy-tailed
    (z² near the record, c² log(1 + z²/c²) beyond), so one of them cannot outweigh all the other
    evidence, while a near miss costs as a Gaussian term would."""
    from signscale.size.failsafe import ROBUST_TERMS, StructureObs, TERM_SLACK, _predicted, score_record

    rec = _rec(design_catalog, "gantry-gen-02" if term == "column_spacing" else
               "cantilever_f-gen-01" if term == "arm_spacing" else "roadside-gen-02")
    c = ROBUST_TERMS[term]
    pred = math.log(_predicted(rec)[0][term])
    sig = math.hypot(0.05, TERM_SLACK[term])
    got = {}
    for z in (0.5, 2.0, 7.0, 20.0):
        s = StructureObs()
        s.ratios[term] = (pred - z * sig, 0.05)
        _, terms = score_record(rec, s, size=None, colour=None, camera_height_m=None, config=CFG)
        got[z] = terms[term]
        assert got[z] == pytest.approx(c * c * math.log1p(z * z / (c * c)), abs=2e-3)
    assert got[0.5] == pytest.approx(0.25, rel=0.02)  # near the record: as a Gaussian term
    assert got[20.0] < 60 < 20.0 ** 2  # far off: tens, not hundreds


def test_standard_size_with_structure_evidence_takes_the_size_the_structure_fits(design_catalog):
    """A width known to 40 % leaves 2800 / 3500 mm open; the structure's evidence for one size
    (the log weights of :func:`_size_evidence`) decides it, and without any the counts do."""
    from signscale.size.estimate import _standard_size
    recs = _records(design_catalog, "general", 300.0)
    sizes = {(float(r.board_width_mm), float(r.board_height_mm)) for r in recs}
    assert {(2800.0, 2200.0), (3500.0, 2200.0)} <= sizes
    measured, sigma = (math.log(3150.0), math.log(2200.0)), (0.4, 0.01)
    for favoured, other in (((3500.0, 2200.0), (2800.0, 2200.0)), ((2800.0, 2200.0), (3500.0, 2200.0))):
        ev = {s: -30.0 for s in sizes}
        ev[favoured], ev[other] = 0.0, -6.0
        out = _standard_size(measured, sigma, recs, ev)
        assert out["record_mm"] == list(favoured) and out["posterior"] > 0.9
    # no size with any evidence: the record counts, as without evidence
    none = _standard_size(measured, sigma, recs, {s: -math.inf for s in sizes})
    assert none == _standard_size(measured, sigma, recs)


def test_size_evidence_sums_a_sizes_records_without_their_size_terms(design_catalog):
    from signscale.size.estimate import _size_evidence
    a, b, c = [r for r in design_catalog if r.road_class == "general"][:3]
    same = (float(a.board_width_mm), float(a.board_height_mm))
    b = replace(b, board_width_mm=a.board_width_mm, board_height_mm=a.board_height_mm)  # a's size too
    c = replace(c, board_width_mm=a.board_width_mm + 700.0)
    ranked = [(3.0, a, {"aspect": 1.0, "size_w": 1.5, "size_h": 0.5}),  # structure alone: 1.0
              (5.0, b, {"column_length": 5.0}),
              (9.0, c, {"size_w": 9.0})]  # structure alone: 0
    for t in (1.0, 4.0):
        ev = _size_evidence(ranked, t)
        assert ev[same] == pytest.approx(math.log(math.exp(-1.0 / (2 * t)) + math.exp(-5.0 / (2 * t))))
        assert ev[(float(c.board_width_mm), float(c.board_height_mm))] == pytest.approx(0.0)


def _arm_box(plane, v: float, part_id: str) -> Observation:
    """An arm's box in the photo: a thin band across the board's left half at board height ``v``."""
    from signscale.geometry.homography import apply_homography

    uv = [[-0.3, v - 0.01], [0.5, v - 0.01], [0.5, v + 0.01], [-0.3, v + 0.01]]
    return Observation("arm", apply_homography(plane.H, uv), "image", 0.5, "detected", part_id)


def test_a_record_of_fewer_arms_than_seen_is_scored_on_the_arms_that_fit_it(design_catalog):
    """An F cantilever's two arms and a third box below the board (another sign's arm): a
    two-arm record is scored on the pair whose spacing fits it, as if the third were not there
    (plus the count penalty); without the subsets the outermost pair's spacing costs it. A
    censored height drops the spacing, subsets too."""
    from signscale.size.failsafe import COUNT_PENALTY, censor_structure, score_record

    rec, plane, limits, _ = _detected_column_scene(design_catalog, "cantilever_f-gen-06")
    sp = rec.arm_spacing_mm / rec.board_height_mm
    arms = [_arm_box(plane, 0.2, "upper"), _arm_box(plane, 0.2 + sp, "lower")]
    clutter = _arm_box(plane, 1.15, "below")
    kw = {"size": None, "colour": None, "camera_height_m": None, "config": CFG}
    size = (CAM.width, CAM.height)
    two = measure_structure(arms, plane, size, True, CFG, limits=limits)
    assert two.ratios["arm_spacing"][0] == pytest.approx(math.log(sp), abs=1e-6) and two.arm_spacings == {}
    for order in (arms + [clutter], [clutter] + arms):
        three = measure_structure(order, plane, size, True, CFG, limits=limits)
        assert three.n_arms == 3 and three.ratios["arm_spacing"][0] == pytest.approx(math.log(0.95), abs=1e-6)
        assert sorted(three.arm_spacings) == [2] and len(three.arm_spacings[2]) == 3
        _, t_two = score_record(rec, two, **kw)
        _, t_three = score_record(rec, three, **kw)
        assert t_three["arm_spacing"] == t_two["arm_spacing"] < 0.01
        assert t_three["arm_count"] == COUNT_PENALTY and "arm_count" not in t_two
    three.arm_spacings = {}
    assert score_record(rec, three, **kw)[1]["arm_spacing"] > 5.0
    # a one-arm L record has no spacing to score, with or without subsets
    l_rec = _rec(design_catalog, "cantilever_l-gen-03")
    assert "arm_spacing" not in score_record(l_rec, measure_structure(arms + [clutter], plane, size, True, CFG,
                                                                      limits=limits), **kw)[1]
    cut = censor_structure(measure_structure(arms + [clutter], plane, size, True, CFG, limits=limits), {"height"})
    assert "arm_spacing" not in cut.ratios and cut.arm_spacings == {}
    assert "arm_spacing" not in score_record(rec, cut, **kw)[1]


def test_the_record_prior_gives_each_structure_type_one_share(design_catalog):
    """Weights N / (T · n_type): they average 1 over the catalog, every type's records together
    weigh the same, a type of fewer records weighs more per record; 'record' has no terms; the
    term enters a record's score; an unknown mode is refused, in the config too."""
    from signscale.size.failsafe import StructureObs, record_prior_terms, score_record

    terms = record_prior_terms(design_catalog, "structure_type")
    w = {did: math.exp(-0.5 * t) for did, t in terms.items()}
    assert sum(w.values()) == pytest.approx(len(design_catalog))
    by_type: dict[str, float] = {}
    for r in design_catalog:
        by_type[r.structure_type] = by_type.get(r.structure_type, 0.0) + w[r.design_id]
    assert len(by_type) == 4 and max(by_type.values()) == pytest.approx(min(by_type.values()))
    n = {t: sum(r.structure_type == t for r in design_catalog) for t in by_type}
    few, many = min(n, key=n.get), max(n, key=n.get)
    rec_few = next(r for r in design_catalog if r.structure_type == few)
    rec_many = next(r for r in design_catalog if r.structure_type == many)
    assert terms[rec_few.design_id] < terms[rec_many.design_id]
    assert record_prior_terms(design_catalog, "record") is None and record_prior_terms([], "structure_type") is None
    kw = {"size": None, "colour": None, "camera_height_m": None, "config": CFG}
    s = StructureObs()
    plain, t0 = score_record(rec_few, s, **kw)
    with_prior, t1 = score_record(rec_few, s, prior=terms, **kw)
    assert "record_prior" not in t0 and with_prior == pytest.approx(plain + terms[rec_few.design_id])
    with pytest.raises(ValueError, match="record prior"):
        record_prior_terms(design_catalog, "uniform")
    with pytest.raises(ValueError, match="record_prior"):
        SizingConfig(record_prior="uniform")


def test_the_standard_size_prior_sums_the_records_weights(design_catalog):
    """Without structure evidence the snap weighs each standard size by its records' prior
    weights: a size listed by two records of one heavily listed type loses to one record of a
    sparsely listed type when the prior says so, and wins on counts alone."""
    from signscale.size.estimate import _standard_size

    recs = [_rec(design_catalog, "gantry-gen-02"), _rec(design_catalog, "gantry-gen-03")]
    a = replace(recs[0], design_id="a1", board_width_mm=3000.0, board_height_mm=2000.0)
    b = replace(recs[1], design_id="a2", board_width_mm=3000.0, board_height_mm=2000.0)
    c = replace(recs[0], design_id="c", board_width_mm=3300.0, board_height_mm=2200.0)
    m, s = (math.log(math.sqrt(3000 * 3300)), math.log(math.sqrt(2000 * 2200))), (0.05, 0.05)
    assert _standard_size(m, s, [a, b, c])["record_mm"] == [3000.0, 2000.0]
    prior = {"a1": 2.0, "a2": 2.0, "c": -2.0}  # weights e^-1, e^-1, e^1
    assert _standard_size(m, s, [a, b, c], prior=prior)["record_mm"] == [3300.0, 2200.0]
