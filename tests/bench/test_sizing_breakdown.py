"""The sizing benchmark's account of the p90 tail: cut boards (a quad edge inside the board)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bs():
    spec = importlib.util.spec_from_file_location("bench_sizing_under_test", REPO / "bench" / "bench_sizing.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TRUTH = np.array([[100.0, 50.0], [300.0, 60.0], [300.0, 160.0], [100.0, 150.0]])  # a sheared board


def _cut(truth, u1):
    """The truth quad's part left of board coordinate u = u1 (its right edge moved inward)."""
    tl, tr, br, bl = truth
    return np.array([tl, tl + u1 * (tr - tl), bl + u1 * (br - bl), bl])


def test_quad_inset_zero_on_the_board_and_the_cut_fraction_otherwise(bs):
    assert bs.quad_inset(TRUTH, TRUTH) == pytest.approx(0.0, abs=1e-9)
    assert bs.quad_inset(_cut(TRUTH, 0.6), TRUTH) == pytest.approx(0.4, abs=1e-9)
    bigger = TRUTH + np.array([[-10, -5], [10, -5], [10, 5], [-10, 5]])  # every edge outside
    assert bs.quad_inset(bigger, TRUTH) < 0
    assert bs.quad_inset(TRUTH, np.zeros((4, 2))) is None  # degenerate truth


def test_breakdown_counts_cut_boards_beyond_and_the_uncut_within(bs):
    rows = [
        {"w": 1.0, "tw": 1.0, "h": 1.0, "th": 1.0, "class_ok": True, "q_inset": 0.0},  # within
        {"w": 0.6, "tw": 1.0, "h": 1.0, "th": 1.0, "class_ok": True, "q_inset": 0.4, "qw": 0.6},  # cut, W off
        {"w": 1.5, "tw": 1.0, "h": 1.5, "th": 1.0, "class_ok": False, "q_inset": 0.01},  # wrong class, not cut
        {"w": 1.0, "tw": 1.0, "h": 1.0, "th": 1.0, "class_ok": True, "q_inset": 0.2},  # cut, still within
        {"tw": 1.0, "th": 1.0, "q_inset": 0.5},  # not sized: not counted
    ]
    b = bs.p90_breakdown(rows, 0.08)
    assert b["sized"] == 4 and b["cut_boards"] == 2
    assert b["w"] == {"within": 2, "wrong_class": 1, "quad_extent": 1, "right_class_other": 0,
                      "beyond_cut": 1, "within_uncut": 1}
    assert b["h"]["within"] == 3 and b["h"]["beyond_cut"] == 0 and b["h"]["within_uncut"] == 1
