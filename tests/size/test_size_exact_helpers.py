"""The engine's shortcuts give numpy's own results to the bit (order statistics, batched board
homographies, the Monte Carlo's random stream)."""

import numpy as np
import pytest

from signscale.geometry.homography import board_homographies, board_homography
from signscale.geometry.quad import QuadError
from signscale.size.references import median_f8, quantile_f8

QS = (0.0, 0.02, 0.25, 0.5, 0.9, 0.98, 1.0, 0.123456789)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 8, 9, 48, 49, 50, 301])
def test_quantile_and_median_are_numpys_to_the_bit(n):
    rng = np.random.default_rng(n)
    for k in range(40):
        a = rng.random(n) * 10.0 ** int(rng.integers(-3, 4))
        if k % 3 == 0:
            a = np.round(a, 1)  # ties
        for q in QS + (float(rng.random()),):
            want, got = np.quantile(a, q), quantile_f8(a, q)
            assert type(got) is type(want) and got.tobytes() == want.tobytes()
        qv = np.linspace(0.02, 0.98, 49)
        assert quantile_f8(a, qv).tobytes() == np.quantile(a, qv).tobytes()
        assert np.float64(median_f8(a)).tobytes() == np.float64(np.median(a)).tobytes()


def test_quantile_hands_the_rest_to_numpy():
    a = np.array([1.0, np.nan, 3.0])
    assert np.isnan(quantile_f8(a, 0.5)) and np.isnan(median_f8(a))
    assert quantile_f8(np.arange(5), 0.5) == 2.0  # integers
    with pytest.raises(ValueError):
        quantile_f8(np.ones(3), 1.5)


def test_board_homographies_are_board_homography_quad_by_quad():
    rng = np.random.default_rng(3)
    n_ok = n_bad = 0
    for trial in range(200):
        c, (w, h) = rng.uniform(100, 1800, 2), rng.uniform(3, 400, 2)
        base = c + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 * rng.uniform(0.5, 1.5, (4, 1))
        base = np.roll(base[::-1] if trial % 2 else base, int(rng.integers(0, 4)), axis=0)
        qs = base[None] + rng.normal(0, [0.5, 2.0, 20.0, 80.0][trial % 4], (12, 4, 2))
        if trial % 9 == 0:
            qs[0, 1] = np.nan
        hs, ok = board_homographies(qs)
        for q, hk, k in zip(qs, hs, ok):
            try:
                want = board_homography(q)
            except (QuadError, ValueError):
                assert not k
                n_bad += 1
                continue
            assert k and hk.tobytes() == want.tobytes()
            n_ok += 1
    assert n_ok > 500 and n_bad > 50


def test_a_generator_fills_arrays_as_its_scalar_calls():
    """:func:`signscale.size.estimate._mc_sizes` draws each run of normals in one call."""
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    one = [a.standard_normal() for _ in range(17)] + [a.random() for _ in range(3)] + [a.standard_normal()]
    many = list(b.standard_normal(17)) + list(b.random(3)) + list(b.standard_normal(1))
    assert np.array(one).tobytes() == np.array(many).tobytes()


def _one_width(i, v, pk):
    """One profile's blurred_box_widths, halving by halving in numpy scalars, the sharp-profile
    test made at every halving (the function's general case)."""
    from scipy.special import erf

    i, v, pk = np.float64(i), np.float64(v), np.float64(pk)
    wmax = np.sqrt(12.0 * (v if v > 1e-9 else 0.0))
    if not (i > 0 and wmax > 0 and pk > 0):
        return np.nan

    def peak(w):
        sig2 = v - w * w / 12.0
        return i / w if sig2 <= 1e-12 else i / w * erf(w / (2.0 * np.sqrt(2.0 * sig2)))

    lo, hi = 1e-3 * wmax, wmax * (1 - 1e-9)
    if peak(hi) - pk >= 0 or peak(lo) - pk <= 0:
        return i / pk
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if peak(mid) > pk:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_blurred_box_widths_shortcut_is_bit_equal():
    from scipy.special import erf

    from signscale.size.references import blurred_box_widths

    rng = np.random.default_rng(11)
    for trial in range(60):
        n = int(rng.integers(1, 120))
        w, s, a = rng.uniform(0.5, 30, n), rng.uniform(0.05, 3, n), rng.uniform(0.3, 1, n)
        i, v = a * w, w * w / 12 + s * s
        pk = a * erf(w / (2 * np.sqrt(2) * s)) * rng.uniform(0.9, 1.02, n)
        if trial % 3 == 0:  # tiny spreads: profiles sharp within the bisection's range
            v = v * 10.0 ** -rng.uniform(3, 9, n)
        got = blurred_box_widths(i, v, pk)
        want = np.array([_one_width(*x) for x in zip(i, v, pk)])
        assert got.tobytes() == want.tobytes()


def test_min_channel_of_uint8_crops_is_numpys():
    from signscale.size.references import min_channel

    rng = np.random.default_rng(5)
    for k in range(300):
        a = rng.integers(0, 256, (int(rng.integers(1, 40)), int(rng.integers(1, 60)), 3), dtype=np.uint8)
        if k % 3 == 0:
            a[..., k % 2] = 3  # ties and a dark channel
        got = min_channel(a)
        assert got.dtype == np.uint8 and got.flags.c_contiguous and np.array_equal(got, a.min(axis=-1))
        assert np.array_equal(min_channel(a[:, ::-1]), a[:, ::-1].min(axis=-1))  # not contiguous: numpy
