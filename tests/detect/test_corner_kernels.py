"""The corner refinement's compiled loops (signscale.detect.corner_kernels) against their NumPy forms.

The edge crossings and RANSAC must give the same floats. Scenes: drawn boards (test_detect_corners)
under varied colours, blur, noise, predicted quads off by a few px, boards running off the
image, and every sub-pixel mode the compiled loop serves.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from signscale import jit
from signscale.detect import corners
from signscale.detect.corners import RefineConfig, ground_colour, ransac_line, refine_board_quad

from test_detect_corners import BLUE, GREEN, TRUE, W, H, _perturb, draw_scene

pytestmark = pytest.mark.skipif(not jit.ENABLED, reason="Numba is not importable here")

VARIANTS = [{}, {"subpixel": "project"}, {"min_ground": 0.0}, {"ground_rise": False},
            {"adaptive_level": False}, {"min_ground": 0.0, "subpixel": "project"},
            {"min_contrast": 80.0, "min_rise": 0.3, "min_high": 0.8}]


def _scenes():
    """(image, predicted quad) pairs: plain, blurred, noisy, shifted off the image's edges."""
    rng = np.random.default_rng(7)
    out = []
    for k in range(10):
        truth = TRUE + rng.uniform(-20, 20, (4, 2))
        if k == 8:  # the board runs off the left edge: profiles outside, profiles at the border
            truth = truth - [truth[:, 0].min() + 12.0, 0.0]
        if k == 9:  # off the bottom
            truth = truth + [0.0, H - truth[:, 1].max() + 6.0]
        img = draw_scene(truth, ground=BLUE if k % 2 else GREEN, tree=k % 3 == 0, side=k % 4 != 1)
        if k % 3 == 1:
            img = cv2.GaussianBlur(img, (5, 5), 1.2)
        if k % 3 == 2:
            img = np.clip(img + rng.normal(0, 9, img.shape), 0, 255).astype(np.uint8)
        out.append((img, _perturb(truth, seed=k, lo=1.0, hi=7.0)))
    return out


SCENES = _scenes()


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: ",".join(f"{a}={b}" for a, b in v.items()) or "default")
def test_edge_points_compiled_equal_numpy(variant):
    cfg = dataclasses.replace(RefineConfig(), **variant)
    n_points = 0
    for img, quad in SCENES:
        q = corners.order_corners(quad)
        for S in (9.0, 3.0, 5.5):
            colours = ground_colour(img, q, S + 1.0)
            assert colours is not None
            ref = corners._edge_points(img, q, colours, S, cfg, compiled=False)
            got = corners._edge_points(img, q, colours, S, cfg, compiled=True)
            for (p_ref, n_ref, m_ref), (p_got, n_got, m_got) in zip(ref, got):
                assert (n_got, m_got) == (n_ref, m_ref)
                np.testing.assert_array_equal(p_got, p_ref)  # the same floats
                n_points += len(p_ref)
    assert n_points > 1000  # the scenes give edge points to compare


def test_edge_points_outside_the_image_and_no_band():
    img, quad = SCENES[0]
    cfg = RefineConfig()
    colours = ground_colour(img, corners.order_corners(quad), 10.0)
    far = quad + [2 * W, 0.0]  # every profile outside
    for compiled in (False, True):
        res = corners._edge_points(img, far, colours, 9.0, cfg, compiled=compiled)
        assert [len(p) for p, _, _ in res] == [0, 0, 0, 0] and [n for _, n, _ in res] == [0, 0, 0, 0]


def test_ransac_compiled_equal_numpy():
    rng = np.random.default_rng(3)
    cases = 0
    for n in list(range(0, 14)) + [20, 37, 60, 80]:
        for trial in range(12):
            t = rng.uniform(-50, 50, n)
            ang = rng.uniform(0, np.pi)
            pts = np.column_stack([t * np.cos(ang), t * np.sin(ang)]) + rng.uniform(100, 300, 2)
            pts += rng.normal(0, 0.3, pts.shape)
            out = rng.random(n) < 0.3
            pts[out] += rng.uniform(-15, 15, (int(out.sum()), 2))
            if trial == 0 and n:
                pts[:] = pts[0]  # every point the same: no pair has a length
            if trial == 1 and n > 3:
                pts[1] = pts[0]  # a pair of equal points among the draws
            seed = int(rng.integers(1 << 30))
            l_ref, m_ref = ransac_line(pts, 1.0, np.random.default_rng(seed), compiled=False)
            l_got, m_got = ransac_line(pts, 1.0, np.random.default_rng(seed), compiled=True)
            np.testing.assert_array_equal(m_got, m_ref)
            assert (l_got is None) == (l_ref is None)
            if l_ref is not None:
                np.testing.assert_array_equal(l_got, l_ref)  # the same floats
                cases += 1
    assert cases > 150


def test_ransac_the_same_on_points_at_exactly_tol():
    """Integer points, where distances of exactly tol are common (a review found fused BLAS
    products rounding those either way in the NumPy form before session 25's rewrite)."""
    rng = np.random.default_rng(5)
    for _ in range(3000):
        pts = rng.integers(0, 6, (int(rng.integers(2, 9)), 2)).astype(float)
        for tol in (1.0, 0.0):
            l_ref, m_ref = ransac_line(pts, tol, np.random.default_rng(0), compiled=False)
            l_got, m_got = ransac_line(pts, tol, np.random.default_rng(0), compiled=True)
            np.testing.assert_array_equal(m_got, m_ref)
            assert (l_got is None) == (l_ref is None)
            if l_ref is not None:
                np.testing.assert_array_equal(l_got, l_ref)


def test_refine_board_quad_the_same_either_way(monkeypatch):
    for img, quad in SCENES:
        monkeypatch.setattr(jit, "ENABLED", False)
        ref = refine_board_quad(img, quad)
        monkeypatch.setattr(jit, "ENABLED", True)
        got = refine_board_quad(img, quad)
        assert (got.status, got.reason, got.passes) == (ref.status, ref.reason, ref.passes)
        np.testing.assert_allclose(got.quad, ref.quad, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.residuals_px, ref.residuals_px, rtol=0, atol=1e-9)
    assert sum(refine_board_quad(img, q).status == "refined" for img, q in SCENES) >= 8


def test_switch_and_cache_folder(tmp_path):
    """SIGNSCALE_JIT=0 runs the NumPy forms; the compiled loops cache under the state folder;
    Numba is imported only with the first compiled loop, not with the modules that use them."""
    code = ("import os, sys; from signscale import jit; import signscale.detect.corners, signscale.size.references; "
            "print(jit.ENABLED, os.environ.get('NUMBA_CACHE_DIR'), 'numba' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", jit.ENV_VAR)}
    env["SIGNSCALE_HOME"] = str(tmp_path / "state")
    off = subprocess.run([sys.executable, "-c", code], env={**env, jit.ENV_VAR: "0"}, capture_output=True, text=True)
    on = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert off.stdout.split() == ["False", "None", "False"], off.stderr
    assert on.stdout.split() == ["True", str(tmp_path / "state" / "numba"), "False"], on.stderr


def test_a_zero_division_gives_nan_as_in_numpy():
    """The local background equal to the ground colour under subpixel "project" with no
    contrast floor: the NumPy form's 0 / 0 is NaN; the compiled loop must not raise (a review
    found Numba's default error model raising ZeroDivisionError)."""
    S = 5.0
    t = np.arange(-(S + 3), S + 3 + 1e-9, 0.5)
    band = np.flatnonzero(np.abs(t[:-1]) <= S)
    b0, b1 = int(band[0]), int(band[-1]) + 1
    ground, legend = np.array([150.0, 80.0, 30.0]), np.array([255.0, 255.0, 255.0])
    prof8 = np.empty((1, len(t), 3), np.uint8)
    prof8[:] = ground.astype(np.uint8)
    prof8[0, len(t) // 2:] = 255
    cfg = RefineConfig(subpixel="project", min_contrast=0.0, min_ground=0.0)
    with np.errstate(all="ignore"):
        keep, tt = corners._crossings_numpy(prof8, t, S, b0, b1, (ground, legend), cfg)
    got, found = jit.kernels("signscale.detect.corner_kernels", True).edge_crossings(
        prof8, t, int(np.count_nonzero(t <= -S)), b0, b1, corners._WIN, ground, legend, cfg.unmix_ridge,
        cfg.min_contrast, cfg.min_high, cfg.min_rise, cfg.min_ground, 5, cfg.ground_rise, cfg.adaptive_level, True)
    assert keep.tolist() == np.flatnonzero(found).tolist() == [0]
    np.testing.assert_array_equal(got[keep], tt)
    assert np.isnan(tt).all()


def test_numba_that_cannot_be_imported_falls_back_to_numpy(monkeypatch):
    """Numba installed but failing at its import (a NumPy newer than its build): one warning,
    the compiled loops off for the process, the NumPy forms' results."""
    img, quad = SCENES[1]
    ref = refine_board_quad(img, quad)

    def broken(name, *a, **kw):
        raise ImportError("Numba needs NumPy 2.3 or less")

    monkeypatch.setattr(jit, "ENABLED", True)
    monkeypatch.setattr(jit.importlib, "import_module", broken)
    with pytest.warns(RuntimeWarning, match="compiled loops are off"):
        got = refine_board_quad(img, quad)
    assert jit.ENABLED is False
    np.testing.assert_array_equal(got.quad, ref.quad)
