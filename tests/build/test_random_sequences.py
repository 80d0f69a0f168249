"""Randomized build sequences: python -m pytest tests/build/test_random_sequences.py -p no:cacheprovider
(SEEDS=N for more seeds)."""
import os
import random

import pytest

from randseq import gen_steps, run_sequence

N = int(os.environ.get("SEEDS", "12"))  # per mode; more by hand: SEEDS=200


@pytest.mark.parametrize("mode", ["url", "local"])
@pytest.mark.parametrize("seed", range(N))
def test_random_sequence(seed, mode):
    rng = random.Random(f"{mode}-{seed}")
    n_images = rng.randint(6, 10)
    steps = gen_steps(rng, mode, n_images, rng.randint(8, 20))
    res = run_sequence(steps, mode, n_images)
    assert res is None, (res, steps[: res[0] + 1])
