"""``signscale synth``: render synthetic guide-sign scenes with ground truth into a dataset folder.

Writes (paths from :class:`signscale.workspace.DatasetDir`):

* ``images/synth-<seed>-<index>.jpg``
* ``annotations.json`` (native format, ``source_format`` synth) and ``annotations.parquet``
* ``truth.parquet`` (schema ``truth``, one row per sign) and ``truth_parts.parquet``
  (schema ``truth_parts``, one row per annotated part)
* ``failures.parquet`` (scenes that could not be composed; normally empty)
* ``cameras.csv``: the camera file of the images (``image, fx, fy, cx, cy, mount``; the
  format of ``signscale build --camera``, :func:`signscale.synth.batch.camera_rows`)
* ``synth_report.json``: seed, counts, fonts, parameter ranges, timings

Publishes the report as the markdown artifact ``synth-report``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema
from signscale.workspace import DatasetDir


def synthesize(out: str, n: int, seed: int, width: int = 1280, height: int = 720, workers: int = 2,
               nuisances: bool = True) -> dict:
    """Render ``n`` scenes into dataset folder ``out`` and return the report dict."""
    from signscale.annotate import native
    from signscale.catalogs import load_design_catalog, load_parts_catalog
    from signscale.synth import fonts
    from signscale.synth.batch import SceneFailure, failures_table, render_many, results_to_tables, write_camera_file
    from signscale.synth.params import SceneConfig

    if n < 0:
        raise ValueError(f"--n must be >= 0, got {n}")
    if width < 64 or height < 64:
        raise ValueError(f"image size must be at least 64×64, got {width}×{height}")
    t0 = time.perf_counter()
    ds = DatasetDir(Path(out))
    ds.images.mkdir(parents=True, exist_ok=True)
    for folder in (ds.root, ds.images):  # what a killed run left half-written
        schema.remove_stale_temporaries(folder)
    records = load_design_catalog()
    parts = load_parts_catalog()
    cfg = SceneConfig(width=width, height=height, nuisances=nuisances)
    results, failures = [], []
    render_s = 0.0
    for res in render_many(seed, range(n), records, parts, cfg, workers=workers):
        if isinstance(res, SceneFailure):
            failures.append(res)
            continue
        schema.atomic_write_bytes(ds.image(res.annotation.image), res.jpeg)
        render_s += res.meta.get("render_s", 0.0)
        res.jpeg = b""
        results.append(res)
    wall = time.perf_counter() - t0
    meta = {"generator": "signscale.synth", "seed": seed, "width": width, "height": height}
    aset, ann_table, truth, truth_parts = results_to_tables(results, meta)
    native.save(aset, ds.annotations)
    schema.write_table(ann_table, ds.annotations_table, "annotations")
    schema.write_table(truth, ds.truth, "truth")
    schema.write_table(truth_parts, ds.truth_parts, "truth_parts")
    schema.write_table(failures_table(failures), ds.failures, "failures")
    write_camera_file(truth, ds.root / "cameras.csv")
    by_type: dict[str, int] = {}
    by_road: dict[str, int] = {}
    by_cam: dict[str, int] = {}
    for row in truth.to_pylist():
        by_type[row["structure_type"]] = by_type.get(row["structure_type"], 0) + 1
        by_road[row["road_class"]] = by_road.get(row["road_class"], 0) + 1
        by_cam[row["camera_model"]] = by_cam.get(row["camera_model"], 0) + 1
    report = {
        "seed": seed, "n_requested": n, "images": len(results), "failures": len(failures),
        "signs": truth.num_rows, "parts": ann_table.num_rows, "width": width, "height": height,
        "workers": workers, "nuisances": nuisances,
        "signs_by_structure": by_type, "signs_by_road_class": by_road, "signs_by_camera": by_cam,
        "font_kanji": str(fonts.kanji_font_path()), "font_latin": str(fonts.latin_font_path()),
        "wall_s": round(wall, 3), "render_cpu_s": round(render_s, 3),
        "images_per_s": round(len(results) / wall, 3) if wall > 0 else None,
        "ranges": asdict(cfg.ranges),
        "failed": [{"image": f.image, "error": f.error, "message": f.message} for f in failures],
    }
    schema.atomic_write_json(ds.synth_report, report)
    return report


@task(cache_policy=NO_CACHE)
def synthesize_task(out: str, n: int, seed: int, width: int, height: int, workers: int, nuisances: bool) -> dict:
    return synthesize(out, n, seed, width, height, workers, nuisances)


@flow(name="synthesize", log_prints=False)
def synth_flow(out: str, n: int, seed: int, width: int = 1280, height: int = 720, workers: int = 2,
               nuisances: bool = True) -> dict:
    """Render ``n`` synthetic scenes with seed ``seed`` into ``out`` (see the module docstring)."""
    report = synthesize_task(out, n, seed, width, height, workers, nuisances)
    summary = {k: v for k, v in report.items() if k not in ("ranges", "failed")}
    create_markdown_artifact(key="synth-report", markdown="# synth report\n\n```json\n"
                             + json.dumps(summary, indent=2, sort_keys=True) + "\n```\n",
                             description=f"synthetic scenes in {out}")
    return report
