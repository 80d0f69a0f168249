"""``signscale dashboard`` as a Prefect flow: dataset / run / model tables → static HTML site.

Thin wiring of :mod:`signscale.report`: load every input folder (one task each), give datasets
without a ``detections.parquet`` one from the current ONNX detector (cached in the dashboard's
folder, never in the dataset's), build the site, publish the summary as the markdown artifact ``dashboard-summary``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema
from signscale.report import detections as det_mod
from signscale.report import inputs, site
from signscale.workspace import DashboardDir, ModelsDir, shipped_models


class DashboardInputError(ValueError):
    """A folder named on the command line does not exist."""


@task(cache_policy=NO_CACHE)
def load_dataset_task(path: str) -> inputs.DatasetInputs:
    return inputs.load_dataset(path)


@task(cache_policy=NO_CACHE)
def load_run_task(path: str) -> inputs.RunInputs:
    return inputs.load_run(path)


@task(cache_policy=NO_CACHE)
def load_models_task(path: str) -> inputs.ModelsInputs:
    return inputs.load_models(path)


@task(cache_policy=NO_CACHE)
def detect_dataset_task(ds: inputs.DatasetInputs, models_dir: str, out: str) -> inputs.DatasetInputs:
    """Run the ONNX detector of ``models_dir`` over the dataset's annotated images and attach
    the table (problems are added, not raised). The table is cached in the dashboard's folder
    ``out`` under a key of the images and the detector files (:func:`~signscale.report.detections.cache_key`):
    a later dashboard of the same photos and models reads it, an edited photo or another
    model runs the detector again. Nothing is written into the dataset folder."""
    names = sorted(set(ds.annotations.column("image").to_pylist()))
    cache = DashboardDir(Path(out)).detections_cache(det_mod.cache_key(names, ds.images_root, models_dir))
    if cache.is_file():
        try:
            ds.detections = schema.read_table(cache, "detections")
            return ds
        except schema.SchemaError:  # a damaged cache: detect again
            pass
    try:
        predict, label = det_mod.onnx_predictor(models_dir)
    except Exception as exc:  # an unusable model must not stop the dashboard
        ds.problems.append(f"no detections: cannot load the detector of {models_dir}: {exc}")
        return ds
    table, problems = det_mod.detect_images(names, ds.images_root, predict, model_id=label)
    ds.problems += problems[:20]
    if not problems:  # a run with unreadable photos is not kept: they may be fixed next time
        schema.write_table(table, cache, "detections")
    ds.detections = table
    return ds


@task(cache_policy=NO_CACHE)
def build_site_task(out: str, datasets: list, runs: list, models, options: site.SiteOptions,
                    problems: list[str]) -> dict[str, Any]:
    return site.build_site(out, datasets, runs, models, options, problems)


def _models_with_detector(registry: str | None) -> str | None:
    md = ModelsDir(Path(registry)) if registry else shipped_models()
    if Path(registry or "").suffix == ".parquet":
        md = ModelsDir(Path(registry).parent)
    return str(md.root) if md.current("scene").is_file() else None


@flow(name="dashboard", log_prints=False)
def dashboard_flow(out: str, runs: list[str] | None = None, datasets: list[str] | None = None,
                   registry: str | None = None, detect: bool = True, max_thumbs: int = 24,
                   max_rows: int = 100) -> dict[str, Any]:
    """Write the dashboard site into ``out``.

    Args:
        out: site folder (``DashboardDir``); open ``out/index.html``.
        runs: ``signscale build`` output folders.
        datasets: dataset folders (``signscale convert`` / ``synth`` outputs).
        registry: models folder (or its ``registry.parquet``); default: the shipped models
            folder when it holds a registry.
        detect: run the models folder's ``scene.onnx`` (+ ``board.onnx``) over datasets that
            have no ``detections.parquet`` (cached in ``out/cache`` for the next run).
        max_thumbs, max_rows: gallery and table sizes (:class:`signscale.report.site.SiteOptions`).

    Returns:
        the summary dict of :func:`signscale.report.site.build_site`.

    Raises:
        DashboardInputError: a named folder does not exist (all are listed).
    """
    runs, datasets = list(runs or []), list(datasets or [])
    missing = [p for p in runs + datasets if not Path(p).is_dir()]
    if registry and not (Path(registry).is_dir() or Path(registry).is_file()):
        missing.append(registry)
    if missing:
        raise DashboardInputError(f"no such folder(s): {', '.join(missing)}")
    problems: list[str] = []
    if registry is None and shipped_models().registry.is_file():
        registry = str(shipped_models().root)
    models = load_models_task(registry) if registry else None
    ds_inputs = [load_dataset_task(d) for d in datasets]
    det_models = _models_with_detector(registry) if detect else None
    for i, d in enumerate(ds_inputs):
        if d.detections is None and d.annotations.num_rows and d.images_root is not None:
            if det_models:
                ds_inputs[i] = detect_dataset_task(d, det_models, out)
            else:
                d.problems.append("no detections.parquet and no scene.onnx to make one: detector comparison and "
                                  "mistakes skipped (pass --registry MODELS_DIR)")
    run_inputs = [load_run_task(r) for r in runs]
    options = site.SiteOptions(max_thumbs=max_thumbs, max_rows=max_rows)
    summary = build_site_task(out, ds_inputs, run_inputs, models, options, problems)
    create_markdown_artifact(key="dashboard-summary", markdown=site.summary_markdown(summary),
                             description=f"dataset quality dashboard in {out}")
    return summary
