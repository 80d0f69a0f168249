"""``signscale retrain``: retrain the detectors when the annotation set changed.

Rule (:func:`signscale.detect.workflow.promotion_decision`): per stage, the candidate trained
on the changed annotations is scored together with the current promoted model on the same
held-out (test) split of the converted dataset; it is promoted only if
``mAP50_candidate ≥ mAP50_current − 0.005`` and, for the scene stage, its mean board-corner
error is at most 0.5 px above the current model's. Unchanged data (same dataset content hash
as the promoted model) → no training. Promotion is recorded in the registry; earlier models
keep their rows and files.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale.detect.data import resolve_data_yaml, stages_of
from signscale.detect.registry import Registry
from signscale.detect.workflow import has_yolo_sets, retrain_stage


@task(cache_policy=NO_CACHE, retries=0)
def convert_task(annotations: str, fmt: str, out: str, images: str | None) -> str:
    from flows.convert_annotations import convert_flow

    convert_flow(src=annotations, fmt=fmt, out=out, images=images)
    return out


@task(cache_policy=NO_CACHE, retries=0)
def retrain_stage_task(data_yaml: str, stage: str, registry: str, **kw: Any) -> dict[str, Any]:
    return retrain_stage(data_yaml, stage, registry, **kw)


def _work_dir(annotations: str, registry: Registry) -> Path:
    key = hashlib.sha256(str(Path(annotations).resolve()).encode()).hexdigest()[:12]
    return registry.root / "datasets" / key


@flow(name="retrain-detector")
def retrain_flow(annotations: str, registry: str, epochs: int = 30, imgsz: int | None = None,
                 fmt: str = "native", images: str | None = None, batch: int = 16, seed: int = 0,
                 stages: tuple[str, ...] | None = None, extra_args: dict[str, Any] | None = None
                 ) -> dict[str, Any]:
    """Convert ``annotations`` (format ``fmt``; or pass a dataset folder that already holds the
    YOLO sets), then retrain / compare / promote each stage (rule in the module docstring).

    Args:
        registry: models folder or its ``registry.parquet``.

    Returns:
        ``{"dataset", "stages": [{"stage", "action": unchanged | promoted | rejected, "reason",
        "candidate", "current", ...}]}``.
    """
    reg = Registry(registry)
    if has_yolo_sets(annotations):
        dataset = str(annotations)
    else:
        dataset = convert_task(annotations, fmt, str(_work_dir(annotations, reg)), images)
    results = []
    for stage in stages or stages_of(dataset, "all"):
        y = str(resolve_data_yaml(dataset, stage))
        results.append(retrain_stage_task(y, stage, str(reg.path), epochs=epochs, imgsz=imgsz, batch=batch,
                                          seed=seed, extra_args=extra_args))
    report = {"dataset": dataset, "registry": str(reg.path), "stages": results}
    md = ["# Retraining", "", "| stage | action | candidate | current | reason |", "|---|---|---|---|---|"]
    md += [f"| {r['stage']} | {r['action']} | {r['candidate'] or '-'} | {r['current'] or '-'} | {r['reason']} |"
           for r in results]
    create_markdown_artifact(key="retrain-detector", markdown="\n".join(md) + "\n", description="retraining")
    return report
