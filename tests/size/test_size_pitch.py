"""The camera-pitch prior: the board's elevation above the camera with gravity from the camera's
pitch (its camera-file mount or measured pitch) instead of the board's own tilt."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from conftest import CAM, make_scene
from signscale.geometry.rectify import perturbed_homographies, rectify_board
from signscale.size import SizingConfig, estimate_sign
from signscale.size.config import PitchPrior
from signscale.geometry.homography import apply_homography
from signscale.size.failsafe import elevation_with_pitch, plumb_column_length, plumb_edge_elevations
from signscale.size.model import Observation


def _rec(design, did):
    return next(r for r in design if r.design_id == did)


def test_elevation_with_the_true_pitch_is_exact_and_its_sigma_follows_the_prior(design_catalog):
    rec = _rec(design_catalog, "cantilever_l-gen-01")
    obs, _ = make_scene(rec, distance=30.0, pitch=-4.0, with_column=False)  # make_scene: -4 = camera 4° up
    plane = rectify_board(obs.board.quad, CAM, (CAM.width, CAM.height))
    true_e = (rec.clearance_m - 1.5) / rec.board_height_m
    _, hs = perturbed_homographies(plane.quad_px, 0.3, 48, 0)
    e, s, d = elevation_with_pitch(plane.H, hs, CAM.K, PitchPrior(4.0, 0.01, 0.0, "camera_pitch"))
    assert abs(e - true_e) < 1e-6 and s < 0.1  # σ: 0.3 px corner noise on the distance in board heights
    assert d["source"] == "camera_pitch" and abs(d["pitch_deg"] - 4.0) < 0.01
    # a prior 2° off moves the elevation by about distance / H × 2° (board heights); a wide prior
    # gives a wide σ of that order
    e2, s2, _ = elevation_with_pitch(plane.H, hs, CAM.K, PitchPrior(2.0, 0.01, 0.0, "camera_pitch"))
    dist_h = 30.0 / rec.board_height_m
    assert abs((e - e2) - dist_h * math.radians(2.0)) < 0.1 * dist_h * math.radians(2.0)
    _, s3, d3 = elevation_with_pitch(plane.H, hs, CAM.K, PitchPrior(4.0, 2.3, 0.9, "vehicle_prior"))
    assert 0.7 * dist_h * math.radians(2.3) < s3 and d3["board_tilt_weight"] > 0  # annotated corners: the tilt helps


def test_plumb_edge_elevation_is_exact_at_any_pose_and_barely_moved_by_a_sheared_quad(design_catalog):
    """Each vertical edge of the quad is a plumb line: its corners' elevation angles give the
    board bottom's height in board heights whatever the yaw, lateral offset or distance; corners
    moved sideways (the shear a detected quad often has) move it by thousandths."""
    rec = _rec(design_catalog, "cantilever_l-gen-01")
    true_e = (rec.clearance_m - 1.5) / rec.board_height_m
    t = math.radians(4.0)
    for yaw, lateral, distance in ((0.0, 0.0, 30.0), (25.0, -6.0, 20.0), (-30.0, 5.0, 45.0), (40.0, -3.0, 15.0)):
        obs, _ = make_scene(rec, distance=distance, lateral=lateral, yaw=yaw, pitch=-4.0, with_column=False)
        q = np.asarray(obs.board.quad, dtype=float)
        ms = np.linalg.solve(CAM.K, rectify_board(q, CAM, (CAM.width, CAM.height)).H)[None]
        e, x = plumb_edge_elevations(ms, t)
        assert abs(e[0] - true_e) < 1e-9
        assert abs(x - lateral / rec.board_height_m) < 1e-6  # the bottom centre's lateral offset
        sheared = q.copy()
        sheared[0, 0] += 3.0
        sheared[2, 0] -= 3.0
        ms2 = np.linalg.solve(CAM.K, rectify_board(sheared, CAM, (CAM.width, CAM.height)).H)[None]
        assert abs(plumb_edge_elevations(ms2, t)[0][0] - true_e) < 0.01
    # under a camera turned upside down (pitch 180°) the top is below the bottom: no elevation
    flipped = np.linalg.solve(CAM.K, rectify_board(q, CAM, (CAM.width, CAM.height)).H)[None]
    assert np.isnan(plumb_edge_elevations(flipped, math.pi)[0][0])


def test_plumb_column_length_is_exact_and_not_shortened_by_a_keystoned_quad(design_catalog):
    """A column's length from plumb lines is exact at any pose; a quad whose top corners are
    2 px in (a keystone: the plane the homography implies leans back) leaves it within 0.5 %,
    while the homography's v, extrapolated three or more board heights down to the road,
    shortens the column by 3–25 %."""
    t = math.radians(4.0)
    for did in ("cantilever_l-gen-01", "roadside-gen-05", "gantry-gen-02"):
        rec = _rec(design_catalog, did)
        true_l = rec.column_length_m / rec.board_height_m
        for yaw, lateral, distance in ((0.0, -3.0, 30.0), (25.0, -6.0, 20.0), (-30.0, 5.0, 45.0)):
            obs, _ = make_scene(rec, distance=distance, lateral=lateral, yaw=yaw, pitch=-4.0)
            col = np.asarray(next(p for p in obs.parts if p.part == "column").quad, dtype=float)
            for keystone in (0.0, 2.0):
                q = np.asarray(obs.board.quad, dtype=float).copy()
                q[0, 0] += keystone
                q[1, 0] -= keystone
                plane = rectify_board(q, CAM, (CAM.width, CAM.height))
                u_top = float(apply_homography(plane.H_inv, (0.5 * (col[0] + col[1]))[None])[0, 0])
                got = plumb_column_length(plane.quad_px, col, CAM.K, t, u_top)
                uv = apply_homography(plane.H_inv, col)
                extrapolated = 0.5 * (abs(uv[3, 1] - uv[0, 1]) + abs(uv[2, 1] - uv[1, 1]))
                if keystone == 0.0:
                    assert abs(got / true_l - 1) < 1e-4 and abs(extrapolated / true_l - 1) < 1e-3  # the silhouette's ends
                else:
                    assert abs(got / true_l - 1) < 0.005
                    assert extrapolated / true_l - 1 < -0.03
    # a column whose top is not above its foot under the pitch has no length
    assert plumb_column_length(plane.quad_px, col[[3, 2, 1, 0]], CAM.K, t, u_top) is None


def test_a_board_tilt_far_from_the_prior_is_not_combined(design_catalog):
    """A board tilt many σ from the prior (a wrong quad with a tight corner-noise spread) is
    left out, as a false horizon is; within the gate it is combined as before."""
    rec = _rec(design_catalog, "cantilever_l-gen-01")
    obs, _ = make_scene(rec, distance=30.0, pitch=-4.0, with_column=False)
    plane = rectify_board(obs.board.quad, CAM, (CAM.width, CAM.height))
    _, hs = perturbed_homographies(plane.quad_px, 0.3, 48, 0)
    far = PitchPrior(-40.0, 6.0, 0.0, "handheld_prior")  # the tilt says 4° (σ ≈ 9°): over 4 σ away
    e_all, _, d_all = elevation_with_pitch(plane.H, hs, CAM.K, far)
    assert d_all["board_tilt_weight"] > 0.1 and d_all["pitch_deg"] > -40.0 + 5.0  # ungated: pulled to the tilt
    e, _, d = elevation_with_pitch(plane.H, hs, CAM.K, far, max_z=3.0)
    assert d["board_tilt_used"] is False and d["board_tilt_weight"] == 0.0 and d["board_tilt_z"] > 3.0
    assert d["pitch_deg"] == -40.0 and "σ from the handheld_prior" in d["board_tilt_reason"]
    e_prior, _, _ = elevation_with_pitch(plane.H, np.zeros((0, 3, 3)), CAM.K, far)  # no tilt at all
    assert e == e_prior and e != e_all
    near = PitchPrior(5.0, 2.0, 0.0, "vehicle_prior")  # within the gate: combined, as without it
    assert elevation_with_pitch(plane.H, hs, CAM.K, near, max_z=3.0) == elevation_with_pitch(plane.H, hs, CAM.K, near)


def _ambiguous(design_catalog):
    """A general cantilever board seen by a dash camera pitched 2.25° up from 25 m, its quad
    *detected* (corner σ 1.75 px: the board's own tilt barely tells the pitch) and one text
    line as its only reference (references scale alike in every size class) and no column."""
    rec = _rec(design_catalog, "cantilever_l-gen-03")
    obs, _ = make_scene(rec, distance=25.0, lateral=-4.0, yaw=10.0, pitch=-2.25, refs=("text_line",),
                        with_column=False)
    return rec, replace(obs, board=Observation("board", obs.board.quad, "image", source="detected",
                                               part_id=obs.board.part_id))


def test_vehicle_pitch_prior_resolves_a_size_class_the_board_tilt_gets_wrong(parts_catalog, design_catalog):
    rec, obs = _ambiguous(design_catalog)
    cfg = SizingConfig.default()
    unknown = estimate_sign(obs, replace(CAM, source="file"), parts_catalog, design_catalog, None, config=cfg)
    vehicle = estimate_sign(obs, replace(CAM, source="file", mount="vehicle"), parts_catalog, design_catalog, None,
                            config=cfg)
    measured = estimate_sign(obs, replace(CAM, source="file", pitch_deg=2.25, pitch_sigma_deg=0.3), parts_catalog,
                             design_catalog, None, config=cfg)
    right = f"H{int(rec.char_height_mm)}"
    # without the pitch another class wins, narrowly: the board's tilt says little
    assert unknown.size_class != right and unknown.basis_detail["pitch"] == {"source": "board_tilt"}
    sc_u = unknown.basis_detail["size_class"]["scores"]
    wrong = f"general/{unknown.size_class}"
    assert 0 < sc_u[f"general/{right}"] - sc_u[wrong] < 1.5
    assert "board's vertical axis" in unknown.basis_detail["clearance"]["pitch"]
    # with the vehicle prior (and with a measured pitch) the elevation picks the right class
    for est, src in ((vehicle, "vehicle_prior"), (measured, "camera_pitch")):
        assert est.size_class == right and est.status == "ok"
        assert est.basis_detail["pitch"]["source"] == src
        assert src in est.basis_detail["clearance"]["pitch"]
        err = abs(est.board_width.value - rec.board_width_m) / rec.board_width_m
        assert err < 0.1 < abs(unknown.board_width.value - rec.board_width_m) / rec.board_width_m
        # the measured clearance is closer; combined with the record's, it is within 0.1 m
        measured_m = est.basis_detail["clearance"]["measured_m"]
        assert abs(measured_m - rec.clearance_m) < abs(unknown.basis_detail["clearance"]["measured_m"] - rec.clearance_m)
        assert abs(est.clearance.value - rec.clearance_m) < 0.1
    assert vehicle.basis_detail["camera"]["mount"] == "vehicle"
    # the better the pitch is known, the more the measured clearance counts against the record's
    weights = [e.basis_detail["clearance"]["measurement_weight"] for e in (unknown, vehicle, measured)]
    assert weights[0] < weights[1] < weights[2] < 0.5
    sc_v, sc_m = vehicle.basis_detail["size_class"]["scores"], measured.basis_detail["size_class"]["scores"]
    # the prior resolves it clearly; a measured pitch separates the classes more than the prior does
    assert sc_m[wrong] - sc_m[f"general/{right}"] > sc_v[wrong] - sc_v[f"general/{right}"] > 2.0


def test_no_prior_without_intrinsics_or_for_an_unknown_camera(parts_catalog, design_catalog):
    _, obs = _ambiguous(design_catalog)
    e = estimate_sign(obs, None, parts_catalog, design_catalog, None, config=SizingConfig.default())
    assert "pitch" not in e.basis_detail
    assert np.isfinite(e.board_width.value)


def test_the_photo_horizon_gives_the_pitch_an_unknown_mount_lacks(parts_catalog, design_catalog, monkeypatch):
    """The horizon (the road's vanishing point) found in the photo stands in for the pitch prior
    of a camera whose mount is not known; it is found once per photo when not given."""
    import signscale.size.estimate as est_mod
    from signscale.geometry.horizon import Horizon

    rec, obs = _ambiguous(design_catalog)
    cfg = SizingConfig.default()
    cam = replace(CAM, source="file")
    photo = np.full((CAM.height, CAM.width, 3), 90, np.uint8)  # blank: no vanishing point in it
    right = f"H{int(rec.char_height_mm)}"
    hz = Horizon(2.25, 0.3, (CAM.cx, CAM.cy + CAM.fy * math.tan(math.radians(2.25))), 14, 0.7, {"inliers": 14})
    given = estimate_sign(obs, cam, parts_catalog, design_catalog, photo, config=cfg, horizon=hz)
    assert given.size_class == right and given.basis_detail["pitch"]["source"] == "horizon"
    assert given.basis_detail["horizon"]["used"] and given.basis_detail["horizon"]["pitch_deg"] == 2.25
    assert abs(given.clearance.value - rec.clearance_m) < 0.1
    # found in the photo (none in a blank one): the board's tilt alone, as without the photo
    found = estimate_sign(obs, cam, parts_catalog, design_catalog, photo, config=cfg)
    assert found.basis_detail["horizon"] == {"found": False, "used": False}
    assert found.basis_detail["pitch"] == {"source": "board_tilt"} and found.size_class != right
    # given as "none found": not searched again
    monkeypatch.setattr(est_mod, "estimate_horizon", lambda *a: (_ for _ in ()).throw(AssertionError("searched")))
    none = estimate_sign(obs, cam, parts_catalog, design_catalog, photo, config=cfg, horizon=None)
    assert none.basis_detail["horizon"] == {"found": False, "used": False}
    # not used: a measured pitch in the camera, no intrinsics, or switched off
    for c, k in ((replace(cam, pitch_deg=2.25, pitch_sigma_deg=0.3), cfg), (replace(CAM, source="default"), cfg),
                 (cam, replace(cfg, horizon=False))):
        assert "horizon" not in estimate_sign(obs, c, parts_catalog, design_catalog, photo, config=k).basis_detail
    for c, img in ((cam, photo), (replace(CAM, source="default"), None)):  # refused, used or not
        try:
            estimate_sign(obs, c, parts_catalog, design_catalog, img, config=cfg, horizon="yes")
        except ValueError as e:
            assert "horizon must be" in str(e)
        else:
            raise AssertionError("a bad horizon argument was accepted")


def test_measure_structure_takes_elevation_and_column_length_along_plumb_lines(design_catalog):
    """With a pitch prior, :func:`measure_structure` measures the elevation and the column
    length on plumb lines: a keystoned quad (top corners 2 px in) leaves both near the truth;
    without a prior the column length is the homography's, which that keystone shortens."""
    from signscale.size.failsafe import measure_structure

    rec = _rec(design_catalog, "cantilever_l-gen-01")
    obs, _ = make_scene(rec, distance=30.0, lateral=-3.0, yaw=25.0, pitch=-4.0)
    col = next(p for p in obs.parts if p.part == "column")
    q = np.asarray(obs.board.quad, dtype=float).copy()
    q[0, 0] += 2.0
    q[1, 0] -= 2.0
    plane = rectify_board(q, CAM, (CAM.width, CAM.height))
    _, hs = perturbed_homographies(plane.quad_px, 0.3, 48, 0)
    cfg = SizingConfig.default()
    known = PitchPrior(4.0, 0.01, 0.0, "camera_pitch")
    s = measure_structure([col], plane, (CAM.width, CAM.height), True, cfg, hs, known)
    true_l = rec.column_length_m / rec.board_height_m
    true_e = (rec.clearance_m - 1.5) / rec.board_height_m
    assert math.exp(s.ratios["column_length"][0]) == pytest.approx(true_l, rel=0.005)
    assert s.elevation == pytest.approx(true_e, abs=0.02)
    no_prior = measure_structure([col], plane, (CAM.width, CAM.height), True, cfg, hs, None)
    assert math.exp(no_prior.ratios["column_length"][0]) < 0.97 * true_l
