"""Training + export + registry (tiny toy data), dataset hashing, registry updates."""

from __future__ import annotations

import json
import shutil

import pytest

from signscale import schema
from signscale.detect.data import DatasetError, dataset_hash, resolve_data_yaml, stages_of
from signscale.detect.registry import Registry, RegistryError
from signscale.hashing import sha256_file
from signscale.detect.train import TrainError, train_stage


@pytest.mark.parametrize("stage", ["scene", "board", "structure"])
def test_training_wrote_model_and_registry_row(trained, toy_ds, stage):
    out, res = trained
    reg = Registry(out)
    row = reg.get(res[stage]["model_id"])
    assert row["stage"] == stage and row["promoted"] is True and row["imgsz"] == 64
    data = {"scene": toy_ds.yolo_scene_pose, "board": toy_ds.yolo_board, "structure": toy_ds.yolo_structure}[stage]
    assert row["dataset_hash"] == dataset_hash(data / "data.yaml")
    files = json.loads(row["files"])
    assert {f.split("/")[-1] for f in files} >= {"model.onnx", "weights.pt", "best.pt"}
    for rel, digest in files.items():
        assert sha256_file(out / rel) == digest
    params = json.loads(row["params"])
    assert params["epochs"] == 1 and params["seed"] == 0 and params["opset"] == 17
    metrics = json.loads(row["metrics"])
    assert 0.0 <= metrics["onnx"]["map50"] <= 1.0 and metrics["onnx"]["split"] == "test"
    assert (out / f"{stage}.onnx").read_bytes() == reg.file(row).read_bytes()
    assert schema.table_name(reg.path) == "registry"


@pytest.mark.parametrize("stage,which,imgsz,epochs,match", [
    ("scene", "board", 64, 1, "board-stage set"),
    ("board", "board", 70, 1, "multiple of 32"),
    ("board", "board", 64, 0, "epochs and batch"),
    ("nope", "board", 64, 1, "unknown stage"),
], ids=["stage-mismatch", "bad-imgsz", "zero-epochs", "unknown-stage"])
def test_train_rejects_bad_arguments(toy_ds, tmp_path, stage, which, imgsz, epochs, match):
    y = (toy_ds.yolo_board if which == "board" else toy_ds.yolo_scene_pose) / "data.yaml"
    with pytest.raises(TrainError, match=match):
        train_stage(y, stage, tmp_path, epochs=epochs, imgsz=imgsz, batch=4)
    assert not (tmp_path / "registry.parquet").exists()


def test_failed_export_leaves_registry_unchanged(models_copy, toy_ds, monkeypatch):
    from ultralytics import YOLO

    out, _ = models_copy
    before = (out / "registry.parquet").read_bytes()

    def boom(self, **kw):
        raise RuntimeError("simulated crash during export")

    monkeypatch.setattr(YOLO, "export", boom)
    with pytest.raises(TrainError, match="simulated crash"):
        train_stage(toy_ds.yolo_board / "data.yaml", "board", out, epochs=1, imgsz=64, batch=4)
    assert (out / "registry.parquet").read_bytes() == before
    assert len([p for p in out.iterdir() if p.is_dir() and p.name.startswith("board-")]) == 1
    assert not list(out.glob(".*.partial")), "a failed training removes its partial folder"


def test_stale_partial_folders_of_dead_trainings_are_removed(tmp_path):
    import os
    import socket
    import subprocess
    import sys

    from signscale.detect.train import OWNER_FILE, remove_stale_partials
    from signscale.workspace import ModelsDir

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    owners = {"dead": {"pid": dead.pid, "host": socket.gethostname()},
              "live": {"pid": os.getpid(), "host": socket.gethostname()},
              "elsewhere": {"pid": dead.pid, "host": socket.gethostname() + "-other"},
              "unreadable": "{not json",
              "bogus-pid": {"pid": 10 ** 30, "host": socket.gethostname()}}
    for name, owner in owners.items():
        d = tmp_path / f".board-{name}.partial"
        (d / "run").mkdir(parents=True)
        (d / OWNER_FILE).write_text(owner if isinstance(owner, str) else json.dumps(owner))
    (tmp_path / ".board-noowner.partial").mkdir()
    assert remove_stale_partials(ModelsDir(tmp_path)) == [tmp_path / ".board-dead.partial"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".board-bogus-pid.partial", ".board-elsewhere.partial",
                                                          ".board-live.partial", ".board-noowner.partial",
                                                          ".board-unreadable.partial"]
    assert remove_stale_partials(ModelsDir(tmp_path / "missing")) == []


@pytest.mark.parametrize("change", ["label", "image", "move", "none"])
def test_dataset_hash(toy_ds, tmp_path, change):
    src = toy_ds.yolo_board
    dst = tmp_path / "board"
    shutil.copytree(src, dst)
    y = dst / "data.yaml"
    y.write_text(y.read_text().replace(str(src.resolve()), str(dst.resolve())))
    if change == "label":
        lab = next((dst / "labels" / "train").glob("*.txt"))
        lab.write_text(lab.read_text().replace("0 ", "1 ", 1))
    elif change == "image":
        img = next((dst / "images" / "test").glob("*.png"))
        img.write_bytes(img.read_bytes() + b"\0")
    same = dataset_hash(y) == dataset_hash(src / "data.yaml")
    assert same == (change in ("move", "none"))


@pytest.mark.parametrize("arg,stage,expect", [
    ("folder", "scene", "scene_pose/data.yaml"), ("folder", "board", "board/data.yaml"),
    ("pose-yaml", "scene", "scene_pose/data.yaml"),
    ("folder", "structure", "structure/data.yaml"),
    ("pose-yaml", "board", DatasetError), ("missing", "scene", DatasetError), ("empty-dir", "board", DatasetError),
], ids=["folder-scene", "folder-board", "yaml", "folder-structure", "yaml-wrong-stage", "missing", "no-yolo-sets"])
def test_resolve_data_yaml(toy_ds, tmp_path, arg, stage, expect):
    p = {"folder": toy_ds.root, "pose-yaml": toy_ds.yolo_scene_pose / "data.yaml", "missing": tmp_path / "x",
         "empty-dir": tmp_path}[arg]
    if expect is DatasetError:
        with pytest.raises(DatasetError):
            resolve_data_yaml(p, stage)
    else:
        assert resolve_data_yaml(p, stage).as_posix().endswith(expect)


def test_stages_of(toy_ds, tmp_path):
    assert stages_of(toy_ds.root, "all") == stages_of(toy_ds.root, "both") == ["scene", "board", "structure"]
    assert stages_of(toy_ds.yolo_board / "data.yaml", "all") == ["board"]
    assert stages_of(toy_ds.yolo_structure / "data.yaml", "all") == ["structure"]
    assert stages_of(toy_ds.root, "structure") == ["structure"]
    old = tmp_path / "old"  # converted before the structure stage existed: scene and board only
    shutil.copytree(toy_ds.root, old)
    shutil.rmtree(old / "yolo" / "structure")
    assert stages_of(old, "all") == ["scene", "board"]
    with pytest.raises(DatasetError):
        stages_of(toy_ds.root, "everything")


@pytest.mark.parametrize("op", ["duplicate", "promote-unknown", "update-unknown", "get-unknown"])
def test_registry_errors(models_copy, op):
    out, res = models_copy
    reg = Registry(out / "registry.parquet")
    row = reg.get(res["board"]["model_id"])
    before = reg.path.read_bytes()
    with pytest.raises(RegistryError):
        if op == "duplicate":
            reg.add({k: row[k] for k in ("model_id", "stage", "path", "dataset_hash", "params", "metrics", "files")})
        elif op == "promote-unknown":
            reg.promote("nope")
        elif op == "update-unknown":
            reg.update("nope", notes="x")
        else:
            reg.get("nope")
    assert reg.path.read_bytes() == before


def test_registry_promotion_switches_flag(models_copy):
    out, res = models_copy
    reg = Registry(out)
    old = reg.get(res["board"]["model_id"])
    new = dict(old, model_id="board-second", promoted=False, notes=None, promoted_at=None)
    new.pop("created_at")
    reg.add(new)
    reg.promote("board-second", note="test")
    rows = {r["model_id"]: r for r in reg.rows()}
    assert rows["board-second"]["promoted"] and rows["board-second"]["promoted_at"] is not None
    assert not rows[old["model_id"]]["promoted"] and "superseded by board-second" in rows[old["model_id"]]["notes"]
    assert rows[res["scene"]["model_id"]]["promoted"]  # other stage untouched
    assert reg.promoted("board")["model_id"] == "board-second"


def test_train_cli_arguments():
    """`train --arg KEY=VALUE` parses VALUE as YAML and is repeatable; malformed ones are refused
    with a clear message; `--threads` and the stage choices reach the flow's arguments."""
    from signscale.cli import build_parser

    p = build_parser()
    a = p.parse_args(["train", "ds", "--out", "m", "--stage", "structure", "--threads", "1",
                      "--arg", "scale=0.25", "--arg", "mosaic=false", "--arg", "optimizer=SGD"])
    assert a.stage == "structure" and a.threads == 1
    assert dict(a.arg) == {"scale": 0.25, "mosaic": False, "optimizer": "SGD"}
    assert p.parse_args(["train", "ds", "--out", "m"]).stage == "all"
    for bad in ("scale", "=1", "not a key=1", "x=[1"):
        with pytest.raises(SystemExit):
            p.parse_args(["train", "ds", "--out", "m", "--arg", bad])
