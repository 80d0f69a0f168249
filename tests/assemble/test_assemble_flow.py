"""``signscale asset rebuild``: the run's tables are the editable source of its assets."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

import assemble_fixtures as fx
from flows.assets import make_asset_task, rebuild_assets_flow, rebuild_task
from signscale import schema
from signscale.assemble import read_asset, spec_from_estimate
from signscale.workspace import RunDir

KEYS = ["roadside", "roadside2", "cantilever_l", "cantilever_f", "gantry"]
MM = 1e-3


def _photo(path, quad) -> None:
    """A photo with a blue board (white top-left quadrant) seen in perspective at ``quad``."""
    board = np.zeros((200, 300, 3), np.uint8)
    board[:] = (160, 60, 20)
    board[:100, :150] = 255
    m = cv2.getPerspectiveTransform(np.float32([[0, 0], [300, 0], [300, 200], [0, 200]]), np.float32(quad))
    cv2.imwrite(str(path), cv2.warpPerspective(board, m, (640, 480)))


@pytest.fixture
def run(tmp_path, design_by_type):
    """A run folder with one sign per structure type, a failed sign, and a sign naming no known design."""
    images = tmp_path / "images"
    images.mkdir()
    quad = [[100.0, 90.0], [520.0, 120.0], [500.0, 380.0], [120.0, 400.0]]
    signs, parts = [], []
    for k, key in enumerate(KEYS):
        rec = design_by_type[key]
        est = fx.make_estimate(rec, sign_id=f"s{k}-{key}", w=rec.board_width_mm / 1000 * 1.1,
                               h=rec.board_height_mm / 1000 * 0.9,
                               column_height=rec.column_length_mm / 1000 if key == "cantilever_f" else None)
        s, p = fx.rows_of(est, image=f"img{k}.jpg")
        s["board_quad"] = [v for xy in quad for v in xy]
        _photo(images / f"img{k}.jpg", quad)
        signs.append(s)
        parts += p
    signs.append({"image": "bad.jpg", "sign_id": "failed-0", "status": "failed", "basis": "failed:no_reference"})
    ghost, _ = fx.rows_of(fx.make_estimate(design_by_type["gantry"], sign_id="ghost-0"), image="ghost.jpg")
    ghost["design_id"] = "gantry-nowhere-99"
    signs.append(ghost)
    r = RunDir(tmp_path / "run")
    schema.write_table(signs, r.signs, "signs")
    schema.write_table(parts, r.parts, "parts")
    schema.write_table([{"image": "x.jpg", "stage": "detect", "error": "E", "message": "m"}], r.failures, "failures")
    return r, images


def _rebuild(r, **kw):
    return rebuild_task.fn(str(r.root), kw.get("texture", False), kw.get("images"), None)


def test_rebuild_writes_every_buildable_asset_and_the_handoff(run):
    r, _ = run
    rep = _rebuild(r)
    assert rep["rebuilt"] == len(KEYS) and [s["sign_id"] for s in rep["skipped"]] == ["failed-0"]
    assert [f["error"] for f in rep["failures"]] == ["unknown_design"]
    signs = {s["sign_id"]: s for s in schema.read_table(r.signs, "signs").to_pylist()}
    for k, key in enumerate(KEYS):
        sid = f"s{k}-{key}"
        assert signs[sid]["asset"] == f"assets/{sid}.glb" and r.asset(sid).is_file()
    assert signs["ghost-0"]["asset"] is None and signs["failed-0"]["asset"] is None
    sig = schema.read_table(r.signals, "signals").to_pylist()
    assert sorted(s["sign_id"] for s in sig) == sorted(f"s{k}-{key}" for k, key in enumerate(KEYS))
    root = ET.fromstring(r.signals_xml.read_text().split("\n", 2)[2])
    assert len(root.findall("signal")) == len(KEYS)
    fails = schema.read_table(r.failures, "failures").to_pylist()
    assert {(f["stage"], f["error"]) for f in fails} == {("detect", "E"), ("assemble", "unknown_design")}


def test_editing_column_height_in_signs_changes_the_glb(run):
    r, _ = run
    _rebuild(r)
    before = {p.name: p.read_bytes() for p in r.assets.iterdir()}
    signs = schema.read_table(r.signs, "signs").to_pylist()
    target = next(s for s in signs if s["sign_id"].endswith("cantilever_l"))
    new_h = 9.75
    target["column_height_m"] = new_h
    schema.write_table(signs, r.signs, "signs")
    rep = _rebuild(r)
    assert rep["conflicts"] == []
    info = read_asset(r.asset(target["sign_id"]))
    col = info["node_bounds"]["column_0"]
    assert col[1][1] - col[0][1] == pytest.approx(new_h, abs=MM)
    assert info["extras"]["column_0"]["dimensions_m"]["height"] == pytest.approx(new_h)
    assert info["node_bounds"]["arm_0"][1][1] == pytest.approx(new_h, abs=MM)  # the arm rides on the column top
    after = {p.name: p.read_bytes() for p in r.assets.iterdir()}
    changed = {n for n in after if after[n] != before.get(n)}
    assert changed == {f"{target['sign_id']}.glb"}


def test_edit_in_signs_that_contradicts_parts_is_reported(run):
    r, _ = run
    signs = schema.read_table(r.signs, "signs").to_pylist()
    target = next(s for s in signs if s["sign_id"].endswith("cantilever_f"))
    target["column_height_m"] += 0.5  # the parts row still has the old measured length
    schema.write_table(signs, r.signs, "signs")
    rep = _rebuild(r)
    assert len(rep["conflicts"]) == 1 and target["sign_id"] in rep["conflicts"][0]
    ex = read_asset(r.asset(target["sign_id"]))["extras"]
    assert ex["column_0"]["dimensions_m"]["height"] == pytest.approx(target["column_height_m"])
    assert ex["column_0"]["sources"]["height"] == "annotated"


def test_editing_arm_length_in_parts_changes_the_glb(run):
    r, _ = run
    parts = schema.read_table(r.parts, "parts").to_pylist()
    sid = next(s["sign_id"] for s in schema.read_table(r.signs, "signs").to_pylist() if s["sign_id"].endswith("_l"))
    parts.append({"sign_id": sid, "part_id": "arm-0", "part": "arm", "source": "annotated", "length_m": 7.5,
                  "diameter_m": 0.2})
    schema.write_table(parts, r.parts, "parts")
    _rebuild(r)
    nb = read_asset(r.asset(sid))["node_bounds"]["arm_0"]
    np.testing.assert_allclose(nb[1] - nb[0], [7.5, 0.2, 0.2], atol=MM)


def test_a_bad_edit_fails_that_sign_only_and_removes_its_stale_glb(run):
    r, _ = run
    _rebuild(r)
    signs = schema.read_table(r.signs, "signs").to_pylist()
    bad = next(s for s in signs if s["sign_id"].endswith("gantry"))
    bad["board_width_m"] = 80.0  # wider than the gantry span
    schema.write_table(signs, r.signs, "signs")
    rep = _rebuild(r)
    assert rep["rebuilt"] == len(KEYS) - 1
    assert rep["removed_assets"] == [f"assets/{bad['sign_id']}.glb"] and not r.asset(bad["sign_id"]).exists()
    msgs = [f["message"] for f in rep["failures"] if f["error"] == "bad_spec"]
    assert len(msgs) == 1 and "does not fit between the legs" in msgs[0]
    row = next(s for s in schema.read_table(r.signs, "signs").to_pylist() if s["sign_id"] == bad["sign_id"])
    assert row["asset"] is None


def test_unsafe_sign_id_is_a_failure_not_a_path(run):
    r, _ = run
    signs = schema.read_table(r.signs, "signs").to_pylist()
    signs[0]["sign_id"] = "../escape"
    schema.write_table(signs, r.signs, "signs")
    rep = _rebuild(r)
    assert any(f["error"] == "bad_sign_id" for f in rep["failures"])
    assert not (r.root / "escape.glb").exists()


def test_rebuild_with_texture_puts_the_photo_on_the_board(run):
    r, images = run
    rep = _rebuild(r, texture=True, images=str(images))
    assert rep["rebuilt"] == len(KEYS) and rep["textured"]
    import json
    import struct

    data = r.asset("s2-cantilever_l").read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    assert len(tree["images"]) == 1
    assert read_asset(data)["extras"]["s2-cantilever_l"]["textured"] is True


def test_texture_problems_fail_the_sign_with_the_reason(run):
    r, images = run
    (images / "img0.jpg").unlink()
    rep = _rebuild(r, texture=True, images=str(images))
    tex = [f for f in rep["failures"] if f["error"] == "texture"]
    assert len(tex) == 1 and "s0-roadside" in tex[0]["message"] and rep["rebuilt"] == len(KEYS) - 1


@pytest.mark.parametrize("kw, exc, message", [
    ({"texture": True}, ValueError, "--texture needs --images"),
    ({"texture": True, "images": "/nonexistent/images"}, FileNotFoundError, "images folder not found"),
], ids=["texture-without-images", "missing-images"])
def test_whole_run_input_errors(run, kw, exc, message):
    r, _ = run
    with pytest.raises(exc, match=message):
        _rebuild(r, **kw)


def test_not_a_run_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a signscale build folder"):
        rebuild_task.fn(str(tmp_path), False, None, None)


def test_make_asset_task_writes_the_glb_and_returns_the_signal(tmp_path, design_by_type):
    est = fx.make_estimate(design_by_type["cantilever_f"], sign_id="task-1")
    out = make_asset_task.fn(est, str(tmp_path), geo={"lat": 35.0, "lon": 139.0, "heading_deg": 180.0})
    assert out["asset"] == "assets/task-1.glb" and (tmp_path / out["asset"]).stat().st_size == out["bytes"]
    assert out["signal"]["lat"] == 35.0 and out["signal"]["width"] == pytest.approx(est.board_width.value)
    ex = read_asset(tmp_path / out["asset"])["extras"]["task-1"]
    assert ex["heading_deg"] == 180.0
    spec = spec_from_estimate(est)
    assert make_asset_task.fn(spec, str(tmp_path))["bytes"] > 0


def test_cli_asset_rebuild_runs_the_flow(run, prefect_harness, capsys):
    from signscale.cli import main

    r, _ = run
    assert main(["asset", "rebuild", str(r.root)]) == 0
    assert f"{len(KEYS)} asset(s) rebuilt" in capsys.readouterr().out
    assert main(["asset", "rebuild", str(r.root / "nowhere")]) == 2
    assert "not a signscale build folder" in capsys.readouterr().err
    rep = rebuild_assets_flow(run_dir=str(r.root))
    assert rep["rebuilt"] == len(KEYS)
