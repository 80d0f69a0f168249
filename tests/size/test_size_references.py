"""Reference measurement in the photo: arrow stroke width, board colour; oracle grouping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import CAM, project, rot
from signscale.annotate.model import AnnotatedPart, ImageAnnotation
from signscale.geometry.rectify import rectify_board
from signscale.size import SizingConfig, observations_from_annotations
from signscale.size.model import Observation
from signscale.size.references import (StrokeError, blurred_box_widths, board_colour, hue_saturation,
                                       measure_references, measure_stroke, min_channel, percentiles_u8, run_moments)

BLUE, GREEN, WHITE = (156, 79, 29), (79, 125, 10), (245, 245, 245)


def render(kind="straight", ground=BLUE, W=2.8, H=2.2, stroke_mm=150.0, distance=25.0, yaw=20.0, blur=0.8,
           tex_px_per_m=400):
    """A photo of a board with one white arrow; returns (image, board quad px, arrow uv box)."""
    tw, th = int(W * tex_px_per_m), int(H * tex_px_per_m)
    tex = np.zeros((th, tw, 3), np.uint8)
    tex[:] = ground
    s = stroke_mm / 1000 * tex_px_per_m
    x0, y0, x1, y1 = 0.6 * tw, 0.15 * th, 0.8 * tw, 0.85 * th
    cx = (x0 + x1) / 2
    head_l = 1.6 * s
    if kind == "straight":
        cv2.rectangle(tex, (int(round(cx - s / 2)), int(round(y0 + head_l))), (int(round(cx + s / 2)) - 1, int(y1)), WHITE, -1)
    else:  # turn: vertical stem then horizontal bar to the right
        cv2.rectangle(tex, (int(round(cx - s / 2)), int(round(y0 + head_l + 2 * s))), (int(round(cx + s / 2)), int(y1)), WHITE, -1)
        cv2.rectangle(tex, (int(round(cx - s / 2)), int(round(y0 + head_l + 2 * s))), (int(x1 - head_l), int(round(y0 + head_l + 3 * s))), WHITE, -1)
    head = np.array([[cx, y0], [cx + 1.25 * s, y0 + head_l], [cx - 1.25 * s, y0 + head_l]], np.int32)
    cv2.fillPoly(tex, [head], WHITE)
    R = rot(yaw, 4.0)
    t = np.array([-1.0, -4.0, distance])
    corners = np.array([[-W / 2, -H / 2, 0], [W / 2, -H / 2, 0], [W / 2, H / 2, 0], [-W / 2, H / 2, 0]])
    quad = project(corners, R, t)
    ss = 4  # supersample, then area-average: an anti-aliased photo
    m = cv2.getPerspectiveTransform(np.float32([[0, 0], [tw, 0], [tw, th], [0, th]]), np.float32(quad * ss - 0.5))
    big = np.full((CAM.height * ss, CAM.width * ss, 3), 120, np.uint8)
    cv2.warpPerspective(tex, m, (CAM.width * ss, CAM.height * ss), dst=big, flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_TRANSPARENT)
    img = cv2.resize(big, (CAM.width, CAM.height), interpolation=cv2.INTER_AREA)
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    uv = np.array([[x0 / tw, y0 / th], [x1 / tw, y0 / th], [x1 / tw, y1 / th], [x0 / tw, y1 / th]])
    return img, quad, uv


@pytest.mark.parametrize("kind,distance,yaw,blur", [
    pytest.param("straight", 20.0, 15.0, 0.0, id="straight-near-sharp"),
    pytest.param("straight", 35.0, -25.0, 1.0, id="straight-far-blurred"),
    pytest.param("turn", 25.0, 10.0, 0.7, id="turn-arrow"),
])
def test_stroke_width_is_measured_not_the_box(kind, distance, yaw, blur):
    img, quad, uv = render(kind, distance=distance, yaw=yaw, blur=blur)
    plane = rectify_board(quad, CAM)
    axis, value, sigma, det = measure_stroke(img, plane, uv)
    true = 0.150 / (2.8 if axis == "w" else 2.2)
    assert abs(value / true - 1) < max(0.04, 2.5 * sigma), (axis, value, true, det)
    assert det["stroke_photo_px"] > 2


def _blurred_bar(width: float, sigma: float, n: int = 80, centre: float = 37.3, contrast: float = 0.8):
    """A box profile of ``width`` px blurred by a Gaussian of ``sigma`` px, sampled at pixel centres."""
    from scipy.special import erf

    x = np.arange(n) + 0.5
    a, b = centre - width / 2, centre + width / 2
    s = np.sqrt(2.0) * sigma
    return contrast * 0.5 * (erf((x - a) / s) - erf((x - b) / s))


# widths and blurs as in the ~4x upsampled arrow crops (a stroke of 2 photo px is ~8 crop px)
@pytest.mark.parametrize("width,sigma", [(8.0, 2.0), (12.5, 1.5), (16.0, 4.0), (25.0, 4.0)])
def test_blurred_box_width_needs_neither_blur_nor_contrast(width, sigma):
    rows = np.stack([_blurred_bar(width, sigma, contrast=c) for c in (0.7, 1.0)])
    w = blurred_box_widths(*run_moments(rows, ext=int(3 * sigma) + 2))
    assert w.shape == (2,) and np.allclose(w, width, rtol=0.01), w


def _scalar_run_widths(profile: np.ndarray, ext: int) -> list[float]:
    """Reference: one run at a time, the moments summed directly over each run's window."""
    above = profile > 0.5
    n = len(profile)
    edges = np.diff(np.concatenate([[0], above.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    runs = []
    for s, e in zip(starts, ends):
        xs = s - 0.5 + (0.5 - profile[s - 1]) / (profile[s] - profile[s - 1]) if s > 0 else 0.0
        xe = e - 0.5 + (profile[e - 1] - 0.5) / (profile[e - 1] - profile[e]) if e < n else float(n)
        runs.append((xs, xe, s == 0 or e == n))
    out = []
    for k, (xs, xe, touches) in enumerate(runs):
        lo, hi = int(np.floor(xs)) - ext, int(np.ceil(xe)) + ext
        if k > 0:
            lo = max(lo, int(np.ceil((runs[k - 1][1] + xs) / 2)))
        if k + 1 < len(runs):
            hi = min(hi, int(np.floor((xe + runs[k + 1][0]) / 2)))
        if touches or lo <= 0 or hi >= n or hi <= lo:
            continue
        q = profile[lo:hi]
        x = np.arange(len(q)) + 0.5
        i = q.sum()
        m = (x * q).sum() / i
        v = ((x - m) ** 2 * q).sum() / i
        if v > 0:
            out.append(blurred_box_widths(np.array([i]), np.array([v]), np.array([q.max()]))[0])
    return out


def test_run_moments_of_all_rows_at_once_equal_one_run_at_a_time():
    rng = np.random.default_rng(3)
    n_runs = 0
    for _ in range(60):
        n, rows = int(rng.integers(20, 200)), int(rng.integers(1, 12))
        p = np.zeros((rows, n))
        for r in range(rows):
            for _ in range(int(rng.integers(0, 6))):
                c, w = rng.uniform(0, n), rng.uniform(1, 25)
                p[r, max(0, int(c - w / 2)):int(c + w / 2)] = rng.uniform(0.6, 1.0)
        p = np.clip(cv2.GaussianBlur(p, (0, 0), rng.uniform(0.5, 3)) + rng.normal(0, 0.03, p.shape), 0, 1)
        ext = int(rng.integers(1, 8))
        ref = [w for row in p for w in _scalar_run_widths(row, ext)]
        got = blurred_box_widths(*run_moments(p, ext))
        got = got[~np.isnan(got)]
        assert len(got) == len(ref)
        np.testing.assert_allclose(got, ref, rtol=1e-7)
        n_runs += len(ref)
    assert n_runs > 300


def test_min_channel_is_the_minimum_over_colours():
    img = np.random.default_rng(0).integers(0, 256, (7, 5, 3), dtype=np.uint8)
    assert np.array_equal(min_channel(img), img.min(axis=2))


def test_stroke_low_contrast_raises():
    img, quad, uv = render()
    flat = np.full_like(img, 100)
    with pytest.raises(StrokeError):
        measure_stroke(flat, rectify_board(quad, CAM), uv)


@pytest.mark.parametrize("ground,road", [pytest.param(BLUE, "general", id="blue"),
                                          pytest.param(GREEN, "expressway", id="green")])
def test_board_colour_gives_road_class(ground, road):
    img, quad, _ = render(ground=ground)
    c = board_colour(img, rectify_board(quad, CAM))
    assert c["road_class"] == road and c["confidence"] > 0.5


def test_arrow_reference_with_image(parts_catalog):
    img, quad, uv = render()
    plane = rectify_board(quad, CAM)
    meas, skipped = measure_references([Observation("arrow", uv, "board", part_id="a")], plane, img, SizingConfig())
    assert not skipped and meas[0].dimension == "shaft_width" and meas[0].method == "stroke"


def _ann(parts):
    return ImageAnnotation("x.jpg", 1600, 900, parts)


SQ = [[0.1, 0.1], [0.2, 0.1], [0.2, 0.2], [0.1, 0.2]]
BQ = [[100, 100], [400, 110], [400, 300], [100, 290]]


@pytest.mark.parametrize("parts,expect", [
    pytest.param([AnnotatedPart("b", "board", BQ, sign_id="s1"),
                  AnnotatedPart("r", "route_shield", SQ, "board", sign_id="s1", board_id="b")],
                 {"s1": ["r"]}, id="sign-id"),
    pytest.param([AnnotatedPart("b", "board", BQ),
                  AnnotatedPart("r", "route_shield", SQ, "board", board_id="b"),
                  AnnotatedPart("c", "column", BQ)],
                 {"b": ["r", "c"]}, id="no-sign-id-single-board"),
    pytest.param([AnnotatedPart("b1", "board", BQ, sign_id="s1"), AnnotatedPart("b2", "board", BQ, sign_id="s2"),
                  AnnotatedPart("r", "route_shield", SQ, "board", board_id="b2"),
                  AnnotatedPart("a", "arrow", BQ, "image", sign_id="s1", occluded=True),
                  AnnotatedPart("orphan", "column", BQ)],
                 {"s1": ["a"], "s2": ["r"]}, id="two-signs-orphan-dropped"),
    pytest.param([AnnotatedPart("r", "route_shield", SQ, "board", board_id="zz")], {}, id="no-board"),
])
def test_observations_from_annotations(parts, expect):
    signs = observations_from_annotations(_ann(parts))
    got = {s.sign_id: [p.part_id for p in s.parts] for s in signs}
    assert got == expect
    for s in signs:
        assert s.board.frame == "image" and s.board.source == "annotated"
        for p in s.parts:
            if p.part_id == "a":
                assert p.frame == "image" and p.attributes["occluded"] is True


@pytest.mark.parametrize("q", [(15, 99.5), 98, (0, 100), (50,), (0.1, 33.3, 66.6)])
def test_percentiles_u8_are_numpys_to_the_bit(q):
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 100, 1001, 5000):
        for a in (rng.integers(0, 256, n).astype(np.uint8), np.clip(rng.normal(120, 40, n), 0, 255).astype(np.uint8),
                  np.full(n, 17, np.uint8)):
            got = percentiles_u8(a.reshape(1, -1) if n % 2 else a, q)
            for ref in (np.percentile(a, q), np.percentile(a.astype(float), q)):
                assert np.shape(got) == np.shape(ref) and np.array_equal(got, ref)


def test_hue_saturation_is_the_three_branch_formula():
    rng = np.random.default_rng(5)
    rgb = np.concatenate([rng.integers(0, 256, (5000, 3)), rng.integers(0, 4, (500, 3)) * 60]).astype(float)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    mx, mn = rgb.max(axis=1), rgb.min(axis=1)
    d = np.maximum(mx - mn, 1e-9)
    ref = np.where(mx == r, (60 * (g - b) / d) % 360, np.where(mx == g, 60 * (b - r) / d + 120, 60 * (r - g) / d + 240))
    hue, sat = hue_saturation(rgb)
    assert np.array_equal(hue, ref) and np.array_equal(sat, (mx - mn) / np.maximum(mx, 1e-9))
