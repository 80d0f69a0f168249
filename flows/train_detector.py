"""``signscale train``: CPU training of the part detectors, ONNX export, registry rows.

Thin wrapper over :func:`signscale.detect.workflow.train_and_evaluate` (one task per stage,
run one after the other: each uses every core).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale.detect.data import resolve_data_yaml, stages_of
from signscale.detect.workflow import train_and_evaluate


@task(cache_policy=NO_CACHE, retries=0)
def train_stage_task(data_yaml: str, stage: str, out: str, **kw: Any) -> dict[str, Any]:
    return train_and_evaluate(data_yaml, stage, out, **kw)


def _init_weights(init: str, registry: str) -> tuple[str | None, Path]:
    """(parent model id, checkpoint) for ``--init``: a registry model id, or a best.pt path."""
    p = Path(init)
    if p.suffix == ".pt":
        if not p.is_file():
            raise FileNotFoundError(f"--init {init}: no such checkpoint")
        return (p.parent.name if p.name == "best.pt" else None), p
    from signscale.workspace import ModelsDir

    reg_root = Path(registry)
    reg_root = reg_root.parent if reg_root.suffix == ".parquet" else reg_root
    ckpt = ModelsDir(reg_root).model(init) / "best.pt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"--init {init}: no checkpoint {ckpt} (expected a model id of {reg_root})")
    return init, ckpt


def _markdown(report: dict[str, Any]) -> str:
    lines = ["# Detector training", "", "| stage | model id | train s | mAP50 | mAP50-95 | corner px | promoted |",
             "|---|---|---|---|---|---|---|"]
    for s in report["stages"]:
        m = s["metrics"]["onnx"]
        ce = m.get("corner_error_px")
        lines.append(f"| {s['stage']} | {s['model_id']} | {s['train_seconds']:.0f} | {m['map50']:.3f} | "
                     f"{m['map50_95']:.3f} | {'-' if ce is None else f'{ce:.2f}'} | {s['promoted']} |")
    return "\n".join(lines) + "\n"


@flow(name="train-detector")
def train_flow(dataset: str, out: str, stage: str = "all", epochs: int = 60, imgsz: int | None = None,
               batch: int = 16, model: str = "yolo11n", seed: int = 0, registry: str | None = None,
               promote: str = "if-none", extra_args: dict[str, Any] | None = None,
               init: str | None = None, threads: int | None = None) -> dict[str, Any]:
    """Train the scene, board and/or structure stage on ``dataset`` (a dataset folder or a
    data.yaml); ``stage`` as in :func:`signscale.detect.data.stages_of`.

    ``imgsz`` default: scene 480, board 320, structure 384
    (:data:`signscale.detect.train.DEFAULT_IMGSZ`).
    Models, registry and promoted ``scene.onnx`` / ``board.onnx`` / ``structure.onnx`` go to ``out`` (registry: ``registry`` if given). ``promote``: ``if-none`` |
    ``always`` | ``never``. ``init``: a model id of the registry (or a ``best.pt`` written by
    this tool) to start from instead of random weights; it becomes the new rows' parent model.

    Returns:
        ``{"out", "registry", "stages": [{"model_id", "stage", "onnx", "train_seconds",
        "metrics", "promoted"}]}``.
    """
    stages = stages_of(dataset, stage)
    yamls = {s: str(resolve_data_yaml(dataset, s)) for s in stages}  # fail before any training
    parent, extra = None, dict(extra_args or {})
    if init:
        if len(stages) != 1:
            raise ValueError("--init needs a single --stage (scene, board or structure)")
        parent, weights = _init_weights(init, registry or out)
        extra["pretrained"] = str(weights)
    results = []
    for s in stages:
        results.append(train_stage_task(yamls[s], s, out, epochs=epochs, imgsz=imgsz, batch=batch, model=model,
                                        seed=seed, registry=registry, promote=promote, extra_args=extra or None,
                                        parent_model=parent, threads=threads))
    report = {"out": str(out), "registry": str(registry or Path(out) / "registry.parquet"), "stages": results}
    create_markdown_artifact(key="train-detector", markdown=_markdown(report), description="detector training")
    return report
