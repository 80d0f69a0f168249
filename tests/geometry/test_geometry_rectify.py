"""Homography, rectification and PnP on exact projections of a board at known poses."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from signscale.geometry.camera import Camera
from signscale.geometry.homography import (HomographyError, UNIT_SQUARE, apply_homography, board_homography,
                                           estimate_homography)
from signscale.geometry.pnp import backproject_to_plane, board_object_points, board_pose
from signscale.geometry.quad import QuadError
from signscale.geometry.rectify import BoardGeometryError, focal_from_rectangle, rectify_board, warp_board_region

CAM = Camera(1266.417, 1266.417, 816.267, 491.507, 1600, 900, "truth")


def pose(yaw_deg, pitch_deg, t):
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    return cv2.Rodrigues(rx @ ry)[0].reshape(3), np.asarray(t, float)


def project_board(W, H, rvec, tvec, cam=CAM):
    px, _ = cv2.projectPoints(board_object_points(W, H), rvec, tvec, cam.K, None)
    return px.reshape(4, 2)


POSES = [  # (W, H, yaw, pitch, tvec)
    pytest.param(2.8, 2.2, 0.0, 0.0, (0.0, -1.0, 20.0), id="frontal"),
    pytest.param(2.8, 2.2, 25.0, 8.0, (3.0, -4.5, 30.0), id="yaw25-pitch8"),
    pytest.param(8.0, 2.8, -35.0, 3.0, (-6.0, -5.0, 60.0), id="gantry-far-yaw-35"),
    pytest.param(1.2, 1.2, 40.0, 15.0, (2.0, -1.0, 12.0), id="small-near-oblique"),
]


@pytest.mark.parametrize("src,dst", [
    pytest.param(UNIT_SQUARE, [[10, 20], [300, 35], [280, 260], [5, 240]], id="unit-to-quad"),
    pytest.param([[0, 0], [4, 0], [4, 3], [0, 3], [2, 1.5]], [[1, 1], [9, 2], [8, 7], [0, 6], [4.4, 3.9]], id="five-points"),
])
def test_homography_round_trip(src, dst):
    h = estimate_homography(src, dst)
    if len(src) == 4:
        assert np.allclose(apply_homography(h, src), dst, atol=1e-9)
    back = apply_homography(np.linalg.inv(h), apply_homography(h, src))
    assert np.allclose(back, src, atol=1e-9)


def test_board_homography_closed_form_is_the_dlt_solution():
    """The board homography (closed-form square-to-quad solve) is the normalised DLT's exact
    4-point solution: the same matrix and the same corners, on boards of every shape and place."""
    from signscale.geometry.quad import order_corners

    rng = np.random.default_rng(11)
    n = 0
    for _ in range(500):
        c, (w, h) = rng.uniform(-500, 3000, 2), rng.uniform(3, 900, 2)
        quad = c + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 * rng.uniform(0.3, 1.7, (4, 1))
        try:
            hb = board_homography(quad)
        except QuadError:
            continue
        q = order_corners(quad)
        hd = estimate_homography(UNIT_SQUARE, q)
        np.testing.assert_allclose(hb, hd, rtol=1e-7, atol=1e-9 * np.abs(hd).max())
        np.testing.assert_allclose(apply_homography(hb, UNIT_SQUARE), q, rtol=0, atol=1e-9 * np.abs(q).max())
        n += 1
    assert n > 400


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("far", [1e6, 1e12, 1e100, 1.3407807929942597e+154])
def test_closed_form_board_homography_is_normalised(far):
    """A corner far out (found by the property test at √(float max)): the closed form works on
    Hartley-normalised corners, so the homography still maps the corners, or it is refused."""
    quad = np.array([[11.0, 0.0], [23.0, 134.0], [0.0, far], [0.0, 108.0]])
    try:
        h = board_homography(quad)
    except (QuadError, HomographyError):
        with pytest.raises(BoardGeometryError):
            rectify_board(quad, None, (1280, 720), n_perturb=8)
        return
    assert np.all(np.isfinite(h))
    from signscale.geometry.quad import order_corners

    q = order_corners(quad)
    # this quad is ill-conditioned (one side 1e10 × the others): corners to 1e-6 of its size
    # (the normalised DLT is off by 1e-4 px on the small corners and 2e-6 of the size on the far one)
    np.testing.assert_allclose(apply_homography(h, UNIT_SQUARE), q, rtol=0, atol=1e-6 * np.abs(q).max())
    try:
        plane = rectify_board(quad, None, (1280, 720), n_perturb=8)
    except BoardGeometryError:
        return
    assert np.isfinite(plane.aspect) and plane.aspect > 0


@pytest.mark.parametrize("dst,exc", [
    pytest.param([[0, 0], [1, 1], [2, 2], [3, 3]], HomographyError, id="collinear"),
    pytest.param([[0, 0], [1, 0]], HomographyError, id="too-few"),
    pytest.param([[0, 0], [np.nan, 0], [1, 1], [0, 1]], HomographyError, id="nan"),
])
def test_homography_degenerate(dst, exc):
    with pytest.raises(exc):
        estimate_homography(UNIT_SQUARE[: len(dst)], dst)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow is what is being tested
def test_coordinates_at_the_float_limit_are_a_homography_error_not_a_crash():
    top = np.finfo(float).max  # overflows in the normalisation (found by the property test)
    quad = [[1461.2, -1736.3], [2655.6, -70.9], [top, 3907.7], [top, 3447.0]]
    with pytest.raises(HomographyError, match="too large to normalise"):
        estimate_homography(UNIT_SQUARE, quad)
    with pytest.raises(BoardGeometryError) as exc:
        rectify_board(quad, Camera.from_fov(1280, 720), (1280, 720), n_perturb=8)
    assert exc.value.reason == "invalid_board_quad"
    ok = [[100.0, 100.0], [500.0, 110.0], [490.0, 400.0], [110.0, 390.0]]  # a batch with it keeps the others
    from signscale.geometry.homography import board_homographies

    hs, good = board_homographies(np.array([ok, quad, ok]))
    assert list(good) == [True, False, True]
    np.testing.assert_array_equal(hs[0], board_homography(ok))
    np.testing.assert_array_equal(hs[2], board_homography(ok))


@pytest.mark.parametrize("quad", [
    pytest.param([[0, 0], [10, 10], [10, 0], [0, 10]], id="self-intersecting"),
    pytest.param([[0, 0], [10, 0], [3, 3], [0, 10]], id="non-convex"),
])
def test_board_homography_rejects_bad_quads(quad):
    with pytest.raises(QuadError):
        board_homography(quad)


@pytest.mark.parametrize("W,H,yaw,pitch,t", POSES)
def test_aspect_with_intrinsics_exact(W, H, yaw, pitch, t):
    rvec, tvec = pose(yaw, pitch, t)
    plane = rectify_board(project_board(W, H, rvec, tvec), CAM)
    assert plane.aspect_method == "intrinsics"
    assert plane.aspect == pytest.approx(W / H, rel=5e-3)
    assert plane.orthogonality < 1e-6


@pytest.mark.parametrize("W,H,yaw,pitch,t", POSES)
def test_pnp_distance_and_pose_exact(W, H, yaw, pitch, t):
    rvec, tvec = pose(yaw, pitch, t)
    p = board_pose(project_board(W, H, rvec, tvec), W, H, CAM)
    assert p.distance_m == pytest.approx(np.linalg.norm(tvec), rel=5e-3)
    assert np.allclose(p.tvec, tvec, atol=5e-3 * np.linalg.norm(tvec))
    assert p.reproj_rms_px < 1e-6


def test_backprojection_to_plane_recovers_board_points():
    rvec, tvec = pose(20, 5, (2.0, -3.0, 25.0))
    pts = np.array([[0.3, -0.2, 0.0], [-1.0, 0.9, 0.0], [4.0, 3.0, 0.0]])  # last one off the board, in its plane
    px, _ = cv2.projectPoints(pts, rvec, tvec, CAM.K, None)
    cam_pts, board_pts = backproject_to_plane(px.reshape(-1, 2), CAM, rvec, tvec)
    assert np.allclose(board_pts, pts, atol=1e-6)
    r = cv2.Rodrigues(rvec)[0]
    assert np.allclose(cam_pts[:, 2], (pts @ r.T + tvec)[:, 2], atol=1e-6)


CENTRED = Camera(1266.417, 1266.417, 800.0, 450.0, 1600, 900, "truth")


def test_focal_from_rectangle_when_well_conditioned():
    rvec, tvec = pose(35, 20, (2.0, -3.0, 15.0))
    quad = project_board(2.8, 2.2, rvec, tvec, CENTRED)
    h = board_homography(quad)
    assert focal_from_rectangle(h, CENTRED.cx, CENTRED.cy) == pytest.approx(CENTRED.fx, rel=1e-6)
    plane = rectify_board(quad, None, (CENTRED.width, CENTRED.height), corner_sigma_px=0.3)
    assert plane.aspect_method == "focal_from_rectangle"
    assert plane.focal_px == pytest.approx(CENTRED.fx, rel=5e-3)
    assert plane.aspect == pytest.approx(2.8 / 2.2, rel=5e-3)


def test_no_intrinsics_ill_conditioned_uses_documented_default():
    rvec, tvec = pose(10, 0, (1.0, 0.0, 30.0))  # no pitch: vertical edges stay parallel
    plane = rectify_board(project_board(2.8, 2.2, rvec, tvec), None, (CAM.width, CAM.height))
    assert plane.aspect_method == "default_fov"
    assert "focal_ill_conditioned" in plane.detail
    assert plane.aspect == pytest.approx(2.8 / 2.2, rel=0.02)
    assert plane.aspect_sigma > 0


@pytest.mark.parametrize("quad,reason", [
    pytest.param([[0, 0], [10, 10], [10, 0], [0, 10]], "invalid_board_quad", id="self-intersecting"),
    pytest.param([[0, 0], [2, 0], [2, 2], [0, 2]], "board_too_small", id="tiny"),
    pytest.param([[100, 100], [np.inf, 100], [200, 200], [100, 200]], "invalid_board_quad", id="non-finite"),
])
def test_rectify_degenerate(quad, reason):
    with pytest.raises(BoardGeometryError) as ei:
        rectify_board(quad, CAM)
    assert ei.value.reason == reason


def test_rectify_edge_on_board():
    rvec, tvec = pose(86, 0, (0.0, 0.0, 20.0))
    with pytest.raises(BoardGeometryError) as ei:
        rectify_board(project_board(2.8, 2.2, rvec, tvec), CAM)
    assert ei.value.reason == "board_edge_on"


def test_warp_board_region_puts_content_where_it_belongs():
    # a fronto-parallel texture (board 400 x 200 px) with a white square at u 0.25-0.5, v 0.25-0.75
    tex = np.zeros((200, 400, 3), np.uint8)
    tex[50:150, 100:200] = 255
    rvec, tvec = pose(25, 6, (0.5, -0.5, 12.0))
    quad = project_board(2.0, 1.0, rvec, tvec)
    m = cv2.getPerspectiveTransform(np.float32([[0, 0], [400, 0], [400, 200], [0, 200]]), np.float32(quad))
    img = cv2.warpPerspective(tex, m, (CAM.width, CAM.height), flags=cv2.INTER_LINEAR)
    plane = rectify_board(quad, CAM)
    crop, _ = warp_board_region(img, plane, (0.0, 0.0, 1.0, 1.0), 100.0)
    assert crop.shape[:2] == (100, 200)
    white = crop[..., 0] > 127
    ys, xs = np.nonzero(white)
    assert xs.min() == pytest.approx(50, abs=2) and xs.max() == pytest.approx(99, abs=2)
    assert ys.min() == pytest.approx(25, abs=2) and ys.max() == pytest.approx(74, abs=2)


def test_quad_sides_are_top_right_bottom_left():
    from signscale.geometry.quad import QuadError, quad_sides

    np.testing.assert_allclose(quad_sides([[0, 0], [4, 0], [4, 3], [0, 3]]), [4, 3, 4, 3])
    np.testing.assert_allclose(quad_sides([0, 0, 6, 0, 6, 8, 0, 8]), [6, 8, 6, 8])
    with pytest.raises(QuadError, match="4 corners"):
        quad_sides([[0, 0], [1, 0], [1, 1]])
