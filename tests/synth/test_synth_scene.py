"""Geometry checks of rendered synthetic scenes: every annotation matches what is drawn."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from signscale.catalogs import load_design_catalog, load_parts_catalog
from signscale.synth.layout import part_sizes, rasterize
from signscale.synth.params import SceneConfig
from signscale.synth.scene import SceneError, render_scene

W, H = 640, 360
N_SCENES = 6


@pytest.fixture(scope="module")
def catalogs():
    return load_design_catalog(), load_parts_catalog()


@pytest.fixture(scope="module")
def clean_scenes(catalogs):
    recs, parts = catalogs
    cfg = SceneConfig(width=W, height=H, nuisances=False)
    return [render_scene(11, i, recs, parts, cfg, debug=True) for i in range(N_SCENES)]


def _inside_mask(quad: np.ndarray, shape, grow: int) -> np.ndarray:
    """Pixels whose centre lies inside ``quad``, dilated (grow > 0) or eroded by ``|grow|`` px."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round((np.asarray(quad) - 0.5) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    if grow:
        k = np.ones((2 * abs(grow) + 1, 2 * abs(grow) + 1), np.uint8)
        m = cv2.dilate(m, k) if grow > 0 else cv2.erode(m, k)
    return m.astype(bool)


def test_truth_reprojects_to_board_corners(clean_scenes):
    for res in clean_scenes:
        boards = {p.sign_id: p for p in res.annotation.parts if p.part == "board"}
        assert len(boards) == len(res.truth)
        for t in res.truth:
            K = np.array([[t["fx"], 0, t["cx"]], [0, t["fy"], t["cy"]], [0, 0, 1]])
            w, h = t["board_width_m"] / 2, t["board_height_m"] / 2
            obj = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], float)
            px, _ = cv2.projectPoints(obj, np.array(t["rvec"]), np.array(t["tvec"]), K, None)
            err = np.abs(px.reshape(4, 2) - boards[t["sign_id"]].quad).max()
            assert err < 1.0, (t["sign_id"], err)
            assert math.isclose(t["distance_m"], float(np.linalg.norm(t["tvec"])), rel_tol=1e-9)
            assert 10.0 - 1e-6 <= t["distance_m"] <= 110.0


def test_image_quads_enclose_their_pixels(clean_scenes):
    checked = 0
    for res in clean_scenes:
        by_id = {p.part_id: p for p in res.annotation.parts}
        for oid, pid in res.object_parts.items():
            pix = res.ids == oid
            if pid not in by_id:  # not annotated: must then be invisible
                assert pix.sum() == 0, pid
                continue
            outside = pix & ~_inside_mask(by_id[pid].quad, pix.shape, 1)
            assert outside.sum() <= max(2, 0.01 * pix.sum()), (res.annotation.image, pid, int(outside.sum()))
            checked += 1
    assert checked >= N_SCENES * 2


def test_board_colour_inside_board_quad(clean_scenes):
    for res in clean_scenes:
        hsv = cv2.cvtColor(res.image, cv2.COLOR_BGR2HSV)
        for sign, p in zip(res.signs, [q for q in res.annotation.parts if q.part == "board"]):
            inner = _inside_mask(p.quad, res.image.shape[:2], -2)
            if inner.sum() < 30:
                continue
            ground = np.array(sign.layout.palette["ground"], np.uint8)[None, None]
            g_hue = int(cv2.cvtColor(ground, cv2.COLOR_BGR2HSV)[0, 0, 0])
            hue = hsv[..., 0][inner].astype(int)
            sat = hsv[..., 1][inner]
            close = (np.abs(hue - g_hue) <= 10) & (sat > 60)
            assert close.mean() > 0.3, (res.annotation.image, close.mean())


def test_board_part_boxes_enclose_their_ink(clean_scenes):
    for res in clean_scenes:
        for sign in res.signs:
            lay, lab = sign.layout, sign.labels
            s = lab.shape[1] / lay.width_mm
            for k, part in enumerate(lay.parts):
                ys, xs = np.nonzero(lab == k + 1)
                if not len(xs):
                    continue
                x1, y1, x2, y2 = (v * s for v in part.box)
                tol = 2.0
                below = 0.3 * part.height_mm * s if part.attributes.get("script") == "latin" else 0.0
                assert xs.min() + 0.5 >= x1 - tol and xs.max() + 0.5 <= x2 + tol, (part.part, k)
                assert ys.min() + 0.5 >= y1 - tol and ys.max() + 0.5 <= y2 + tol + below, (part.part, k)


def test_reference_part_sizes_follow_the_catalog(clean_scenes, catalogs):
    _, parts = catalogs
    n_arrows = 0
    for res in clean_scenes:
        for sign in res.signs:
            lay = sign.layout
            sz = part_sizes(parts, lay.road_class, lay.sizes.char_height_mm)
            assert sz.sources["shaft_width"].startswith("catalog:")
            s = 10.0 / sz.shaft_width_mm  # re-rasterise so the stroke is 10 texels wide
            _, labels = rasterize(lay, s, with_labels=True)
            for k, p in enumerate(lay.parts):
                if p.part == "text_line":
                    want = sz.char_height_mm * (0.5 if p.attributes["script"] == "latin" else 1.0)
                    assert p.height_mm == pytest.approx(want, abs=1e-6)
                elif p.part == "route_shield":
                    assert (p.width_mm, p.height_mm) == pytest.approx((sz.shield_width_mm, sz.shield_height_mm))
                elif p.part == "arrow":
                    assert p.stroke_mm == pytest.approx(sz.shaft_width_mm)
                    # measure the drawn stem width near the arrow's tail
                    m = labels == k + 1
                    x1, y1, x2, y2 = (int(round(v * s)) for v in p.box)
                    if p.attributes.get("direction") in ("left", "right"):
                        col = int(x1 + 0.1 * (x2 - x1)) if p.attributes["direction"] == "right" else int(x1 + 0.9 * (x2 - x1))
                        width_px = m[:, min(col, m.shape[1] - 1)].sum()
                    else:
                        row = int(y1 + 0.93 * (y2 - y1))
                        width_px = m[min(row, m.shape[0] - 1)].sum()
                    assert width_px / s == pytest.approx(p.stroke_mm, abs=1.5 / s), (p.attributes, width_px / s)
                    n_arrows += 1
    assert n_arrows >= 1


def test_truth_parts_cover_annotated_parts(clean_scenes):
    for res in clean_scenes:
        ids = {p.part_id for p in res.annotation.parts}
        assert {r["part_id"] for r in res.truth_parts} == ids
        assert len({p.part_id for p in res.annotation.parts}) == len(res.annotation.parts)
        for p in res.annotation.parts:
            if p.frame == "board":
                assert p.board_id and p.board_id in ids
                assert np.all(p.quad >= -1e-9) and np.all(p.quad <= 1 + 1e-9)


@pytest.mark.parametrize("records, match", [
    pytest.param([], "no design records", id="no-records"),
], )
def test_render_scene_rejects_bad_input(records, match, catalogs):
    with pytest.raises(SceneError, match=match):
        render_scene(0, 0, records, catalogs[1], SceneConfig(width=W, height=H))


def test_traps_are_drawn_but_never_annotated_and_leave_the_scene_alone(catalogs):
    """Near signposts and shop boards come from their own generator: with them or without,
    a scene has the same signs, parts and quads; only the pixels differ."""
    from dataclasses import replace

    from signscale.synth.params import SceneRanges

    recs, parts = catalogs
    with_traps = SceneConfig(width=W, height=H, ranges=replace(SceneRanges(), near_signpost_p=1.0, shop_board_p=1.0))
    without = SceneConfig(width=W, height=H, ranges=replace(SceneRanges(), near_signpost_p=0.0, shop_board_p=0.0))
    differ = 0
    for i in range(4):
        a, b = render_scene(5, i, recs, parts, with_traps), render_scene(5, i, recs, parts, without)
        pa = {p.part_id: p for p in a.annotation.parts}
        pb = {p.part_id: p for p in b.annotation.parts}
        assert pa.keys() == pb.keys()
        for k in pa:
            np.testing.assert_allclose(pa[k].quad, pb[k].quad, atol=1e-9)
        assert a.truth == b.truth
        differ += int(np.abs(a.image.astype(int) - b.image.astype(int)).mean() > 0.5)
    assert differ >= 3  # the traps are there (one may fall off-screen)
