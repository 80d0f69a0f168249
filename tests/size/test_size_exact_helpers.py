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
