"""Interval calibration file: loading, defaults and bad files."""

from __future__ import annotations

import json

import pytest

from signscale.size.config import SizingConfig, load_calibration


@pytest.mark.parametrize("doc,expect", [
    pytest.param({"calibration_ok": 0.5, "calibration_fallback": 1.5, "fitted_on": "x"}, (0.5, 1.5), id="valid"),
    pytest.param(None, (1.0, 1.0), id="missing-file"),
])
def test_load_calibration(tmp_path, doc, expect):
    p = tmp_path / "cal.json"
    if doc is not None:
        p.write_text(json.dumps(doc))
    cfg = load_calibration(SizingConfig(), p)
    assert (cfg.calibration_ok, cfg.calibration_fallback) == expect
    assert (cfg.calibration_source == "uncalibrated") == (doc is None)


@pytest.mark.parametrize("text", [
    pytest.param("{not json", id="not-json"),
    pytest.param(json.dumps({"calibration_ok": 1.0}), id="missing-key"),
    pytest.param(json.dumps({"calibration_ok": -1, "calibration_fallback": 1}), id="out-of-range"),
])
def test_bad_calibration_file_names_the_problem(tmp_path, text):
    p = tmp_path / "cal.json"
    p.write_text(text)
    with pytest.raises(ValueError, match="cal.json"):
        load_calibration(SizingConfig(), p)
