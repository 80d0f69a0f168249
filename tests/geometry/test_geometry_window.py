"""Structure window: exact photo ↔ crop mapping, padding outside the photo, scale normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from signscale.geometry.window import DOWN_BH, PAD_VALUE, SIDE_BW, UP_BH, structure_window, window_square


def _photo(w=640, h=360):
    """A photo whose pixel (x, y) encodes x in channel 0 and y in channel 1 (mod 256)."""
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    return np.dstack([xs % 256, ys % 256, np.full_like(xs, 7)]).astype(np.uint8)


def test_window_square_in_board_units():
    x0, y0, side = window_square([100, 50, 140, 70])  # 40 x 20 board
    assert side == pytest.approx(max((1 + 2 * SIDE_BW) * 40, (UP_BH + 1 + DOWN_BH) * 20))
    assert x0 + side / 2 == pytest.approx(120) and y0 == pytest.approx(50 - UP_BH * 20)


@pytest.mark.parametrize("box,size", [([300, 100, 340, 120], 216), ([200, 80, 260, 110], 324),
                                      ([2, 5, 30, 20], 100), ([600, 300, 639, 330], 128)],
                         ids=["upsample", "exact-1:1", "clipped-top-left", "clipped-bottom-right"])
def test_mapping_is_exact(box, size):
    img = _photo()
    crop, win = structure_window(img, box, size)
    assert crop.shape == (size, size, 3)
    rx0, ry0, rx1, ry1 = win.roi
    # pixel centres of the ROI's corners land where the mapping says (nearest crop pixel)
    for x, y in [(rx0 + 0.5, ry0 + 0.5), (rx1 - 0.5, ry1 - 0.5), ((rx0 + rx1) / 2, (ry0 + ry1) / 2)]:
        cx, cy = win.to_crop([x, y])
        v = crop[int(cy), int(cx)]
        assert abs(int(v[0]) - int(x) % 256) <= 2 and abs(int(v[1]) - int(y) % 256) <= 2
    b = np.array([[rx0 + 3.0, ry0 + 4.0, rx0 + 9.5, ry0 + 20.25]])
    np.testing.assert_allclose(win.boxes_to_photo(win.boxes_to_crop(b)), b, atol=1e-9)
    # outside the photo the crop is padding
    ox, oy = win.to_crop([-1.0, -1.0])
    if ox >= 1 and oy >= 1:
        assert (crop[int(oy) - 1, int(ox) - 1] == PAD_VALUE).all()


def test_supports_have_the_same_crop_size_at_any_distance():
    """A board and its column scaled by k (nearer camera) give the same window content size."""
    widths = []
    for k in (1.0, 2.5):
        bx = np.array([100, 40, 100 + 40 * k, 40 + 20 * k])
        col = np.array([[bx[2] + 2 * k, bx[1], bx[2] + 6 * k, bx[3] + 60 * k]])
        _, win = structure_window(_photo(1280, 720), bx, 320)
        c = win.boxes_to_crop(col)[0]
        widths.append(c[2] - c[0])
    assert widths[0] == pytest.approx(widths[1], rel=0.02)


def test_window_outside_the_photo_is_all_padding():
    crop, win = structure_window(_photo(), [2000, 2000, 2040, 2020], 64)
    assert (crop == PAD_VALUE).all() and win.roi[0] == win.roi[2]
