"""Shared fixtures of the reliability tests: the generated bad-input corpus and detector models."""

from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


@pytest.fixture(scope="session")
def corpus(tmp_path_factory) -> tuple[Path, list[dict]]:
    """(corpus root, manifest entries) written by tests/reliability/make_corpus.py."""
    from make_corpus import make_corpus

    root = tmp_path_factory.mktemp("corpus")
    return root, make_corpus(root)


@pytest.fixture(scope="session")
def build_models(tmp_path_factory) -> Path:
    """A models folder for `build`: the shipped data/models when present, else a tiny scene
    detector trained here (1 epoch, 64 px; board.onnx is optional for the build)."""
    shipped = REPO / "data" / "models"
    if (shipped / "scene.onnx").is_file():
        return shipped
    pytest.importorskip("ultralytics", reason="no shipped models and no train extra to make a tiny one")
    from signscale.detect.toy import make_toy_dataset
    from signscale.detect.workflow import train_and_evaluate

    ds = make_toy_dataset(tmp_path_factory.mktemp("toy") / "ds", n={"train": 4, "val": 2, "test": 0}, seed=0)
    out = tmp_path_factory.mktemp("models")
    train_and_evaluate(ds.yolo_scene_pose / "data.yaml", "scene", out, epochs=1, imgsz=64, batch=4, seed=0)
    assert (out / "scene.onnx").is_file()
    return out
