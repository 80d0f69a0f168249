"""Crash safety and concurrency with real processes: SIGKILL of a conversion and of a training,
two builds on one output folder. (The SIGKILL-and-resume test of the build itself is in
tests/build/test_build_flow.py.)"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rel_helpers import SIGNSCALE, cli_env, snapshot

from signscale import schema


def _wait_for(pred, proc, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return
        if proc.poll() is not None:
            pytest.fail(f"process ended (rc {proc.returncode}) before {what}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")


# ------------------------------------------------------------------ conversion
@pytest.fixture(scope="module")
def native_set(tmp_path_factory):
    """A native annotation set of 80 images (board + column each), big enough to kill mid-way."""
    from make_corpus import BOARD, COLUMN, H, W, _encode, _Img, _native, _pil, _scene

    d = tmp_path_factory.mktemp("native-set")
    (d / "images").mkdir()
    ims = []
    for i in range(160):  # enough work after the output folder appears to be killed midway on an idle machine
        name = f"scene_{i:03d}.jpg"
        (d / "images" / name).write_bytes(_encode(_pil(_scene(1000 + i, (W, H))), "JPEG", quality=85))
        dx = float(i % 20)
        ims.append(_Img(name, W, H, [("b", "board", [[x + dx, y] for x, y in BOARD]), ("c", "column", COLUMN)]))
    ims.append(_Img("missing.jpg", W, H, [("b", "board", BOARD)]))  # one invalid item too
    (d / "annotations.json").write_text(_native(ims))
    return d


def _dataset_state(out: Path) -> dict:
    """What a conversion produced, without the absolute output path written into data.yaml/report."""
    state = {}
    for rel, digest in snapshot(out).items():
        if rel.endswith("data.yaml"):
            text = (out / rel).read_text()
            state[rel] = "\n".join(ln for ln in text.splitlines() if not ln.startswith("path:"))
        elif rel != "convert_report.json":
            state[rel] = digest
    rep = json.loads((out / "convert_report.json").read_text())
    state["report"] = {k: rep[k] for k in ("valid_parts", "invalid", "per_class", "per_split", "images")}
    return state


@pytest.mark.parametrize("seed", [1, 2])
def test_convert_killed_midway_then_rerun_equals_clean_run(seed, native_set, prefect_harness, prefect_api_url,
                                                           tmp_path):
    from flows.convert_annotations import convert_flow

    clean = tmp_path / "clean"
    convert_flow(src=str(native_set), fmt="native", out=str(clean))
    out = tmp_path / "killed"
    proc = subprocess.Popen(SIGNSCALE + ["convert", str(native_set), "--from", "native", "--out", str(out)],
                            env=cli_env(prefect_api_url), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for(lambda: out.exists(), proc, 300, "the conversion to start writing")
    time.sleep(random.Random(seed).uniform(0.0, 0.3))
    assert proc.poll() is None, "the conversion finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    print("killed run left:", sorted(p.relative_to(out).as_posix() for p in out.iterdir()))
    # whatever the killed run left is whole: every table/JSON present is readable
    for name, table in (("annotations.parquet", "annotations"), ("invalid.parquet", "invalid")):
        if (out / name).exists():
            schema.read_table(out / name, table)
    for name in ("annotations.json", "convert_report.json"):
        if (out / name).exists():
            json.loads((out / name).read_text())
    convert_flow(src=str(native_set), fmt="native", out=str(out))
    assert _dataset_state(out) == _dataset_state(clean)
    leftovers = [p for p in out.rglob(".*") if ".tmp" in p.name or ".old-" in p.name]
    assert not leftovers, leftovers


# ------------------------------------------------------------------ training
def test_training_killed_midway_leaves_the_registry_unchanged(tmp_path):
    pytest.importorskip("ultralytics", reason="the train extra is not installed")
    from signscale.detect.registry import Registry
    from signscale.detect.toy import make_toy_dataset

    ds = make_toy_dataset(tmp_path / "toy", n={"train": 8, "val": 2, "test": 0}, seed=3)
    models = tmp_path / "models"
    models.mkdir()
    (models / "scene-old").mkdir()
    (models / "scene-old" / "model.onnx").write_bytes(b"placeholder onnx bytes")
    reg = Registry(models)
    reg.add({"model_id": "scene-old", "stage": "scene", "path": "scene-old/model.onnx", "dataset_hash": "x",
             "params": {}, "metrics": {}, "files": {}, "parent_model": None, "notes": None, "imgsz": 64})
    reg.promote("scene-old")
    before = snapshot(models)
    rows_before = reg.rows()
    code = ("import sys; from signscale.detect.train import train_stage; "
            "train_stage(sys.argv[1], 'scene', sys.argv[2], epochs=300, imgsz=64, batch=4)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(ds.yolo_scene_pose / "data.yaml"), str(models)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = lambda: [p for p in models.glob(".scene-*.partial") if (p / "run").is_dir()]  # noqa: E731
    try:
        _wait_for(lambda: bool(partial()), proc, 300, "training to start")
        time.sleep(random.Random(0).uniform(0.5, 2.0))
        assert proc.poll() is None, "training finished before it could be killed"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    after = snapshot(models)
    visible = {k: v for k, v in after.items() if not k.startswith(".")}
    assert visible == {k: v for k, v in before.items() if not k.startswith(".")}, "registry or models changed"
    assert Registry(models).rows() == rows_before
    assert schema.read_table(models / "registry.parquet", "registry").num_rows == 1
    # the killed run's partial folder (its checkpoints) is what the next training removes first
    from signscale.detect.train import remove_stale_partials
    from signscale.workspace import ModelsDir

    left = sorted(models.glob(".scene-*.partial"))
    assert left and remove_stale_partials(ModelsDir(models)) == left
    assert not list(models.glob(".*.partial"))


# ------------------------------------------------------------------ concurrency
def test_second_concurrent_build_is_refused_with_a_clear_message(corpus, build_models, prefect_api_url, tmp_path):
    """Build A holds the folder (paused with SIGSTOP while holding the lock); build B, a real second
    process, must stop with one clear line and write nothing; A then finishes normally."""
    root, _ = corpus
    images = tmp_path / "imgs"
    images.mkdir()
    for p in sorted((root / "build" / "images").glob("good_*.jpg")):
        shutil.copy2(p, images / p.name)
    out = tmp_path / "out"
    env = cli_env(prefect_api_url)
    cmd = SIGNSCALE + ["build", str(images), "--out", str(out), "--model", str(build_models), "--batch-size", "1"]
    a = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lock = out / ".lock"
    try:
        _wait_for(lambda: lock.is_file() and f"pid {a.pid} " in lock.read_text(), a, 300, "build A to take the lock")
        os.kill(a.pid, signal.SIGSTOP)
        state = snapshot(out)
        b = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert snapshot(out) == state, "the refused build wrote into the folder"
    finally:
        os.kill(a.pid, signal.SIGCONT)
    assert b.returncode != 0
    lines = [ln for ln in b.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, b.stderr[-2000:]
    assert "another build is writing" in lines[0] and f"pid {a.pid}" in lines[0] and str(out) in lines[0]
    _, a_err = a.communicate(timeout=300)
    assert a.returncode == 0, a_err[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["images"] == 4 and report["processed"] == 4 and report["failures"] == 0
    for name in ("signs", "parts", "failures", "signals"):
        schema.read_table(out / f"{name}.parquet", name)
