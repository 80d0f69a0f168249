"""The reference measurements' compiled loops (signscale.size.reference_kernels) against their NumPy forms.

Profiles: blurred white boxes of random widths, contrasts and blurs on a dark ground, with
noise, several runs per profile, runs cut by the profile's ends, flat and empty profiles.
The run moments must be the same floats; the widths the same within rounding (the C
library's ``erf`` against SciPy's).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from signscale import jit
from signscale.size import reference_kernels, references

pytestmark = pytest.mark.skipif(not jit.ENABLED, reason="Numba is not importable here")


def _profiles(rng: np.random.Generator, n_rows: int, n: int) -> np.ndarray:
    x = np.arange(n) + 0.5
    out = np.zeros((n_rows, n))
    for r in range(n_rows):
        for _ in range(int(rng.integers(0, 4))):
            c, w = rng.uniform(-5, n + 5), rng.uniform(0.5, n / 3)
            s, a = rng.uniform(0.2, 3.0), rng.uniform(0.3, 1.2)
            out[r] += a * 0.5 * (erf((x - c + w / 2) / (math.sqrt(2) * s)) - erf((x - c - w / 2) / (math.sqrt(2) * s)))
        out[r] += rng.normal(0, rng.choice([0.0, 0.02, 0.08]), n)
    out[0] = 1.0  # one run over the whole profile
    out[1] = 0.0  # none
    out[2, ::2] = 1.0  # one-pixel runs
    return out


@pytest.mark.parametrize("seed", range(6))
def test_run_moments_the_same_floats(seed):
    rng = np.random.default_rng(seed)
    prof = _profiles(rng, 40, int(rng.integers(12, 200)))
    for ext in (0, 2, 8):
        ref = references.run_moments(prof, ext)
        got = reference_kernels.run_moments(prof, ext)
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a, b)
        # a strided view (the crop's columns) as well
        got_t = reference_kernels.run_moments(prof.T.copy().T, ext)
        for a, b in zip(got_t, ref):
            np.testing.assert_array_equal(a, b)


def test_box_widths_match_numpy():
    rng = np.random.default_rng(11)
    prof = _profiles(rng, 400, 120)
    i, v, p = references.run_moments(prof, 4)
    assert len(i) > 300
    # and the edge cases: no mass, no spread, sharper than the model, more peaked than a Gaussian
    i = np.concatenate([i, [0.0, 1.0, 5.0, 2.0]])
    v = np.concatenate([v, [1.0, 0.0, 5.0 ** 2 / 12, 0.01]])
    p = np.concatenate([p, [1.0, 1.0, 1.0, 3.0]])
    ref = references.blurred_box_widths(i, v, p)
    got = reference_kernels.box_widths(i, v, p)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got, ref, rtol=1e-12, equal_nan=True)


def test_stroke_run_widths_either_way():
    rng = np.random.default_rng(5)
    rows, cols = _profiles(rng, 48, 90), _profiles(rng, 48, 60)
    ref, n_ref = references.stroke_run_widths(rows, cols.T.copy().T, 5, compiled=False)
    got, n_got = references.stroke_run_widths(rows, cols.T.copy().T, 5, compiled=True)
    assert n_got == n_ref and n_ref > 20 and len(ref) > n_ref
    np.testing.assert_allclose(got, ref, rtol=1e-12, equal_nan=True)


def test_board_quad_check_the_same_either_way(monkeypatch):
    """Every strip fraction of the quad check, compiled and as arrays: on the drawn board under
    quads grown, shrunk, shifted and turned, in BGR and RGB, on two backgrounds."""
    from signscale.geometry.rectify import rectify_board
    from signscale.size import SizingConfig
    from signscale.size.references import board_colour, board_quad_check

    from test_size_pixel_refs import CAM, photograph

    rng = np.random.default_rng(2)
    verdicts = set()
    for background in ((90, 110, 100), (200, 190, 180)):
        img, quad, _ = photograph(background=background)
        for k in range(8):
            q = quad + (quad - quad.mean(axis=0)) * rng.uniform(-0.15, 0.15) + rng.normal(0, 3, (4, 2))
            plane = rectify_board(q, CAM)
            for bgr, im in ((True, img), (False, img[..., ::-1].copy())):
                colour = board_colour(im, plane, bgr=bgr)
                monkeypatch.setattr(jit, "ENABLED", False)
                ref = board_quad_check(im, plane, colour, SizingConfig(), bgr=bgr)
                monkeypatch.setattr(jit, "ENABLED", True)
                got = board_quad_check(im, plane, colour, SizingConfig(), bgr=bgr)
                assert got == ref
                verdicts.add(ref["verdict"])
    assert verdicts == {"consistent", "off_edges"}


def test_the_compiled_hue_is_the_plain_one():
    """reference_kernels keeps its own copy of hue_saturation_one (a compiled loop's cache
    follows its own file only): the two must agree on every colour."""
    from signscale.size.references import hue_saturation_one

    rng = np.random.default_rng(4)
    colours = np.concatenate([rng.integers(0, 256, (20000, 3)), [[0, 0, 0], [255, 255, 255], [10, 10, 200],
                                                                  [200, 10, 10], [10, 200, 10], [7, 7, 7]]])
    for r, g, b in colours.astype(float).tolist():
        assert reference_kernels._hue_saturation(r, g, b) == hue_saturation_one(r, g, b)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_run_moments_nan_peak_as_numpy():
    prof = np.zeros((1, 30))
    prof[0, 10:16] = 1.0
    prof[0, 12] = np.nan
    ref, got = references.run_moments(prof, 3), reference_kernels.run_moments(prof, 3)
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
