"""estimate_sign on exact synthetic geometry: ok path, fail-safe, degenerate cases."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from conftest import CAM, make_scene
from signscale.geometry.camera import Camera
from signscale.size import SizingConfig, estimate_no_failsafe, estimate_sign
from signscale.size.model import Observation

CFG = SizingConfig()  # uncalibrated, deterministic


def rec_by_id(design, did):
    return next(r for r in design if r.design_id == did)


CASES = [  # (design id, scene kwargs)
    pytest.param("roadside-gen-01", {}, id="roadside-general-H100"),
    pytest.param("roadside-gen-10", {"yaw": -25}, id="roadside-2post-H300"),
    pytest.param("cantilever_l-gen-04", {"distance": 45}, id="cantilever-L-H300"),
    pytest.param("cantilever_f-exp-02", {"yaw": 30, "pitch": 6}, id="cantilever-F-expressway-H500"),
    pytest.param("gantry-exp-07", {"distance": 70, "lateral": 5}, id="gantry-expressway-far"),
    pytest.param("gantry-gen-01", {"yaw": -10}, id="gantry-general-H200"),
]


@pytest.mark.parametrize("did,kw", CASES)
def test_exact_scene_comes_back_within_half_percent(did, kw, parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, did)
    obs, truth = make_scene(rec, **kw)
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "ok", est.basis_detail
    assert est.basis == "parts:route_shield+text_line"
    assert est.board_width.value == pytest.approx(truth["W"], rel=5e-3)
    assert est.board_height.value == pytest.approx(truth["H"], rel=5e-3)
    assert est.board_width.lo <= truth["W"] <= est.board_width.hi
    assert est.size_class == f"H{int(rec.char_height_mm)}" and est.road_class == rec.road_class
    assert est.distance.value == pytest.approx(truth["distance"], rel=5e-3)
    assert est.clearance.value == pytest.approx(rec.clearance_m, abs=0.05)
    assert est.design_id == did
    assert est.column_diameter.value == pytest.approx(rec.column_diameter_m, rel=1e-6)
    json.dumps(est.basis_detail)  # the basis must be serialisable for signs.parquet
    assert est.basis_detail["size_class"]["runner_up"] is not None


def test_no_intrinsics_gives_no_distance(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec, yaw=10)
    est = estimate_sign(obs, None, parts_catalog, design_catalog, config=CFG)
    assert est.status == "ok"
    assert est.distance is None and est.clearance is None
    assert est.basis_detail["aspect"]["method"] in ("focal_from_rectangle", "default_fov")
    assert est.board_height.value == pytest.approx(truth["H"], rel=5e-3)  # vertical refs: exact
    assert est.board_width.value == pytest.approx(truth["W"], rel=0.03)


def test_default_camera_counts_as_no_intrinsics(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, _ = make_scene(rec)
    cam = Camera.from_fov(CAM.width, CAM.height)
    est = estimate_sign(obs, cam, parts_catalog, design_catalog, config=CFG)
    assert est.distance is None and est.basis_detail["camera"]["intrinsics"] is False


def test_no_reference_falls_back_to_design_match(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_f-gen-02")
    obs, truth = make_scene(rec, refs=())
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "fallback"
    assert est.basis_detail["status_reason"] == "no_reference"
    assert est.basis == f"design:{est.design_id}"
    assert est.board_width.value == pytest.approx(truth["W"], rel=0.02)
    assert est.board_height.value == pytest.approx(truth["H"], rel=0.02)
    assert len(est.basis_detail["design"]["candidates"]) >= 2
    json.dumps(est.basis_detail)
    # the arms were not observed: they are filled in from the record (an F or an L cantilever of
    # this board and column: without arms seen, the record prior decides between them)
    arms = [p for p in est.parts if p.part == "arm"]
    assert est.design.structure_type in ("cantilever_f", "cantilever_l")
    assert len(arms) == est.design.arm_count >= 1 and all(p.source == "design" and p.quad is None for p in arms)


def test_single_reference_is_noted(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec, refs=("text_line",))
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "ok" and est.basis == "parts:text_line"
    assert est.basis_detail.get("single_reference") is True
    assert est.board_height.value == pytest.approx(truth["H"], rel=5e-3)


def _scaled_shield(obs, k):
    for p in obs.parts:
        if p.part == "route_shield":
            q = p.quad.copy()
            c = q.mean(axis=0)
            p.quad = c + (q - c) * k
    return obs


def test_two_conflicting_references_trigger_failsafe(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec)
    est = estimate_sign(_scaled_shield(obs, 1.6), CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "fallback"
    assert est.basis_detail["status_reason"] == "conflicting_references"
    assert est.board_width.value == pytest.approx(truth["W"], rel=0.02)


def test_one_wrong_reference_of_three_is_rejected(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec, refs=("route_shield", "text_line", "text_line2"))
    obs.parts[0].part = "text_line"  # the shield mislabelled as a text line
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "ok"
    assert [r["part_id"] for r in est.basis_detail["rejected_references"]] == ["s0-shield"]
    assert est.board_height.value == pytest.approx(truth["H"], rel=5e-3)


def test_non_standard_board_falls_back(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    odd = replace(rec, board_height_mm=rec.board_height_mm * 1.4, design_id="odd")  # 2.8 x 3.08 m: no H300 record
    obs, _ = make_scene(odd)
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "fallback"
    assert est.basis_detail["status_reason"] == "non_standard_size"


@pytest.mark.parametrize("quad,reason", [
    pytest.param([[0, 0], [100, 100], [100, 0], [0, 100]], "invalid_board_quad", id="self-intersecting"),
    pytest.param([[10, 10], [12, 10], [12, 12], [10, 12]], "board_too_small", id="tiny"),
])
def test_degenerate_board_fails_with_reason(quad, reason, parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, _ = make_scene(rec)
    obs.board = Observation("board", quad, "image")
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "failed" and est.basis == f"failed:{reason}"
    json.dumps(est.basis_detail)
    assert est.board_width is None


def test_edge_on_board_fails(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, _ = make_scene(rec, yaw=84, lateral=0.0)
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.basis == "failed:board_edge_on"


def test_no_reference_and_no_design_catalog_fails(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, _ = make_scene(rec, refs=())
    est = estimate_sign(obs, CAM, parts_catalog, [], config=CFG)
    assert est.basis == "failed:no_reference_no_design"


def test_arrow_without_image_is_skipped_with_reason(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, _ = make_scene(rec)
    obs.parts.append(Observation("arrow", [[0.6, 0.1], [0.7, 0.1], [0.7, 0.4], [0.6, 0.4]], "board", part_id="a0"))
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    skipped = est.basis_detail["skipped_references"]
    assert skipped and skipped[0]["part_id"] == "a0" and skipped[0]["reason"].startswith("no_image")


def test_image_frame_reference_parts_are_accepted(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec)
    from signscale.geometry.homography import apply_homography, board_homography
    h = board_homography(obs.board.quad)
    for p in obs.parts:
        if p.frame == "board":
            p.quad, p.frame = apply_homography(h, p.quad), "image"
    est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    assert est.status == "ok"
    assert est.board_width.value == pytest.approx(truth["W"], rel=5e-3)


def test_intervals_widen_with_pixel_noise_and_hold_truth(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    rng = np.random.default_rng(3)
    inside, n = 0, 40
    for i in range(n):
        obs, truth = make_scene(rec, distance=float(rng.uniform(20, 60)), yaw=float(rng.uniform(-30, 30)))
        obs.board.quad = obs.board.quad + rng.normal(0, 1.0, (4, 2))
        obs.board.source = "detected"  # detector-grade corners: the 1 px noise model applies
        est = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
        inside += est.board_width.lo <= truth["W"] <= est.board_width.hi
    assert inside / n >= 0.8


def test_no_failsafe_baseline_uses_one_reference(parts_catalog, design_catalog):
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec)
    est = estimate_no_failsafe(obs, CAM, parts_catalog, road_class="general")
    assert est.basis == "parts:route_shield" and est.size_class == "H300"
    assert est.board_width.value == pytest.approx(truth["W"], rel=5e-3)


@pytest.mark.parametrize("board_source", ["detected", "annotated"])
def test_fallback_temperature_widens_the_match_spread_not_the_estimate(board_source, parts_catalog, design_catalog):
    """A fail-safe sign's interval comes from the near records' spread; a temperature above 1
    (fitted for detected boards) shares the weight among more of them: the interval widens, the
    record and the estimate stay. Annotated boards keep the scores as they are."""
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, _ = make_scene(rec)
    obs = _scaled_shield(obs, 1.6)
    obs.board.source = board_source
    base = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    hot = estimate_sign(obs, CAM, parts_catalog, design_catalog,
                        config=replace(CFG, fallback_temperature_detected=64.0))
    assert base.status == hot.status == "fallback"
    assert hot.design.design_id == base.design.design_id
    assert hot.board_width.value == base.board_width.value
    t = hot.basis_detail["uncertainty"]["temperature"]
    width = lambda e: e.board_width.hi / e.board_width.lo  # noqa: E731
    if board_source == "detected":
        assert t == 64.0 and hot.basis_detail["design"]["n_within_margin"] > base.basis_detail["design"]["n_within_margin"]
        assert width(hot) > width(base)
    else:
        assert t == 1.0 and width(hot) == width(base)


@pytest.mark.parametrize("board_source", ["detected", "annotated"])
def test_snap_temperature_for_detected_boards_only(board_source, parts_catalog, design_catalog):
    """The snap to the class's standard sizes weighs the sizes by the structure seen when a snap
    temperature is set for detected boards (fitted on the detector's output); annotated boards
    keep the record counts. A clean scene's board keeps its record's size either way."""
    rec = rec_by_id(design_catalog, "cantilever_l-gen-04")
    obs, truth = make_scene(rec)
    obs.board.source = board_source
    base = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    snap = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=replace(CFG, snap_temperature_detected=1.0))
    assert base.status == snap.status == "ok"
    assert base.basis_detail["standard_size"]["prior"] == "record prior weights"
    prior = snap.basis_detail["standard_size"]["prior"]
    if board_source == "detected":
        assert prior.startswith("structure evidence") and "temperature 1" in prior
    else:
        assert prior == "record prior weights" and snap.board_width.value == base.board_width.value
    flat = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=replace(CFG, record_prior="record"))
    assert flat.basis_detail["standard_size"]["prior"] == "record count"
    assert snap.board_width.value == pytest.approx(truth["W"], rel=0.01)
    assert snap.board_height.value == pytest.approx(truth["H"], rel=0.01)


@pytest.mark.parametrize("board_source", ["detected", "annotated"])
def test_a_detected_board_between_two_heights_is_given_between_them(board_source, parts_catalog, design_catalog):
    """A 2800 x 2200 mm board whose references read 6 % tall: the snap's posterior is split
    between the heights 2200 and 2400 mm, and a detected board takes the height most probably
    within 8 % of the truth (within 8 % of both); an annotated one keeps the standard size."""
    rec = rec_by_id(design_catalog, "cantilever_l-gen-05")
    assert (rec.board_width_mm, rec.board_height_mm, rec.road_class) == (2800.0, 2200.0, "general")
    obs, _ = make_scene(rec)
    for o in obs.parts:
        if o.part in ("text_line", "route_shield"):  # each reference shorter on the board: a taller board
            q = np.asarray(o.quad, float)
            q[:, 1] = q[:, 1].min() + (q[:, 1] - q[:, 1].min()) / 1.06
            o.quad = q
    obs.board.source = board_source
    e = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    snapped = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=replace(CFG, snap_tolerance=None))
    assert e.status == snapped.status == "ok"
    std = e.basis_detail["standard_size"]
    h = e.board_height.value * 1000.0
    if board_source == "detected":
        assert set(std["between_sizes"]) == {"tolerance", "height"}
        assert abs(h / 2200.0 - 1) < 0.08 and abs(h / 2400.0 - 1) < 0.08
        assert std["between_sizes"]["height"]["board_mm"] == pytest.approx(h, abs=0.1)
        assert e.board_height.lo < snapped.board_height.value < e.board_height.hi
    else:
        assert "between_sizes" not in std and e.board_height.value == snapped.board_height.value
    assert e.board_width.value == snapped.board_width.value  # the width was not in doubt
    assert std["record_mm"] == snapped.basis_detail["standard_size"]["record_mm"]


@pytest.mark.parametrize("board_source", ["detected", "annotated"])
def test_the_snap_tolerance_reaches_the_snap_of_detected_boards_only(board_source, parts_catalog, design_catalog,
                                                                      monkeypatch):
    from signscale.size import estimate as engine

    seen = []
    real = engine._standard_size
    monkeypatch.setattr(engine, "_standard_size", lambda *a, **kw: (seen.append(kw.get("tolerance")), real(*a, **kw))[1])
    obs, _ = make_scene(rec_by_id(design_catalog, "cantilever_l-gen-05"))
    obs.board.source = board_source
    estimate_sign(obs, CAM, parts_catalog, design_catalog, config=replace(CFG, snap_tolerance=0.07))
    assert seen == ([0.07] if board_source == "detected" else [None])


def test_a_fail_safe_board_between_two_records_heights(parts_catalog, design_catalog):
    """No reference: the fail-safe matches the structure, and records of the heights 2200 and
    2400 mm fit about alike; a detected board's height is then between them (within 8 % of
    both), its record still the best one."""
    rec = rec_by_id(design_catalog, "cantilever_l-gen-05")
    obs, _ = make_scene(rec, refs=())
    obs.board.source = "detected"
    e = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=CFG)
    plain = estimate_sign(obs, CAM, parts_catalog, design_catalog, config=replace(CFG, snap_tolerance=None))
    assert e.status == plain.status == "fallback" and e.design.design_id == plain.design.design_id
    assert (plain.board_width.value, plain.board_height.value) == (e.design.board_width_m, e.design.board_height_m)
    between = e.basis_detail["between_sizes"]
    assert set(between) == {"tolerance", "height"} and "between_sizes" not in plain.basis_detail
    h = e.board_height.value * 1000.0
    assert abs(h / 2200.0 - 1) < 0.08 and abs(h / 2400.0 - 1) < 0.08
    assert between["height"]["p_within"] > between["height"]["p_within_record"] + 0.05
    assert e.board_width.value == plain.board_width.value
    # its interval is the candidates' spread about the value between them: narrower than about
    # the record, and still holding the record's height
    ratio = lambda iv: iv.hi / iv.lo  # noqa: E731
    assert ratio(e.board_height) < ratio(plain.board_height)
    assert e.board_height.lo < e.design.board_height_m < e.board_height.hi
