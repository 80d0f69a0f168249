"""Every exported GLB passes the Khronos glTF-Validator and loads in three.js inside headless Chromium.

Needs ``node`` and the npm packages of the repo's package.json (``npm ci`` at the repo root)
and ``/usr/bin/chromium``; skips with the reason when they are absent.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import assemble_fixtures as fx
from signscale.assemble import asset_glb, read_asset, spec_from_estimate

KEYS = ["roadside", "roadside2", "cantilever_l", "cantilever_f", "gantry"]
CASES = [(k, t) for k in KEYS for t in (False, True)]
IDS = [f"{k}-{'textured' if t else 'plain'}" for k, t in CASES]
MM = 1e-3


def _texture() -> np.ndarray:
    img = np.zeros((64, 128, 3), np.uint8)
    img[..., 2] = 150
    img[8:24, 8:60] = 255
    return img


@pytest.fixture(scope="module")
def assets(tmp_path_factory, design_by_type):
    """(key, textured) → (spec, path, trimesh-side info) for one asset of each case."""
    d = tmp_path_factory.mktemp("glb")
    out = {}
    for key, textured in CASES:
        rec = design_by_type[key]
        est = fx.make_estimate(rec, sign_id=f"{key}-{int(textured)}", w=rec.board_width_mm / 1000 * 1.05,
                               h=rec.board_height_mm / 1000)
        spec = spec_from_estimate(est)
        data = asset_glb(spec, texture=_texture() if textured else None)
        path = d / f"{spec.sign_id}.glb"
        path.write_bytes(data)
        out[(key, textured)] = (spec, path, read_asset(data))
    return out


def _node(script: str, args: list[str], timeout: float) -> dict:
    proc = subprocess.run(["node", str(fx.REPO / "tests" / "js" / script), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=fx.REPO)
    if proc.returncode not in (0, 1) or not proc.stdout.strip():
        pytest.fail(f"{script} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def validator_results(assets):
    reason = fx.have_node_modules("gltf-validator")
    if reason:
        pytest.skip(reason)
    res = _node("validate_glb.mjs", [str(p) for _, p, _ in assets.values()], timeout=120)
    return {r["file"]: r for r in res["results"]}


@pytest.fixture(scope="module")
def browser_results(assets):
    reason = fx.have_node_modules("three", "playwright-core")
    if reason:
        pytest.skip(reason)
    if not fx.CHROMIUM.is_file():
        pytest.skip(f"{fx.CHROMIUM} not installed (CI: apt-get install chromium)")
    res = _node("three_load.mjs", [str(p) for _, p, _ in assets.values()], timeout=180)
    return {r["file"]: r for r in res["results"]}


@pytest.mark.parametrize("key, textured", CASES, ids=IDS)
def test_khronos_validator_reports_no_errors_or_warnings(assets, validator_results, key, textured):
    _, path, _ = assets[(key, textured)]
    r = validator_results[str(path)]
    problems = [m for m in r["messages"] if m["severity"] <= 1]
    assert (r["errors"], r["warnings"]) == (0, 0), problems


@pytest.mark.parametrize("key, textured", CASES, ids=IDS)
def test_three_js_reads_names_extras_and_metric_bounds(assets, browser_results, key, textured):
    spec, path, info = assets[(key, textured)]
    r = browser_results[str(path)]
    assert r["ok"], r["error"]
    assert set(r["nodes"]) == set(info["nodes"])
    assert r["parents"]["structure"] == spec.sign_id and r["parents"]["board_front"] == "board"
    # extras arrive as userData, unchanged (GLTFLoader adds the node's glTF name as userData.name)
    for name, extras in info["extras"].items():
        got = dict(r["userData"][name])
        assert got.pop("name", name) == name
        assert got == extras, name
    b = {k: np.array(v) for k, v in r["bounds"].items()}
    size = lambda n: b[n][1] - b[n][0]  # noqa: E731
    np.testing.assert_allclose(size("board"), [spec.board_width, spec.board_height, spec.board_thickness], atol=MM)
    assert b["board"][0][1] == pytest.approx(spec.clearance, abs=MM)
    np.testing.assert_allclose(size("column_0"), [spec.column_diameter, spec.column_height, spec.column_diameter],
                               atol=MM)
    if spec.arm_count:
        np.testing.assert_allclose(size("arm_0"), [spec.arm_length, spec.arm_diameter, spec.arm_diameter], atol=MM)
    if spec.column_count == 2:
        assert b["column_1"][0][0] - b["column_0"][0][0] == pytest.approx(spec.column_spacing, abs=MM)
    np.testing.assert_allclose(np.array(r["sceneBounds"]), info["bounds"], atol=MM)
    assert r["sceneBounds"][0][1] == pytest.approx(0.0, abs=MM)  # stands on the road surface


def _repack(data: bytes, edit) -> bytes:
    """A GLB with its JSON chunk changed by ``edit(tree)`` (binary chunk kept)."""
    import struct

    n, _ = struct.unpack_from("<I4s", data, 12)
    tree = json.loads(data[20:20 + n])
    edit(tree)
    js = json.dumps(tree).encode()
    js += b" " * (-len(js) % 4)
    rest = data[20 + n:]
    body = struct.pack("<I4s", len(js), b"JSON") + js + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def test_validator_harness_catches_a_broken_asset(assets, tmp_path):
    if fx.have_node_modules("gltf-validator"):
        pytest.skip(fx.have_node_modules("gltf-validator"))
    _, path, _ = assets[("gantry", False)]

    def wrong_bounds(tree):
        acc = tree["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        tree["accessors"][acc]["max"] = [v + 1.0 for v in tree["accessors"][acc]["max"]]

    bad = tmp_path / "bad.glb"
    bad.write_bytes(_repack(path.read_bytes(), wrong_bounds))
    r = _node("validate_glb.mjs", [str(bad)], timeout=60)["results"][0]
    assert r["errors"] >= 1 and any(m["code"] == "ACCESSOR_MAX_MISMATCH" for m in r["messages"])
