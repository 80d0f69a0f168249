"""Board-corner refinement: drawn boards with exact anti-aliasing, synthetic scenes, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from signscale.detect.corners import (RefineConfig, corners_from_lines, inset_quad, quad_lines, ransac_line,
                                      refine_board_quad)

W, H = 480, 320
SS = 8  # supersampling factor: area-averaged down-sampling gives exact pixel coverage
TRUE = np.array([[140.3, 92.6], [351.8, 104.1], [347.2, 221.7], [136.9, 212.4]])
BLUE, GREEN, WHITE = (156, 79, 29), (79, 125, 10), (240, 240, 240)


def _poly(img: np.ndarray, pts: np.ndarray, colour) -> None:
    """Fill a polygon given in annotation coordinates (pixel centres at +0.5) on the SS canvas."""
    p = np.round((np.asarray(pts, float) * SS - 0.5) * 16).astype(np.int32)
    cv2.fillPoly(img, [p], colour, cv2.LINE_8, 4)


def _board_to_image(quad: np.ndarray, bw: float, bh: float, pts: np.ndarray) -> np.ndarray:
    src = np.array([[0, 0], [bw, 0], [bw, bh], [0, bh]], np.float32)
    m = cv2.getPerspectiveTransform(src, np.asarray(quad, np.float32))
    return cv2.perspectiveTransform(np.asarray(pts, np.float32).reshape(-1, 1, 2), m).reshape(-1, 2)


def draw_scene(quad=TRUE, ground=BLUE, board=True, side=True, tree=False, building=True,
               arm_gap_px: float | None = None, arm_px: float = 5.0, arm_colour=(70, 66, 66)) -> np.ndarray:
    """A sky/building background and a guide board (rim, white border line, legend blocks).

    ``arm_gap_px``: a dark grey arm (``arm_px`` thick) runs along the top edge, this far above
    it, with sky in the gap, as a board hung below its arm (``arm_colour`` BGR).

    The board is drawn in its own frame (2000 × 1100 "mm") and mapped onto ``quad`` by the
    homography, on an 8× canvas that is area-averaged down to ``W × H``.
    """
    img = np.zeros((H * SS, W * SS, 3), np.uint8)
    sky = np.linspace(0, 1, H * SS)[:, None, None]
    img[:] = (np.array([228, 214, 200]) * (1 - sky) + np.array([205, 200, 192]) * sky).astype(np.uint8)
    if building:
        _poly(img, np.array([[0, 150], [110, 150], [110, H], [0, H]]), (120, 128, 140))
        _poly(img, np.array([[400, 60], [W, 60], [W, H], [400, H]]), (90, 95, 105))
    q = np.asarray(quad, float)
    if arm_gap_px is not None:
        d = (q[1] - q[0]) / np.linalg.norm(q[1] - q[0])
        up = np.array([d[1], -d[0]])  # the top edge's outward normal (board below it)
        a, b = q[0] - 30 * d + arm_gap_px * up, q[1] + 30 * d + arm_gap_px * up
        _poly(img, np.array([a, b, b + arm_px * up, a + arm_px * up]), arm_colour)
    if board:
        if side:  # board thickness: a grey strip below and right of the front face
            off = np.array([3.0, 2.0])
            _poly(img, np.array([q[1], q[1] + off, q[2] + off, q[3] + off, q[3], q[2]]), (110, 110, 112))
        bw, bh = 2000.0, 1100.0
        rim, line = 40.0, 55.0

        def rect(x1, y1, x2, y2, colour):
            _poly(img, _board_to_image(q, bw, bh, np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]])), colour)

        rect(0, 0, bw, bh, ground)
        rect(rim, rim, bw - rim, bh - rim, WHITE)
        rect(rim + line, rim + line, bw - rim - line, bh - rim - line, ground)
        for k in range(3):  # legend: text lines and an arrow shaft
            rect(300, 200 + 280 * k, 1300, 330 + 280 * k, WHITE)
        rect(1600, 250, 1720, 900, WHITE)
    if tree:  # dark foliage over the middle of the bottom edge
        cx, cy = (q[2] + q[3]) / 2
        cv2.circle(img, (int(cx * SS), int((cy + 4) * SS)), 22 * SS, (40, 85, 55), -1)
    return cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)


def _perturb(quad: np.ndarray, seed: int, lo: float = 2.0, hi: float = 6.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(lo, hi, 4), rng.uniform(0, 2 * np.pi, 4)
    return quad + np.column_stack([r * np.cos(a), r * np.sin(a)])


def _err(q: np.ndarray, truth: np.ndarray = TRUE) -> np.ndarray:
    return np.linalg.norm(np.asarray(q) - truth, axis=1)


def _night(img: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(3)
    out = img.astype(np.float32) * 0.22 + rng.normal(0, 2.0, img.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


# (id, image builder, max median corner error, max worst corner error) — every case must refine
REFINE_CASES = [
    ("clean-blue", lambda: draw_scene(), 0.5, 1.2),
    ("clean-green", lambda: draw_scene(ground=GREEN), 0.5, 1.2),
    ("no-side-face", lambda: draw_scene(side=False), 0.5, 1.2),
    ("occluded-bottom-edge", lambda: draw_scene(tree=True), 0.8, 2.0),
    ("blurred", lambda: cv2.GaussianBlur(draw_scene(), (0, 0), 1.5), 1.0, 1.5),
    ("night", lambda: _night(draw_scene()), 0.8, 1.6),
    ("jpeg-q75", lambda: cv2.imdecode(cv2.imencode(".jpg", draw_scene(), [cv2.IMWRITE_JPEG_QUALITY, 75])[1], 1),
     0.8, 1.2),
]


@pytest.mark.parametrize("build,max_median,max_worst", [c[1:] for c in REFINE_CASES], ids=[c[0] for c in REFINE_CASES])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refines_perturbed_corners(build, max_median, max_worst, seed):
    img = build()
    pred = _perturb(TRUE, seed)
    res = refine_board_quad(img, pred)
    assert res.status == "refined", res.reason
    e = _err(res.quad)
    assert np.median(e) <= max_median and e.max() <= max_worst, (e, _err(pred))
    assert np.allclose(res.shift_px, np.linalg.norm(res.quad - pred, axis=1))
    assert np.all(np.isfinite(res.residuals_px[[0, 1, 3]]))


def test_arm_above_board_is_not_its_edge():
    """A dark arm 8 px above the board, light sky in the gap: where the profiles' outer ends lie
    on the arm, the sky unmixes as legend colour (front face), and without the ground-colour
    test the top edge went onto the arm (as on the validation scenes, boards hung below their
    arm): here on 2 of the 3 starts."""
    img = draw_scene(arm_gap_px=8.0)
    on_arm = 0
    for seed in range(3):
        pred = _perturb(TRUE, seed)
        res = refine_board_quad(img, pred)
        assert res.status == "refined", res.reason
        e = _err(res.quad)
        assert e.max() <= 0.6, (seed, e, _err(pred))
        off = refine_board_quad(img, pred, config=RefineConfig(min_ground=0.0))
        on_arm += off.status == "refined" and _err(off.quad)[:2].min() > 7.0
    assert on_arm >= 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_thick_arm_close_above_board(seed):
    """A thick arm 4 px above the board: every profile's outer end is on the arm, so relative
    to that background the sky in the gap and the board are both "front face" and the board's
    edge is no rise of the front-face fraction at all; it is one of the ground fraction. Without
    the ground-colour test the top edge lies on the arm; with it alone, the top edge has too few
    points and keeps its predicted line; the rise of the ground fraction finds the edge."""
    img = draw_scene(arm_gap_px=4.0, arm_px=14.0)
    pred = _perturb(TRUE, seed)
    res = refine_board_quad(img, pred)
    assert res.status == "refined" and res.reason == "", res.reason
    assert _err(res.quad).max() <= 0.6, _err(res.quad)
    old = refine_board_quad(img, pred, config=RefineConfig(min_ground=0.0))
    assert _err(old.quad)[:2].min() > 3.0  # on the arm's lower side
    alone = refine_board_quad(img, pred, config=RefineConfig(ground_rise=False))
    assert "predicted line kept for top" in alone.reason


def test_coarse_keypoint_model_offsets():
    """Scaled + shifted + snapped to a 2.67 px grid, as a 480-px pose model on a 1280-px photo."""
    img = draw_scene()
    c = TRUE.mean(0)
    pred = (np.floor((c + (TRUE - c) * 1.03 + [2.5, -2.0]) / 2.67) + 0.5) * 2.67
    res = refine_board_quad(img, pred)
    assert res.status == "refined", res.reason
    assert np.median(_err(res.quad)) <= 0.5 < np.median(_err(pred))


def test_clipped_at_image_border():
    """The board runs off the left border: that edge keeps its predicted line, the others fit,
    and nothing is pulled onto the border."""
    true = TRUE - [150.0, 0.0]  # left corners at x ≈ −10
    img = draw_scene(quad=true, building=False)
    pred = _perturb(true, 5)
    pred[:, 0] = pred[:, 0].clip(0, W)  # the detector clips its keypoints to the image
    pred[[0, 3], 0] = 0.0
    res = refine_board_quad(img, pred)
    assert res.status == "refined", res.reason
    left = res.edges[3]
    assert left.status == "failed" and "left" in res.reason
    assert all(e.status == "fitted" for e in res.edges[:3])
    assert _err(res.quad[[1, 2]], true[[1, 2]]).max() <= 1.2
    assert np.all(res.quad[:, 0] >= 0)
    # the top/bottom lines are the true ones even where they leave the image
    for i in (0, 2):
        ln = res.edges[i].line
        d = np.abs(true @ ln[:2] - ln[2])
        assert d[[i, i + 1]].max() <= 1.0, d


KEPT_CASES = [
    ("no-board", lambda: draw_scene(board=False), TRUE),
    ("quad-on-sky", lambda: draw_scene(), np.array([[20.0, 10], [120, 12], [118, 70], [22, 66]])),
    ("black-image", lambda: np.zeros((H, W, 3), np.uint8), TRUE),
    ("tiny-quad", lambda: draw_scene(), np.array([[200.0, 150], [203, 150], [203, 152], [200, 152]])),
    ("quad-outside-image", lambda: draw_scene(), TRUE + [600.0, 0.0]),
]


@pytest.mark.parametrize("build,quad", [c[1:] for c in KEPT_CASES], ids=[c[0] for c in KEPT_CASES])
def test_keeps_input_without_a_board(build, quad):
    res = refine_board_quad(build(), quad)
    assert res.status == "kept" and res.reason
    assert np.allclose(res.quad, quad) and np.all(res.shift_px == 0)


BAD_INPUT = [
    ("image-not-array", [[1, 2]], TRUE, {}, "image array"),
    ("image-float", np.zeros((10, 10, 3), np.float32), TRUE, {}, "uint8"),
    ("image-4-channels", np.zeros((10, 10, 4), np.uint8), TRUE, {}, "shape"),
    ("quad-3-points", np.zeros((10, 10, 3), np.uint8), TRUE[:3], {}, "(4, 2)"),
    ("quad-nan", np.zeros((10, 10, 3), np.uint8), np.where(np.eye(4, 2) > 0, np.nan, TRUE), {}, "non-finite"),
    ("search-zero", np.zeros((10, 10, 3), np.uint8), TRUE, {"search_px": 0}, "search_px"),
]


@pytest.mark.parametrize("img,quad,kw,match", [c[1:] for c in BAD_INPUT], ids=[c[0] for c in BAD_INPUT])
def test_bad_input_raises(img, quad, kw, match):
    with pytest.raises(ValueError, match=match):
        refine_board_quad(img, quad, **kw)


def test_grey_image_and_corner_order_accepted():
    img = cv2.cvtColor(draw_scene(), cv2.COLOR_BGR2GRAY)
    pred = _perturb(TRUE, 0)
    res = refine_board_quad(img, pred[::-1])  # counter-clockwise order is canonicalised
    assert np.allclose(res.input_quad, np.roll(pred[::-1], -int(np.argmin(pred[::-1].sum(1))), axis=0)) or \
        np.allclose(res.input_quad[0], pred[0])
    assert res.status in ("refined", "kept")


def test_geometry_helpers():
    lines = quad_lines(TRUE)
    assert np.allclose(corners_from_lines(lines), TRUE)
    inner = inset_quad(TRUE, 5.0)
    assert np.allclose(np.abs(inner @ lines[:, :2].T - lines[:, 2]).min(axis=0), 5.0)
    rng = np.random.default_rng(0)
    x = np.linspace(0, 50, 40)
    pts = np.column_stack([x, 0.2 * x + 3 + rng.normal(0, 0.1, 40)])
    pts[::5, 1] += 8  # 20 % gross outliers
    line, inl = ransac_line(pts, 1.0, rng)
    assert inl.sum() == 32 and not inl[::5].any()
    assert abs(abs(line[1]) / np.hypot(*line[:2]) - 1 / np.hypot(1, 0.2)) < 1e-2


def test_disabled_second_pass_and_config_search():
    img = draw_scene()
    pred = _perturb(TRUE, 1)
    one = refine_board_quad(img, pred, config=RefineConfig(second_pass=False))
    assert one.status == "refined" and one.passes == 1
    narrow = refine_board_quad(img, pred, search_px=1.0)  # corners 2–6 px off: band too narrow
    assert narrow.search_px == 1.0
    assert narrow.status == "kept" or np.median(_err(narrow.quad)) < np.median(_err(pred))


# ---------------------------------------------------------------- synthetic scenes


@pytest.fixture(scope="module")
def synth_scenes():
    from signscale.catalogs import load_design_catalog, load_parts_catalog
    from signscale.synth.params import SceneConfig
    from signscale.synth.scene import render_scene

    recs, parts = load_design_catalog(), load_parts_catalog()
    cfg = SceneConfig(width=1280, height=720, nuisances=True)
    return [render_scene(7, i, recs, parts, cfg) for i in range(8)]


def test_synthetic_scenes_improve(synth_scenes):
    """On rendered 1280 × 720 scenes, 2–6 px perturbations of the exact front-face corners of
    un-occluded boards get much smaller, and refinement rarely makes a corner worse."""
    before, after = [], []
    rng = np.random.default_rng(0)
    for res in synth_scenes:
        for p in res.annotation.parts:
            if p.part != "board" or p.occluded:
                continue
            for _ in range(2):
                pred = _perturb(p.quad, int(rng.integers(1 << 30)))
                out = refine_board_quad(res.image, pred)
                before += _err(pred, p.quad).tolist()
                after += _err(out.quad, p.quad).tolist()
    before, after = np.array(before), np.array(after)
    assert len(before) >= 40
    assert np.median(after) <= 0.45 * np.median(before), (np.median(before), np.median(after))
    assert np.mean(after > before + 1.0) <= 0.15


# ---------------------------------------------------------------- two-stage integration


class _SceneStub:
    """Detector.predict() stand-in returning one board with fixed corner keypoints."""

    imgsz = (64, 64)

    def __init__(self, keypoints):
        from signscale.detect.onnx import Detection

        kp = np.asarray(keypoints, float)
        box = np.r_[kp.min(0), kp.max(0)]
        self.dets = [Detection("board", 0, 0.9, box, kp, np.ones(4))]

    def predict(self, image, conf=0.25, iou=0.7):
        return list(self.dets)


@pytest.mark.parametrize("refine,scene,expect", [
    (True, "board", "refined"),
    (False, "board", "keypoints"),
    (True, "no-board", "keypoints"),
], ids=["refined", "disabled", "rejected-keeps-keypoints"])
def test_detect_sign_parts_applies_refinement(refine, scene, expect):
    from signscale.detect.onnx import TwoStageConfig, detect_sign_parts

    img = draw_scene(board=scene == "board")
    pred = _perturb(TRUE, 4)
    signs = detect_sign_parts(img, _SceneStub(pred), None, TwoStageConfig(refine_corners=refine))
    attrs = signs[0].board.attributes
    assert attrs["quad_source"] == expect
    if expect == "refined":
        assert np.median(_err(signs[0].board.quad)) < 0.6 * np.median(_err(pred))
        assert np.allclose(attrs["corner_shift_px"], np.linalg.norm(signs[0].board.quad - pred, axis=1), atol=1e-3)
        assert np.allclose(attrs["quad_predicted"], pred)
    else:
        assert np.allclose(signs[0].board.quad, pred)
        assert ("refine_status" in attrs) == refine
        if refine:
            assert attrs["refine_status"] == "kept" and attrs["refine_reason"]


#: A board seen under strong perspective: its sides sheared by 70 px over its width.
SHEARED = np.array([[150.4, 60.2], [340.7, 130.6], [335.1, 250.3], [145.6, 171.8]])


def test_sheared_board_refines_from_its_colour_region():
    """Keypoints as bad as the shipped pose model's under strong perspective (the box's corners,
    tens of px off a sheared board's): neither the box nor the keypoints refine (a corner would
    move too far), the colour region's quad does, and the pipeline says it started there."""
    from signscale.detect.corners import region_quad
    from signscale.detect.onnx import TwoStageConfig, detect_sign_parts

    img = draw_scene(quad=SHEARED)
    box_corners = np.array([[SHEARED[:, 0].min(), SHEARED[:, 1].min()], [SHEARED[:, 0].max(), SHEARED[:, 1].min()],
                            [SHEARED[:, 0].max(), SHEARED[:, 1].max()], [SHEARED[:, 0].min(), SHEARED[:, 1].max()]])
    assert _err(box_corners, SHEARED).max() > 70
    assert refine_board_quad(img, box_corners).status == "kept"
    start = region_quad(img, np.r_[box_corners.min(0), box_corners.max(0)])
    assert start is not None and _err(start, SHEARED).max() < 4.0, start
    signs = detect_sign_parts(img, _SceneStub(box_corners), None, TwoStageConfig())
    attrs = signs[0].board.attributes
    assert attrs["quad_source"] == "refined" and attrs["refine_start"] == "region"
    assert _err(signs[0].board.quad, SHEARED).max() < 1.0, _err(signs[0].board.quad, SHEARED)
    np.testing.assert_allclose(attrs["quad_predicted"], start)


def test_region_quad_needs_a_board():
    from signscale.detect.corners import region_quad

    img = draw_scene(board=False)
    box = np.r_[TRUE.min(0), TRUE.max(0)]
    q = region_quad(img, box)
    assert q is None or refine_board_quad(img, q).status == "kept"
    assert region_quad(img, [10, 10, 12, 12]) is None  # a box too small to search


# ---------------------------------------------------------------- a board hung below its arm

#: A galvanised arm's grey, as the scenes render it (colour distance from the blue ground 0.5 of
#: the ground–legend distance; the dark grey of ``draw_scene``'s default arm is 0.34).
ARM_GREY = (150, 150, 150)
#: A board seen level (its top edge horizontal), as the boards hung below an arm in the scenes.
LEVEL = np.array([[140.3, 98.4], [351.8, 98.4], [347.2, 221.7], [136.9, 212.4]])


def _top_on_arm(gap: float, arm_px: float) -> np.ndarray:
    """LEVEL with its top edge moved up by ``gap + arm_px`` along the left and right edges: the
    quad the refinement gives when it takes the arm's top for the board's rim."""
    q = LEVEL.copy()
    for top, bottom in ((0, 3), (1, 2)):
        d = (q[top] - q[bottom]) / np.linalg.norm(q[top] - q[bottom])
        q[top] = LEVEL[top] + (gap + arm_px) * d / abs(d[1])
    return q


def _arm_box(gap: float, arm_px: float, loose: float = 1.0) -> list[float]:
    d = (LEVEL[1] - LEVEL[0]) / np.linalg.norm(LEVEL[1] - LEVEL[0])
    up = np.array([d[1], -d[0]])
    a, b = LEVEL[0] - 30 * d + gap * up, LEVEL[1] + 30 * d + gap * up
    pts = np.array([a, b, b + arm_px * up, a + arm_px * up])
    return [*(pts.min(0) - loose), *(pts.max(0) + loose)]


@pytest.mark.parametrize("gap,arm_px", [(2.0, 5.0), (3.0, 7.0), (1.5, 4.0)])
def test_top_below_arm_moves_the_top_edge_onto_the_board(gap, arm_px):
    """A quad whose top edge lies on the arm's top (the refinement's known miss) comes back to
    the board's top edge, within a pixel, its bottom corners unchanged."""
    from signscale.detect.corners import top_below_arm

    img = draw_scene(LEVEL, arm_gap_px=gap, arm_px=arm_px, arm_colour=ARM_GREY)
    on_arm = _top_on_arm(gap, arm_px)
    assert _err(on_arm, LEVEL)[:2].min() > 5.0
    got = top_below_arm(img, on_arm, [_arm_box(gap, arm_px)])
    assert got is not None
    quad, detail = got
    assert _err(quad, LEVEL)[:2].max() <= 1.0, _err(quad, LEVEL)
    assert np.allclose(quad[2:], on_arm[2:])
    assert detail["shift_px"] == pytest.approx(gap + arm_px, abs=1.0)
    assert detail["level_above"] >= 0.45 and detail["profiles"] >= 8


def test_top_below_arm_leaves_a_right_quad():
    """The quad's top edge already on the board, or an arm box the quad's top does not reach
    into, or no arm: nothing changes."""
    from signscale.detect.corners import top_below_arm

    img = draw_scene(LEVEL, arm_gap_px=2.0, arm_px=5.0, arm_colour=ARM_GREY)
    assert top_below_arm(img, LEVEL, [_arm_box(2.0, 5.0)]) is None
    assert top_below_arm(img, _top_on_arm(2.0, 5.0), []) is None
    assert top_below_arm(img, _top_on_arm(2.0, 5.0), [[0.0, 0.0, 30.0, 10.0]]) is None  # not over the board
    # a dark arm, close to the blue ground in colour, is not told from the board's rim: the quad stays
    dark = draw_scene(LEVEL, arm_gap_px=2.0, arm_px=5.0)
    assert top_below_arm(dark, _top_on_arm(2.0, 5.0), [_arm_box(2.0, 5.0)]) is None


def test_top_below_arm_not_for_a_board_in_front_of_its_arm():
    """A board drawn over its arm (the arm behind its top rows): the arm's box reaches into the
    board, but the rows above the box's bottom are board colour (its rim), so the top edge
    stays; and a tall box (an arm's loose box, not a pipe seen from the side) is not used."""
    from signscale.detect.corners import top_below_arm

    img = draw_scene(LEVEL, arm_gap_px=-6.0, arm_px=5.0, arm_colour=ARM_GREY)  # the arm hidden behind the board's top
    assert top_below_arm(img, LEVEL, [_arm_box(-6.0, 5.0)]) is None
    img = draw_scene(LEVEL, arm_gap_px=2.0, arm_px=5.0, arm_colour=ARM_GREY)
    tall = _arm_box(2.0, 5.0)
    tall[1] -= 55.0  # 62 px: over 0.4 board heights
    assert top_below_arm(img, _top_on_arm(2.0, 5.0), [tall]) is None


def test_detect_sign_parts_moves_a_top_edge_off_the_arm(monkeypatch):
    """The two-stage detection applies :func:`top_below_arm` with the sign's arm boxes (here the
    scene model's, no structure model) after the refinement, and records it; with ``arm_top``
    off, or without the refinement, the quad stays on the arm. The refinement is made to keep
    its input (as on the scenes where it took the arm for the rim: here it finds the board)."""
    import signscale.detect.corners as corners
    from signscale.detect.onnx import Detection, TwoStageConfig, detect_sign_parts

    real = corners.refine_board_quad
    monkeypatch.setattr(corners, "refine_board_quad", lambda image, q, **kw: real(np.zeros_like(image), q, **kw))
    img = draw_scene(LEVEL, arm_gap_px=2.0, arm_px=5.0, arm_colour=ARM_GREY)
    on_arm = _top_on_arm(2.0, 5.0)
    stub = _SceneStub(on_arm)
    stub.dets.append(Detection("arm", 2, 0.8, np.array(_arm_box(2.0, 5.0)), None, None))
    board = detect_sign_parts(img, stub, None, TwoStageConfig())[0].board
    assert board.attributes["refine_status"] == "kept"
    assert board.attributes["top_below_arm"]["shift_px"] == pytest.approx(7.0, abs=1.0)
    assert _err(board.quad, LEVEL)[:2].max() <= 1.0, _err(board.quad, LEVEL)
    assert np.allclose(board.attributes["quad_before_arm"], on_arm)
    for cfg in (TwoStageConfig(arm_top=False), TwoStageConfig(refine_corners=False)):
        other = detect_sign_parts(img, stub, None, cfg)[0].board
        assert "top_below_arm" not in other.attributes and np.allclose(other.quad, on_arm)


def test_top_below_arm_degenerate_quads():
    """Quads that are no board (collapsed, not finite, wrong shape) give None, not an error."""
    from signscale.detect.corners import top_below_arm

    img = draw_scene(LEVEL, arm_gap_px=2.0, arm_px=5.0, arm_colour=ARM_GREY)
    box = [_arm_box(2.0, 5.0)]
    assert top_below_arm(img, np.zeros((4, 2)), box) is None
    assert top_below_arm(img, np.full((4, 2), np.nan), box) is None
    assert top_below_arm(img, np.zeros((3, 2)), box) is None
    assert top_below_arm(img, [[10, 10], [20, 10], [30, 10], [40, 10]], box) is None
