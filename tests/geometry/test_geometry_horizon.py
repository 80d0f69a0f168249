"""The camera pitch from the road's vanishing point, on exact projections of a road scene."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from signscale.geometry.camera import Camera
from signscale.geometry.horizon import Horizon, estimate_horizon
from signscale.size.config import PitchPrior, SizingConfig, with_horizon

CAM = Camera(1100.0, 1100.0, 640.0, 360.0, 1280, 720, "truth")

#: lines along the road (x, y in metres; y down, camera 1.5 m above the road): road edges, lane
#: markings, kerbs and facade lines on both sides
ROAD_LINES = [(-5.25, 1.5), (-1.75, 1.5), (1.75, 1.5), (5.25, 1.5), (-7.0, 1.3), (7.0, 1.3),
              (-9.0, -2.0), (-9.0, -6.0), (9.0, -2.5), (9.0, -7.0)]


def road_photo(pitch_deg: float, yaw_deg: float = 0.0, lines=ROAD_LINES, cam: Camera = CAM) -> np.ndarray:
    """A grey photo of lines parallel to the road, seen by a camera pitched up by ``pitch_deg``
    (no roll), turned ``yaw_deg`` off the road's direction."""
    p, y = math.radians(pitch_deg), math.radians(yaw_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]])
    ry = np.array([[math.cos(y), 0, -math.sin(y)], [0, 1, 0], [math.sin(y), 0, math.cos(y)]])
    rvec = cv2.Rodrigues(rx @ ry)[0]
    img = np.full((cam.height, cam.width, 3), 110, np.uint8)
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    z = np.geomspace(4.0, 400.0, 80)
    for x0, y0 in lines:
        pts = np.c_[np.full_like(z, x0), np.full_like(z, y0), z]
        px, _ = cv2.projectPoints(pts, rvec, np.zeros(3), cam.K, None)
        cv2.polylines(img, [np.round(px.reshape(-1, 1, 2) * 16).astype(np.int32)], False, (235, 235, 235), 4,
                      cv2.LINE_AA, shift=4)
    return img


@pytest.mark.parametrize("pitch", [2.0, -3.0, 10.0])
def test_pitch_from_the_vanishing_point(pitch):
    hz = estimate_horizon(road_photo(pitch), CAM)
    assert hz is not None
    assert hz.pitch_deg == pytest.approx(pitch, abs=0.3)
    # the vanishing point of the road ahead: on the principal column, on the horizon
    assert hz.vp_px[0] == pytest.approx(CAM.cx, abs=15)
    assert hz.vp_px[1] == pytest.approx(CAM.cy + CAM.fy * math.tan(math.radians(pitch)), abs=6)
    assert hz.detail["fit_sigma_deg"] < 0.1 and hz.n_inliers >= 6  # exact lines: the fit's own σ is tiny


def test_yawed_camera_keeps_the_pitch():
    # looking 15 degrees off the road: the vanishing point moves sideways, not up or down
    hz = estimate_horizon(road_photo(4.0, yaw_deg=15.0), CAM)
    assert hz is not None
    assert hz.vp_px[0] == pytest.approx(CAM.cx - CAM.fx * math.tan(math.radians(15.0)) / math.cos(math.radians(4.0)),
                                        abs=20)
    assert hz.pitch_deg == pytest.approx(4.0, abs=0.3)


def warning_triangle() -> np.ndarray:
    """A close-up of a sign against a wall: a triangle (white rim, blue face) whose oblique sides
    meet at its apex: lines from both sides meeting in one point, but two directions only."""
    img = np.full((720, 1280, 3), 120, np.uint8)
    apex = np.array([640.0, 150.0])
    for k, colour in ((1.0, (240, 240, 240)), (0.8, (200, 90, 30)), (0.55, (240, 240, 240))):
        pts = apex + k * np.array([[0.0, 0.0], [260.0, 450.0], [-260.0, 450.0]])  # sides through the apex
        cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], colour, cv2.LINE_AA, shift=4)
    return img


@pytest.mark.parametrize("case", ["blank", "noise", "one-side", "tiny", "triangle"])
def test_no_clear_vanishing_point_gives_none(case):
    rng = np.random.default_rng(1)
    img = {"blank": np.full((720, 1280, 3), 90, np.uint8),
           "noise": rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8),
           # lines converging from the left only: one family does not fix a point
           "one-side": road_photo(2.0, lines=[(-5.25, 1.5), (-1.75, 1.5), (-7.0, 1.3), (-9.0, -2.0), (-9.0, -6.0)]),
           "tiny": np.zeros((8, 8, 3), np.uint8), "triangle": warning_triangle()}[case]
    assert estimate_horizon(img, CAM) is None


LEFT_LINES = [(-5.25, 1.5), (-1.75, 1.5), (-7.0, 1.3), (-9.0, -2.0), (-9.0, -6.0)]


def test_one_line_on_the_far_side_is_enough_when_the_lines_fan_out():
    """A street seen from near its left edge: five lines fanning out on the left, one on the
    right (``horizon.LOPSIDED_MIN_SIDE``); found, at the right pitch. With the right line but
    fewer directions on the left it is not (one object's edges may meet that way)."""
    import signscale.geometry.horizon as horizon

    img = road_photo(3.0, lines=LEFT_LINES + [(1.75, 1.5)])
    hz = estimate_horizon(img, CAM)
    assert hz is not None and min(hz.detail["sides"]) == 1
    assert hz.detail["directions"] >= horizon.LOPSIDED_MIN_DIRECTIONS
    assert hz.pitch_deg == pytest.approx(3.0, abs=0.3)
    few = road_photo(3.0, lines=[(-5.25, 1.5), (-9.0, -2.0), (-9.0, -6.0), (1.75, 1.5)])
    assert estimate_horizon(few, CAM) is None


def _hz(pitch, sigma=0.4, x=640.0):
    return Horizon(pitch, sigma, (x, 360.0), 12, 0.6, {"inliers": 12})


def test_with_horizon_combines_keeps_or_rejects():
    cfg = SizingConfig()
    veh = PitchPrior(2.25, 2.3, 0.92, "vehicle_prior")
    # no horizon: the prior as it is
    assert with_horizon(veh, None, CAM, cfg) == (veh, {"found": False, "used": False})
    # consistent: inverse-variance combination, mostly the horizon
    got, d = with_horizon(veh, _hz(3.0), CAM, cfg)
    w = (1 / 0.4 ** 2) / (1 / 0.4 ** 2 + 1 / 2.3 ** 2)
    assert got.source == "horizon+vehicle_prior" and d["used"] and d["weight"] == pytest.approx(w, abs=1e-3)
    assert got.pitch_deg == pytest.approx(w * 3.0 + (1 - w) * 2.25)
    assert got.sigma_deg < 0.4 and got.roll_sigma_deg == 0.92
    # a vanishing point off the image centre: the roll's share widens the horizon's sigma
    _, d_off = with_horizon(veh, _hz(3.0, x=1240.0), CAM, cfg)
    assert d_off["sigma_deg"] > d["sigma_deg"]
    # 10 degrees off a 2.3 degree prior: a false horizon, the prior stays
    got, d = with_horizon(veh, _hz(12.5), CAM, cfg)
    assert got is veh and not d["used"] and "vehicle_prior" in d["reason"]
    # no mount prior: the horizon alone (roll of a hand-held camera)
    got, d = with_horizon(None, _hz(-1.0), CAM, cfg)
    assert got.source == "horizon" and got.pitch_deg == -1.0 and got.roll_sigma_deg == cfg.handheld_roll_sigma_deg
    # a measured pitch of the camera file wins
    meas = PitchPrior(1.0, 0.2, 0.92, "camera_pitch")
    got, d = with_horizon(meas, _hz(3.0), CAM, cfg)
    assert got is meas and not d["used"]


@pytest.mark.parametrize("kind", ["grey", "one-channel", "bgra", "float01", "float255", "uint16"])
def test_other_image_types_give_the_same_pitch(kind):
    img = road_photo(3.0)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    other = {"grey": grey, "one-channel": grey[:, :, None], "bgra": cv2.cvtColor(img, cv2.COLOR_BGR2BGRA),
             "float01": img.astype(np.float32) / 255.0, "float255": img.astype(np.float64),
             "uint16": img.astype(np.uint16) * 257}[kind]
    hz = estimate_horizon(other, CAM)
    assert hz is not None and hz.pitch_deg == pytest.approx(3.0, abs=0.3)


@pytest.mark.parametrize("shape,dtype", [((16, 20000, 3), np.uint8), ((20000, 16, 3), np.uint8), ((720, 1280, 2), np.uint8),
                                         ((720, 1280, 3), np.float32), ((0, 0, 3), np.uint8), ((720, 1280), bool)],
                         ids=["very-wide", "very-tall", "two-channels", "nan-float", "empty", "bool"])
def test_odd_images_give_none_or_a_horizon_never_an_error(shape, dtype):
    img = np.zeros(shape, dtype)
    if dtype == np.float32 and img.size:
        img[::7] = np.nan
        img[1::7] = np.inf
    assert estimate_horizon(img, CAM) is None


def plumb_photo(pitch_deg: float, roll_deg: float = 0.0, cam: Camera = CAM, n: int = 14) -> np.ndarray:
    """A grey photo of vertical edges only (building corners, poles: 3 to 20 m up, 8 to 40 m
    ahead, spread across the view), seen by a camera pitched up by ``pitch_deg`` and rolled by
    ``roll_deg``: no road lines, so only the verticals give the pitch."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    rvec = cv2.Rodrigues(rz @ rx)[0]
    img = np.full((cam.height, cam.width, 3), 120, np.uint8)
    rng = np.random.default_rng(3)
    img = np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)
    for k in range(n):
        z = 8.0 + 32.0 * k / (n - 1)
        x = (-1) ** k * (2.0 + 0.35 * z * (k % 5) / 4)
        pts = np.array([[x, 1.5, z], [x, 1.5 - 20.0, z]])  # from the road (camera 1.5 m up) to 20 m up
        px, _ = cv2.projectPoints(pts, rvec, np.zeros(3), cam.K, None)
        cv2.line(img, *[tuple(int(round(v * 16)) for v in q) for q in px.reshape(-1, 2)], (230, 230, 230), 3,
                 cv2.LINE_AA, shift=4)
    return img


@pytest.mark.parametrize("pitch,roll", [(12.0, 0.0), (20.0, 4.0), (3.0, -3.0), (0.0, 0.0)])  # level: a point at infinity
def test_pitch_from_the_verticals_whatever_the_roll(pitch, roll):
    """Plumb lines alone give the pitch (and the roll): the photo's verticals meet in the image of
    the world's up direction; ``vp_px`` is on the principal column (no roll share)."""
    hz = estimate_horizon(plumb_photo(pitch, roll), CAM)
    assert hz is not None and hz.detail["source"] == "verticals"
    assert hz.pitch_deg == pytest.approx(pitch, abs=0.3)
    # the camera turned by +roll about its axis: the world's up leans the other way in the photo
    assert hz.detail["roll_deg"] == pytest.approx(-roll, abs=0.5)
    assert hz.vp_px[0] == CAM.cx
    assert hz.sigma_deg == pytest.approx(horizon_module().VERTICAL_MODEL_SIGMA_DEG)


def horizon_module():
    import signscale.geometry.horizon as horizon

    return horizon


def test_road_and_verticals_combined_or_the_verticals_rejected():
    """Both found and agreeing: combined by inverse variance (σ below either); far apart (a road
    photo under verticals drawn for another pitch): the road's pitch is kept and the verticals'
    rejection recorded."""
    road, plumb = road_photo(10.0), plumb_photo(10.0)
    both = estimate_horizon(np.maximum(road, plumb), CAM)
    only_road = estimate_horizon(road, CAM)
    assert both.detail["source"] == "road+verticals"
    assert both.pitch_deg == pytest.approx(10.0, abs=0.3)
    assert both.sigma_deg < min(only_road.sigma_deg, horizon_module().VERTICAL_MODEL_SIGMA_DEG)
    clash = estimate_horizon(np.maximum(road, plumb_photo(22.0)), CAM)
    assert clash.detail["source"] == "road" and "verticals_rejected" in clash.detail
    assert clash.pitch_deg == pytest.approx(only_road.pitch_deg, abs=0.05)
    assert only_road.detail["source"] == "road"


def test_verticals_exactly_parallel_meet_at_infinity():
    """Exactly vertical segments (a level camera): their point is at infinity, (0, 1, 0); the
    pitch is 0 and the roll 0, not a failure."""
    from signscale.geometry.horizon import vertical_pitch

    xs = np.linspace(100.0, 1180.0, 12)
    seg = np.c_[xs, np.full(12, 100.0), xs, np.full(12, 600.0)]
    hz = vertical_pitch(seg, CAM)
    assert hz is not None
    assert hz.pitch_deg == pytest.approx(0.0, abs=1e-6) and hz.detail["roll_deg"] == pytest.approx(0.0, abs=1e-6)
    assert hz.detail["inliers"] == 12
