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
    pq_path = schema.write_table(rows, base / "evaluation.parquet", "evaluation")
    report = {"models": reports, "parquet": str(pq_path), "json": str(base / "evaluation.json")}
    schema.atomic_write_json(base / "evaluation.json", report)
    table = [{k: r[k] for k in ("model_id", "backend", "part", "precision", "recall", "map50", "map50_95",
                                "corner_error_px", "ms_per_image")} for r in rows]
    create_table_artifact(key="evaluate-detector", table=table, description=f"detector evaluation on {dataset}")
    return report
