"""Detected text lines carry no script: romaji lines are recognised by their relative height."""

from __future__ import annotations

import numpy as np
import pytest

from signscale.size.model import Observation
from signscale.size.references import _latin_lines_by_height


def _line(v0: float, h: float, script: str | None = None) -> Observation:
    q = np.array([[0.1, v0], [0.6, v0], [0.6, v0 + h], [0.1, v0 + h]])
    return Observation("text_line", q, "board", attributes={"script": script} if script else {})


@pytest.mark.parametrize("lines, latin", [
    pytest.param([(0.1, 0.12), (0.25, 0.06), (0.4, 0.12), (0.55, 0.06)], {1, 3}, id="kanji-and-romaji"),
    pytest.param([(0.1, 0.12), (0.3, 0.11)], set(), id="kanji-only"),
    pytest.param([(0.1, 0.06)], set(), id="single-line-undecided"),
    pytest.param([(0.1, 0.12), (0.3, 0.09)], set(), id="within-ratio"),
])
def test_latin_by_relative_height(lines, latin):
    obs = [_line(v, h) for v, h in lines]
    assert _latin_lines_by_height(obs, plane=None) == latin


def test_script_attribute_wins_and_is_not_guessed():
    obs = [_line(0.1, 0.12), _line(0.3, 0.06, script="ja"), _line(0.5, 0.05)]
    assert _latin_lines_by_height(obs, plane=None) == {2}


def test_detected_calibration_is_read_and_validated(tmp_path):
    import json

    from signscale.size.config import SizingConfig, load_calibration

    p = tmp_path / "cal.json"
    p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0, "calibration_detected": 1.4}))
    cfg = load_calibration(SizingConfig(), p)
    assert (cfg.calibration_ok, cfg.calibration_detected) == (0.2, 1.4)
    p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0}))
    assert load_calibration(SizingConfig(), p).calibration_detected is None
    p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0, "calibration_detected": 99}))
    with pytest.raises(ValueError, match="calibration_detected"):
        load_calibration(SizingConfig(), p)
    p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0, "fallback_temperature_detected": 8}))
    assert load_calibration(SizingConfig(), p).fallback_temperature_detected == 8.0
    for bad in ("hot", 0.01, float("nan")):
        p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0,
                                 "fallback_temperature_detected": bad}))
        with pytest.raises(ValueError, match="fallback_temperature_detected"):
            load_calibration(SizingConfig(), p)
    p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0, "snap_temperature_detected": 2}))
    assert load_calibration(SizingConfig(), p).snap_temperature_detected == 2.0
    p.write_text(json.dumps({"calibration_ok": 0.2, "calibration_fallback": 1.0, "snap_temperature_detected": -1}))
    with pytest.raises(ValueError, match="snap_temperature_detected"):
        load_calibration(SizingConfig(), p)


@pytest.mark.parametrize("attrs, expected", [
    pytest.param({"box_crop_px": [10, 20, 40, 32]}, (30.0, 12.0), id="crop-box"),
    pytest.param({}, None, id="annotated-no-crop"),
    pytest.param({"box_crop_px": [10, 20, 10, 32]}, None, id="degenerate"),
])
def test_board_stage_box_resolution(attrs, expected):
    from signscale.size.references import _crop_box_px

    o = Observation("text_line", np.zeros((4, 2)), "board", attributes=attrs)
    assert _crop_box_px(o) == expected


@pytest.mark.parametrize("field", ["fallback_temperature", "fallback_temperature_detected", "snap_temperature",
                                   "snap_temperature_detected"])
@pytest.mark.parametrize("bad", [0, -1.0, float("inf"), "hot"])
def test_a_temperature_must_be_positive(field, bad):
    from signscale.size.config import SizingConfig

    with pytest.raises(ValueError, match=field):
        SizingConfig(**{field: bad})
