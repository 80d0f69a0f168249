"""``signscale evaluate``: detection metrics of the part detectors (ONNX and PyTorch backends).

Thin wrapper over :mod:`signscale.detect.workflow`; writes ``evaluation.parquet`` (schema
``evaluation``) and ``evaluation.json`` (the full report) and publishes a table artifact.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.artifacts import create_table_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema
from signscale.detect.data import DatasetError
from signscale.detect.workflow import ModelRef, evaluate_model, evaluate_pipeline_supports, resolve_models


@task(cache_policy=NO_CACHE, retries=0)
def evaluate_model_task(ref: ModelRef, dataset: str, split: str | None) -> tuple[dict[str, Any], list[dict]]:
    try:
        return evaluate_model(ref, dataset, split=split)
    except DatasetError as exc:  # e.g. a dataset converted before the structure stage existed
        return {"model_id": ref.model_id, "stage": ref.stage, "skipped": str(exc)}, []


@task(cache_policy=NO_CACHE, retries=0)
def evaluate_pipeline_task(refs: list[ModelRef], dataset: str, split: str | None):
    return evaluate_pipeline_supports(refs, dataset, split)


@task(cache_policy=NO_CACHE, retries=0)
def evaluate_sizing_task(model: str, dataset: str, split: str | None, base: str | None) -> dict[str, Any] | None:
    """Sizing against the dataset's ``truth.parquet`` (None without one): the photos of the
    split are built with the models folder ``model`` into ``base/sizing/run`` (a build
    folder: its signs, parts and GLBs can be opened; a temporary folder, removed after, when
    ``base`` is None) and matched with their true signs (:mod:`signscale.report.sizing`).
    A sizing that cannot run or fails is ``{"skipped": reason}``: the detection metrics are
    written whatever it gives."""
    import tempfile

    from signscale.detect.onnx import ModelError, check_models_dir
    from signscale.workspace import DatasetDir

    ds = DatasetDir(Path(dataset))
    if not Path(dataset).is_dir() or not ds.truth.is_file():
        return None
    try:
        models = check_models_dir(model)
    except ModelError as exc:
        return {"skipped": f"sizing needs a models folder with scene.onnx (as `signscale build --model`): {exc}"}
    try:
        if base is not None:
            return _sizing(models, ds, split or "test", Path(base) / "sizing")
        with tempfile.TemporaryDirectory(prefix="signscale-sizing-") as tmp:
            rep = _sizing(models, ds, split or "test", Path(tmp))
            rep["run"] = None  # removed: pass --out to keep the build folder
            return rep
    except Exception as exc:  # a bad cameras.csv, a locked folder, ...: the detection metrics still count
        return {"skipped": f"the sizing failed: {type(exc).__name__}: {exc}"}


def _sizing(models: Path, ds, split: str, work: Path) -> dict[str, Any]:
    import shutil

    from flows.build_assets import run_build
    from signscale.report import sizing

    truth = schema.read_table(ds.truth, "truth").to_pandas()
    root = ds.images if ds.images.is_dir() else ds.root
    chosen, missing = sizing.images_of_split(truth, root, split)
    if not chosen:
        return {"skipped": f"no photo of {ds.truth} in the {split!r} split under {root}", "images_missing": missing}
    stage = work / "images"  # links to the split's photos: the build's input folder
    shutil.rmtree(stage, ignore_errors=True)
    for name in chosen:
        link = stage / name
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to((root / name).resolve())
    camera = ds.root / "cameras.csv"
    report = run_build(str(stage), str(work / "run"), camera=str(camera) if camera.is_file() else None,
                       model=str(models), workers=1, executor="threads")
    signs = schema.read_table(work / "run" / "signs.parquet", "signs").to_pandas()
    matched, counts = sizing.match_truth(signs, truth[truth["image"].isin(chosen)])
    summ = sizing.summary(sizing.errors(matched), signs, counts)
    structure_ok = matched["structure_type_est"] == matched["structure_type"]
    return {"split": split, "images": len(chosen), "images_missing": missing, "run": str(work / "run"),
            "build_failures": report.get("failures_by_stage") or {},
            "structure_type_accuracy": float(structure_ok.mean()) if len(matched) else None, **summ}


@flow(name="evaluate-detector")
def evaluate_flow(model: str, dataset: str, out: str | None = None, registry: str | None = None,
                  split: str | None = None) -> dict[str, Any]:
    """Evaluate ``model`` (registry model id, ``.onnx`` / ``weights.pt`` file, or models folder)
    on ``dataset`` (dataset folder or data.yaml) — the held-out ``test`` split unless ``split``.

    Output folder: ``out``, else the folder of the (first) model's ONNX file.

    Returns:
        ``{"models": [per-model report], "parquet": path, "json": path}``; each report has
        ``onnx`` and ``pytorch`` metric dicts (map50, map50_95, precision, recall,
        corner_error_px, per_class, confusion, ...), or ``skipped`` with the reason when the
        dataset has no YOLO set of the model's stage. With a scene and a structure model, one
        more report of stage ``pipeline``: columns and arms of the staged pipeline scored on the
        whole photos (:func:`signscale.detect.workflow.evaluate_supports_in_photo`).
    """
    refs = resolve_models(model, registry)
    reports, rows = [], []
    for ref in refs:
        rep, r = evaluate_model_task(ref, dataset, split)
        reports.append(rep)
        rows.extend(r)
    pipe = evaluate_pipeline_task(refs, dataset, split)
    if pipe is not None:
        reports.append(pipe[0])
        rows.extend(pipe[1])
    base = Path(out) if out else Path(refs[0].onnx or refs[0].weights).parent
    sizing = evaluate_sizing_task(model, dataset, split, str(base) if out else None)
    pq_path = schema.write_table(rows, base / "evaluation.parquet", "evaluation")
    report = {"models": reports, "parquet": str(pq_path), "json": str(base / "evaluation.json")}
    if sizing is not None:
        report["sizing"] = sizing
    schema.atomic_write_json(base / "evaluation.json", report)
    table = [{k: r[k] for k in ("model_id", "backend", "part", "precision", "recall", "map50", "map50_95",
                                "corner_error_px", "ms_per_image")} for r in rows]
    create_table_artifact(key="evaluate-detector", table=table, description=f"detector evaluation on {dataset}")
    return report
