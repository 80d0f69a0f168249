"""References measured from the pixels (text-line ink, shield rim) and the board-quad check.

Exact synthetic cases: a board texture drawn by the synthetic-scene rasteriser (IPAGothic text,
a white-rimmed hexagon) with parts of known size, photographed at a known pose by warping the
texture into the image (4× supersampled, area-averaged, Gaussian blur); the detected box is
perturbed so that only its region of interest can be used.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from conftest import CAM, project, rot
from signscale.geometry.rectify import rectify_board
from signscale.size import SizingConfig
from signscale.size.config import InkModel
from signscale.size.fusion import group_items
from signscale.size.model import Observation
from signscale.size.references import (ShieldError, TextLineError, board_colour, board_quad_check, measure_references,
                                       measure_shield, measure_text_line)
from signscale.synth import fonts
from signscale.synth import layout as L

W_MM, H_MM = 2800.0, 2200.0
H_CHAR = 300.0  # kanji character frame (mm); romaji capitals H/2
KANJI_BOX = (600.0, 400.0)  # top-left of the kanji line (mm)
SHIELD_BOX = (1900.0, 300.0, 2300.0, 700.0)  # 400 × 400 mm outer outline
WHITE = (245, 245, 245)


def _text_width(text: str, font: str, height_mm: float) -> float:
    path = str(fonts.kanji_font_path() if font == "kanji" else fonts.latin_font_path())
    f = fonts.pil_font(path, 200)
    if font == "kanji":
        return f.getlength(text) / 200.0 * height_mm
    cap = -f.getbbox("H", anchor="ls")[1] / 200.0
    return f.getlength(text) / 200.0 * height_mm / cap


def board_shapes():
    """Shapes (kanji line H, romaji line H/2 below it, a hexagon shield) and their true boxes (mm)."""
    x, y = KANJI_BOX
    kw = _text_width("新宿", "kanji", H_CHAR)
    kbox = (x, y, x + kw, y + H_CHAR)
    lw = _text_width("Shinjuku", "latin", H_CHAR / 2)
    ly = y + 1.15 * H_CHAR
    lbox = (x, ly, x + lw, ly + H_CHAR / 2)
    x1, y1, x2, y2 = SHIELD_BOX
    outer = L._HEXAGON * (x2 - x1, y2 - y1) + (x1, y1)
    c = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
    inner = c + (outer - c) * (1 - 2 * 0.07)
    shapes = [L.Shape("text", "white", text="新宿", font="kanji", box=kbox, bold=0.03),
              L.Shape("text", "white", text="Shinjuku", font="latin", box=lbox, bold=0.024),
              L.Shape("poly", "white", [outer]), L.Shape("poly", "shield", [inner]),
              L.Shape("text", "white", text="7", font="latin", box=(c[0] - 40, c[1] - 50, c[0] + 40, c[1] + 50), bold=0.04)]
    return shapes, {"kanji": kbox, "latin": lbox, "shield": SHIELD_BOX}


def photograph(distance=18.0, yaw=15.0, blur=0.7, px_per_mm=0.5, background=120):
    """Photo of the board (image, true quad px) at a known pose."""
    shapes, boxes = board_shapes()
    sizes = L.part_sizes([], "general", H_CHAR)
    pal = {"ground": L.BLUE_BGR, "white": WHITE, "shield": (150, 76, 31)}
    tex, _ = L.rasterize(L.BoardLayout(W_MM, H_MM, "general", "test", sizes, pal, shapes, []), px_per_mm)
    th, tw = tex.shape[:2]
    W, H = W_MM / 1000, H_MM / 1000
    corners = np.array([[-W / 2, -H / 2, 0], [W / 2, -H / 2, 0], [W / 2, H / 2, 0], [-W / 2, H / 2, 0]])
    quad = project(corners, rot(yaw, 4.0), np.array([-1.0, -4.0, distance]))
    ss = 4
    m = cv2.getPerspectiveTransform(np.float32([[0, 0], [tw, 0], [tw, th], [0, th]]), np.float32(quad * ss - 0.5))
    big = np.full((CAM.height * ss, CAM.width * ss, 3), background, np.uint8)
    cv2.warpPerspective(tex, m, (CAM.width * ss, CAM.height * ss), dst=big, flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_TRANSPARENT)
    img = cv2.resize(big, (CAM.width, CAM.height), interpolation=cv2.INTER_AREA)
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return img, quad, boxes


def uv_box(box_mm, scale=(1.0, 1.0), shift=(0.0, 0.0)):
    """A TL, TR, BR, BL board-frame quad of ``box_mm`` scaled about its centre and shifted (fractions of its size)."""
    x1, y1, x2, y2 = box_mm
    w, h = x2 - x1, y2 - y1
    cx, cy = (x1 + x2) / 2 + shift[0] * w, (y1 + y2) / 2 + shift[1] * h
    hw, hh = scale[0] * w / 2, scale[1] * h / 2
    q = np.array([[cx - hw, cy - hh], [cx + hw, cy - hh], [cx + hw, cy + hh], [cx - hw, cy + hh]])
    return q / (W_MM, H_MM)


@pytest.mark.parametrize("script,scale,shift", [
    pytest.param("kanji", 1.0, 0.0, id="kanji-exact-box"),
    pytest.param("kanji", 0.88, 0.08, id="kanji-box-small-and-low"),
    pytest.param("kanji", 1.12, -0.1, id="kanji-box-large-and-high"),
    pytest.param("latin", 1.0, 0.0, id="romaji-exact-box"),
    pytest.param("latin", 1.12, 0.1, id="romaji-box-large-and-low"),
])
def test_text_height_comes_from_the_ink_not_the_box(script, scale, shift):
    img, quad, boxes = photograph()
    plane = rectify_board(quad, CAM)
    true = (boxes[script][3] - boxes[script][1]) / H_MM  # H (kanji) or H/2 (latin) as a fraction of the board
    value, sigma, det = measure_text_line(img, plane, uv_box(boxes[script], (1.0, scale), (0.0, shift)),
                                          script == "latin", SizingConfig())
    assert det["ink_photo_px"] >= SizingConfig().text_min_ink_px
    # the typeface constants were fitted on rendered scenes; one line is within ~2.5 σ of them
    assert abs(math.log(value / true)) < max(0.04, 2.5 * math.hypot(sigma, det["sigma_shared"])), (value / true, det)


def test_text_measurement_does_not_follow_the_box():
    img, quad, boxes = photograph()
    plane = rectify_board(quad, CAM)
    vals = [measure_text_line(img, plane, uv_box(boxes["kanji"], (1.0, s), (0.0, d)), False, SizingConfig())[0]
            for s, d in ((0.88, 0.0), (1.0, 0.0), (1.12, 0.0), (1.0, 0.08), (1.0, -0.08))]
    assert np.ptp(np.log(vals)) < 0.03  # the boxes differ by 24 % in height and ±8 % in position


def test_text_failures_raise():
    img, quad, boxes = photograph()
    plane = rectify_board(quad, CAM)
    empty = uv_box((100.0, 1500.0, 500.0, 1800.0))  # plain ground: no legend
    with pytest.raises(TextLineError):
        measure_text_line(img, plane, empty, False, SizingConfig())
    far_img, far_quad, _ = photograph(distance=80.0)  # a line ~4 px tall: unresolved
    with pytest.raises(TextLineError, match="unresolved|no white|px in the photo"):
        measure_text_line(far_img, rectify_board(far_quad, CAM), uv_box(boxes["kanji"]), False, SizingConfig())


@pytest.mark.parametrize("scale,shift", [
    pytest.param((1.0, 1.0), (0.0, 0.0), id="exact-box"),
    pytest.param((1.15, 1.12), (0.05, -0.05), id="box-too-large"),
    pytest.param((0.9, 0.92), (-0.04, 0.04), id="box-too-small"),
])
def test_shield_outline_from_its_rim(scale, shift):
    img, quad, boxes = photograph()
    plane = rectify_board(quad, CAM)
    x1, y1, x2, y2 = boxes["shield"]
    (du, dv), (su, sv), det = measure_shield(img, plane, uv_box(boxes["shield"], scale, shift), SizingConfig())
    assert abs(math.log(du / ((x2 - x1) / W_MM))) < max(0.04, 3 * su), det
    assert abs(math.log(dv / ((y2 - y1) / H_MM))) < max(0.04, 3 * sv), det


def test_shield_too_small_raises():
    img, quad, boxes = photograph(distance=90.0)
    with pytest.raises(ShieldError):
        measure_shield(img, rectify_board(quad, CAM), uv_box(boxes["shield"]), SizingConfig())


def test_detected_parts_are_measured_from_pixels_annotated_ones_by_their_box():
    img, quad, boxes = photograph()
    plane = rectify_board(quad, CAM)
    parts = [Observation("text_line", uv_box(boxes["kanji"], (1.0, 1.1)), "board", part_id="k"),
             Observation("route_shield", uv_box(boxes["shield"], (1.12, 1.12)), "board", part_id="s"),
             Observation("text_line", uv_box((100.0, 1500.0, 500.0, 1800.0)), "board", part_id="empty"),
             Observation("text_line", uv_box(boxes["kanji"]), "board", source="annotated", part_id="a")]
    meas, skipped = measure_references(parts, plane, img, SizingConfig())
    by = {(m.part_id, m.dimension): m for m in meas}
    assert by[("k", "char_height")].method == "ink" and by[("k", "char_height")].sigma_shared > 0
    assert by[("s", "width")].method == "outline" and by[("s", "height")].method == "outline"
    assert by[("empty", "char_height")].method == "box_height" and "ink_failed" in by[("empty", "char_height")].detail
    assert by[("a", "char_height")].method == "box_height" and "ink_failed" not in by[("a", "char_height")].detail
    assert not skipped


def test_shared_error_is_added_once_per_group():
    from signscale.size.references import Measurement

    items = [{"m": Measurement(f"t{i}", "text_line", "char_height", "h", 0.1, 0.04, 1.0, "ink", sigma_shared=0.03),
              "y": 0.0, "s_meas": 0.04, "s_tol": 0.01, "s_shared": 0.03, "row": "r", "value_mm": 300.0} for i in range(4)]
    (g,) = group_items(items)
    assert g["var"] == pytest.approx(0.04 ** 2 / 4 + 0.01 ** 2 + 0.03 ** 2)


def test_ink_model_sigma_falls_to_its_spread():
    m = InkModel(1.0, 0.04, 4.0, 0.02)
    assert m.sigma_at(5.0) > m.sigma_at(10.0) > m.sigma_at(40.0) >= 0.04
    assert m.sigma_at(1e6) == pytest.approx(0.04)


@pytest.mark.parametrize("grow,expect", [
    pytest.param(0.0, "consistent", id="true-quad"),
    pytest.param(0.12, "off_edges", id="quad-12pct-too-large"),
    pytest.param(-0.12, "off_edges", id="quad-12pct-too-small"),
])
def test_board_quad_check(grow, expect):
    img, quad, _ = photograph(background=(90, 110, 100))
    q = quad + (quad - quad.mean(axis=0)) * grow
    plane = rectify_board(q, CAM)
    qc = board_quad_check(img, plane, board_colour(img, plane), SizingConfig())
    assert qc["verdict"] == expect, qc


def test_estimate_refuses_a_detected_quad_off_the_board(parts_catalog, design_catalog):
    from signscale.size import estimate_sign
    from signscale.size.model import SignObservation

    img, quad, boxes = photograph(background=(90, 110, 100))
    big = quad + (quad - quad.mean(axis=0)) * 0.15
    parts = [Observation("text_line", uv_box(boxes["kanji"]), "board", part_id="k")]
    det = SignObservation("s", Observation("board", big, "image", part_id="b"), parts, CAM.width, CAM.height)
    e = estimate_sign(det, CAM, parts_catalog, design_catalog, img)
    assert e.status == "failed" and e.basis == "failed:board_quad_off_edges" and e.board_width is None
    assert e.basis_detail["board_quad_check"]["verdict"] == "off_edges"
    ann = SignObservation("s", Observation("board", big, "image", source="annotated", part_id="b"), parts,
                          CAM.width, CAM.height)
    assert estimate_sign(ann, CAM, parts_catalog, design_catalog, img).status != "failed"  # annotations are trusted
    off = replace(SizingConfig.default(), quad_check=False)
    assert estimate_sign(det, CAM, parts_catalog, design_catalog, img, config=off).status != "failed"


def test_quad_edges_cut_by_the_image_border_are_not_checked():
    img, quad, _ = photograph(background=(90, 110, 100))
    shift = -quad[:, 0].min() - 0.4 * (quad[:, 0].max() - quad[:, 0].min())  # left 40 % of the board out of the photo
    m = np.float32([[1, 0, shift], [0, 1, 0]])
    cut = cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), borderValue=(90, 110, 100))
    q = quad + [shift, 0.0]
    q[[0, 3], 0] = 0.0  # the detected quad ends at the image border
    plane = rectify_board(q, CAM)
    qc = board_quad_check(cut, plane, board_colour(cut, plane), SizingConfig())
    assert qc["edges"]["left"]["unchecked"] and qc["verdict"] == "consistent", qc


def test_design_evidence_sums_the_records_of_a_class():
    from signscale.size.estimate import _design_evidence

    one = [(2.0, None, {})]
    three = [(2.0, None, {}), (2.0, None, {}), (2.0, None, {})]
    assert _design_evidence(one) == pytest.approx(2.0)
    assert _design_evidence(three) == pytest.approx(2.0 - 2.0 * math.log(3.0))  # three equally good records
    assert _design_evidence([(2.0, None, {}), (40.0, None, {})]) == pytest.approx(2.0, abs=1e-6)  # a bad one adds ~nothing
    assert _design_evidence([]) == 0.0
