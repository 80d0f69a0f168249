"""Determinism of the scene generator and the ``signscale synth`` flow / CLI."""

from __future__ import annotations

import hashlib
import json

import pytest

from signscale import schema
from signscale.annotate import native
from signscale.catalogs import load_design_catalog, load_parts_catalog
from signscale.synth.params import SceneConfig
from signscale.synth.scene import render_scene
from signscale.workspace import DatasetDir


@pytest.fixture(scope="module")
def catalogs():
    return load_design_catalog(), load_parts_catalog()


def _digest(results) -> list[str]:
    return [hashlib.sha256(r.jpeg + json.dumps(r.truth, sort_keys=True, default=str).encode()).hexdigest()
            for r in results]


def test_same_seed_same_bytes(catalogs):
    recs, parts = catalogs
    cfg = SceneConfig(width=480, height=270)
    a = [render_scene(5, i, recs, parts, cfg) for i in range(3)]
    b = [render_scene(5, i, recs, parts, cfg) for i in range(3)]
    assert _digest(a) == _digest(b)
    c = render_scene(6, 0, recs, parts, cfg)
    assert c.jpeg != a[0].jpeg  # another seed gives another scene


def test_dataset_bytes_do_not_depend_on_workers(tmp_path):
    """Two runs with the same seed (1 vs 2 workers) write byte-identical files (report aside)."""
    from flows.synthesize import synthesize

    for name, workers in (("a", 1), ("b", 2)):
        synthesize(str(tmp_path / name), 4, 9, width=320, height=180, workers=workers)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files = [f for f in files if f.name != "synth_report.json"]
    assert len([f for f in files if f.suffix == ".jpg"]) == 4
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_a_rerun_removes_the_temporaries_a_killed_synth_left(tmp_path):
    import subprocess
    import sys

    from flows.synthesize import synthesize

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    ds = DatasetDir(tmp_path / "ds")
    ds.images.mkdir(parents=True)
    left = [ds.root / f".truth.parquet.{dead.pid}.a1.tmp", ds.images / f".synth-3-000000.jpg.{dead.pid}.b2.tmp"]
    for p in left:
        p.write_bytes(b"half a file")
    synthesize(str(ds.root), 1, 3, width=160, height=96, workers=1)
    assert not [p for p in ds.root.rglob(".*") if ".tmp" in p.name]
    assert [p.name for p in ds.images.iterdir()] == ["synth-3-000000.jpg"]


def test_cli_synth_writes_a_dataset(tmp_path, prefect_harness):
    from signscale.cli import main

    out = tmp_path / "ds"
    rc = main(["synth", "--out", str(out), "--n", "3", "--seed", "4", "--width", "320", "--height", "180",
               "--workers", "1"])
    assert rc == 0
    ds = DatasetDir(out)
    assert sorted(p.name for p in ds.images.iterdir()) == [f"synth-4-{i:06d}.jpg" for i in range(3)]
    aset = native.load(ds.annotations)
    assert len(aset) == 3
    truth = schema.read_table(ds.truth, "truth")
    parts = schema.read_table(ds.truth_parts, "truth_parts")
    ann = schema.read_table(ds.annotations_table, "annotations")
    assert truth.num_rows >= 3
    assert ann.num_rows == parts.num_rows == aset.n_parts()
    assert set(truth.column("sign_id").to_pylist()) == set(ann.column("sign_id").to_pylist())
    report = json.loads(ds.synth_report.read_text())
    assert report["seed"] == 4 and report["images"] == 3 and report["failures"] == 0
    assert schema.read_table(ds.failures, "failures").num_rows == 0
    from signscale.annotate.validate import validate_set

    assert validate_set(aset, ds.images).issues == []  # the annotation stage accepts the output


@pytest.mark.parametrize("kwargs, match", [
    pytest.param({"n": -1}, "--n must be", id="negative-n"),
    pytest.param({"n": 1, "width": 10}, "at least 64", id="tiny-image"),
])
def test_synthesize_rejects_bad_arguments(tmp_path, kwargs, match):
    from flows.synthesize import synthesize

    args = {"out": str(tmp_path / "x"), "seed": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        synthesize(**args)
