"""The clearance: a measured value combined with the matched design record's, never below the road."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from signscale.assemble import spec_from_estimate
from signscale.size import SizingConfig
from signscale.size.config import Z90
from signscale.size.estimate import _clearance

CFG = SizingConfig()


def _rec(design, did):
    return next(r for r in design if r.design_id == did)


def _group_sigma(design, rec):
    vals = [r.clearance_m for r in design if r.structure_type == rec.structure_type and r.road_class == rec.road_class]
    return max(CFG.clearance_prior_sigma_m, float(np.std(vals)))


def test_inverse_variance_combination(design_catalog):
    rec = _rec(design_catalog, "cantilever_l-gen-03")
    sp = _group_sigma(design_catalog, rec)
    for measured, sigma in ((5.4, 0.05), (5.4, sp), (9.0, 4.0)):
        iv, d = _clearance(measured, sigma, rec, design_catalog, CFG)
        w = sp ** 2 / (sp ** 2 + sigma ** 2)
        assert iv.value == pytest.approx(w * measured + (1 - w) * rec.clearance_m, rel=1e-12)
        s = math.sqrt(1 / (1 / sp ** 2 + 1 / sigma ** 2))
        assert (iv.hi - iv.value) == pytest.approx(Z90 * s) and (iv.value - iv.lo) == pytest.approx(Z90 * s)
        assert d["measurement_weight"] == pytest.approx(w, abs=1e-4)
        assert d["source"] == ("detected" if w >= 0.5 else "design")
        assert d["design_prior"]["design_id"] == rec.design_id and "rejected" not in d
    # a precise measurement decides, a board tilt's metres-wide one barely moves the record's value
    assert _clearance(5.4, 0.05, rec, design_catalog, CFG)[0].value > 5.35
    assert abs(_clearance(9.0, 4.0, rec, design_catalog, CFG)[0].value - rec.clearance_m) < 0.02


def test_roadside_prior_spread_is_the_catalogs(design_catalog):
    rec = next(r for r in design_catalog if r.structure_type == "roadside" and r.road_class == "general")
    _, d = _clearance(2.0, 1.0, rec, design_catalog, CFG)
    assert d["design_prior"]["sigma_m"] == pytest.approx(_group_sigma(design_catalog, rec), abs=1e-3)
    assert d["design_prior"]["sigma_m"] > CFG.clearance_prior_sigma_m  # 1.8 … 2.5 m roadside clearances


def test_below_the_road_is_rejected(design_catalog):
    rec = _rec(design_catalog, "cantilever_l-gen-03")
    # a precise measurement below the road (a wrong pose): the record's clearance instead
    iv, d = _clearance(-3.5, 0.1, rec, design_catalog, CFG)
    assert iv.value == rec.clearance_m and d["measurement_weight"] == 0.0 and d["source"] == "design"
    assert "below the road" in d["rejected"]
    # a weak one below the road is outweighed by the record: no rejection needed
    iv, d = _clearance(-3.5, 12.0, rec, design_catalog, CFG)
    assert 4.9 < iv.value < rec.clearance_m and "rejected" not in d
    # without a record there is nothing to fall back on: no clearance, and why
    iv, d = _clearance(-0.2, 2.0, None, design_catalog, CFG)
    assert iv is None and d["source"] is None and "no design record" in d["rejected"]
    iv, d = _clearance(5.1, 2.0, None, design_catalog, CFG)
    assert iv.value == 5.1 and d["source"] == "detected" and d["measurement_weight"] == 1.0
    assert iv.lo == pytest.approx(5.1 - Z90 * 2.0)
    iv, _ = _clearance(1.0, 2.0, None, design_catalog, CFG)  # a wide interval ends at the road
    assert iv.lo == 0.0 and iv.hi == pytest.approx(1.0 + Z90 * 2.0)


def test_asset_takes_the_clearance_and_its_source(design_catalog, parts_catalog):
    """A sign whose measured clearance was below the road still assembles, at the record's
    clearance, with the clearance marked as coming from the design."""
    from conftest import CAM, make_scene

    from signscale.size import estimate_sign

    rec = _rec(design_catalog, "cantilever_l-gen-03")
    obs, _ = make_scene(rec, distance=25.0, lateral=-4.0, yaw=10.0, pitch=-2.25, refs=("text_line", "arrow"))
    est = estimate_sign(obs, replace(CAM, source="file"), parts_catalog, design_catalog, None)
    assert est.status == "ok" and est.clearance is not None
    c = est.basis_detail["clearance"]
    spec = spec_from_estimate(est)
    assert spec.clearance == pytest.approx(est.clearance.value)
    assert spec.info("clearance").source == c["source"]
    # the measured value forced below the road: the record's clearance, source design
    iv, d = _clearance(-2.0, 0.05, est.design, design_catalog, CFG)
    est.clearance, est.basis_detail["clearance"] = iv, d
    spec = spec_from_estimate(est)
    assert spec.clearance == est.design.clearance_m and spec.info("clearance").source == "design"


def test_unusable_or_extreme_measurements(design_catalog):
    rec = _rec(design_catalog, "cantilever_l-gen-03")
    sp = _group_sigma(design_catalog, rec)
    for measured, sigma in ((math.nan, 1.0), (5.2, math.nan), (math.inf, 1.0), (5.2, -1.0)):
        iv, d = _clearance(measured, sigma, rec, design_catalog, CFG)
        assert iv.value == rec.clearance_m and (iv.hi - iv.value) == pytest.approx(Z90 * sp)  # not a 0-width one
        assert d["source"] == "design" and d["measurement_weight"] == 0.0 and "no finite measurement" in d["rejected"]
        iv, d = _clearance(measured, sigma, None, design_catalog, CFG)
        assert iv is None and "no finite measurement" in d["rejected"]
    # a σ whose square underflows, and an exact one: the measurement, no division by zero
    for sigma in (1e-200, 0.0):
        iv, d = _clearance(5.2, sigma, rec, design_catalog, CFG)
        assert iv.value == pytest.approx(5.2) and iv.hi == pytest.approx(iv.lo) and d["source"] == "detected"
    # a prior σ of 0 (a one-record group and no floor) still combines
    iv, _ = _clearance(5.2, 0.3, rec, [rec], replace(CFG, clearance_prior_sigma_m=0.0))
    assert rec.clearance_m <= iv.value < 5.2


def test_an_annotated_board_keeps_its_clearance_source(design_catalog, parts_catalog):
    from conftest import CAM, make_scene

    from signscale.size import estimate_sign

    rec = _rec(design_catalog, "cantilever_l-gen-03")
    obs, _ = make_scene(rec, distance=25.0, lateral=-4.0, yaw=10.0, pitch=-2.25, refs=("text_line", "arrow"))
    est = estimate_sign(obs, replace(CAM, source="file"), parts_catalog, design_catalog, None)
    est.parts = [replace(p, source="annotated") if p.part == "board" else p for p in est.parts]
    est.basis_detail["clearance"] = {**est.basis_detail["clearance"], "source": "detected", "measurement_weight": 0.9}
    assert spec_from_estimate(est).info("clearance").source == "annotated"
    est.basis_detail["clearance"] = {**est.basis_detail["clearance"], "source": "design", "measurement_weight": 0.1}
    assert spec_from_estimate(est).info("clearance").source == "design"
