"""Shared fixtures of the detector tests: a toy dataset and one tiny training of both stages."""

from __future__ import annotations

import shutil

import pytest


@pytest.fixture(scope="session")
def toy_ds(tmp_path_factory):
    from signscale.detect.toy import make_toy_dataset

    return make_toy_dataset(tmp_path_factory.mktemp("toyds") / "ds", n={"train": 8, "val": 4, "test": 4}, seed=0)


@pytest.fixture(scope="session")
def trained(toy_ds, tmp_path_factory):
    """The three stages trained 1 epoch at imgsz 64 into a models folder (≈ 20 s on 2 cores)."""
    from signscale.detect.workflow import train_and_evaluate

    out = tmp_path_factory.mktemp("models")
    res = {}
    for stage, y in (("scene", toy_ds.yolo_scene_pose / "data.yaml"), ("board", toy_ds.yolo_board / "data.yaml"),
                     ("structure", toy_ds.yolo_structure / "data.yaml")):
        res[stage] = train_and_evaluate(y, stage, out, epochs=1, imgsz=64, batch=4, seed=0)
    return out, res


@pytest.fixture()
def models_copy(trained, tmp_path):
    """A private copy of the trained models folder (for tests that change the registry)."""
    src, res = trained
    dst = tmp_path / "models"
    shutil.copytree(src, dst)
    return dst, res
