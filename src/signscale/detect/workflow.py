"""Library side of the train / evaluate / retrain flows (the flows only wire these).

* :func:`train_and_evaluate` — train one stage, evaluate its ONNX export on the held-out split,
  store the metrics in its registry row, promote it per the ``promote`` policy.
* :func:`resolve_models` — what an ``evaluate --model M`` argument names.
* :func:`evaluate_model` — metrics of one model (ONNX and/or PyTorch backend) + table rows.
* :func:`promotion_decision` — the retraining rule.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..vocab import SCENE_PARTS
from .data import STAGES, read_yolo_set, resolve_data_yaml, stage_of, stage_yaml
from .evaluate import CONF_MAP, Metrics, evaluate_predictor, evaluation_rows
from .onnx import Detector, ModelError
from .registry import Registry, RegistryError, now_utc

#: Promotion tolerances of the retraining rule (see :func:`promotion_decision`).
MAP50_TOLERANCE = 0.005
CORNER_TOLERANCE_PX = 0.5
PROMOTE_POLICIES = ("if-none", "always", "never")


def eval_split(data_yaml: str | Path) -> str:
    """The held-out split to score on: ``test`` when it has images, else ``val``."""
    ys = read_yolo_set(data_yaml)
    return "test" if "test" in ys.splits and ys.images("test") else "val"


def summary(m: Metrics) -> dict[str, Any]:
    """The compact metrics stored in a registry row."""
    return {"split": m.extra.get("split"), "map50": m.map50, "map50_95": m.map50_95, "precision": m.precision,
            "recall": m.recall, "corner_error_px": m.corner_error_px,
            "corner_error_median_px": m.corner_error_median_px, "n_images": m.n_images,
            "ms_per_image": m.extra.get("ms_per_image"),
            "ap50": {k: v["ap50"] for k, v in m.per_class.items()}}


def evaluate_onnx(onnx_path: str | Path, data_yaml: str | Path, split: str | None = None,
                  threads: int = 1) -> Metrics:
    det = Detector.load(onnx_path, intra_op_threads=threads)
    split = split or eval_split(data_yaml)
    return evaluate_predictor(lambda im: det.predict(im, conf=CONF_MAP), data_yaml, split, det.names)


def evaluate_torch(weights: str | Path, data_yaml: str | Path, split: str | None = None, threads: int = 1,
                   trusted: bool = False) -> Metrics:
    from .torch_backend import TorchDetector

    det = TorchDetector.load(weights, intra_op_threads=threads, trusted=trusted)
    split = split or eval_split(data_yaml)
    return evaluate_predictor(lambda im: det.predict(im, conf=CONF_MAP), data_yaml, split, det.names)


def evaluate_supports_in_photo(scene: Detector, structure: Detector, data_yaml: str | Path,
                               split: str | None = None, board_conf: float | None = None) -> Metrics:
    """Columns and arms of the staged pipeline scored on the whole photos of a scene set.

    The scene model's boards (conf ≥ ``board_conf``, default the pipeline's threshold
    ``TwoStageConfig.scene_conf``) open the
    structure windows; the structure model's supports (conf ≥ 0.001) are mapped back to photo
    pixels and merged as the pipeline merges them (:func:`structure_supports`: class-aware NMS
    at IoU 0.5 and, for the thin supports, the cover rule :data:`SUPPORT_COVER` — the pipeline's
    supports, not a plain NMS), then scored against the photo's column/arm boxes with the same
    AP as every stage; the figures compare with the scene model's own column/arm AP. The board
    class is the scene model's boards (conf ≥ 0.001).
    """
    from .onnx import TwoStageConfig, structure_supports

    board_conf = TwoStageConfig().scene_conf if board_conf is None else board_conf
    names = SCENE_PARTS
    split = split or eval_split(data_yaml)

    def predict(img):
        dets = scene.predict(img, conf=CONF_MAP)
        boards = [d for d in dets if d.part == names[0]]
        sup = structure_supports(img, [d.box for d in boards if d.confidence >= board_conf], structure, conf=CONF_MAP)
        return boards + [replace(d, class_id=names.index(d.part)) for d in sup]

    m = evaluate_predictor(predict, data_yaml, split, names)
    m.extra["supports_from"] = "structure windows of the scene model's boards"
    return m


def evaluate_pipeline_supports(refs: list[ModelRef], dataset: str | Path, split: str | None = None
                               ) -> tuple[dict[str, Any], list[dict[str, Any]]] | None:
    """:func:`evaluate_supports_in_photo` for a scene + structure pair among ``refs`` (ONNX), as
    ``(report, evaluation rows)`` with stage ``pipeline`` and model id ``<scene>+<structure>``;
    None when ``refs`` lack either stage."""
    by = {r.stage: r for r in refs if r.onnx is not None}
    if "scene" not in by or "structure" not in by:
        return None
    y = resolve_data_yaml(dataset, "scene")
    m = evaluate_supports_in_photo(Detector.load(by["scene"].onnx), Detector.load(by["structure"].onnx), y, split)
    mid = f"{by['scene'].model_id}+{by['structure'].model_id}"
    rep = {"model_id": mid, "stage": "pipeline", "data": str(y), "split": m.extra.get("split"), "onnx": m.to_dict()}
    return rep, evaluation_rows(m, mid, "onnx", "pipeline", now_utc())


def train_and_evaluate(data_yaml: str | Path, stage: str, out: str | Path, *, epochs: int = 60,
                       imgsz: int | None = None, batch: int = 16, model: str = "yolo11n", seed: int = 0,
                       registry: str | Path | None = None, promote: str = "if-none",
                       parent_model: str | None = None, notes: str | None = None,
                       extra_args: dict[str, Any] | None = None, threads: int | None = None) -> dict[str, Any]:
    """Train + export + register one stage, score the ONNX model on the held-out split.

    Args:
        threads: torch threads while training (default: every core; on cores shared with other
            work, 1 thread is steadier — torch's threads wait on each other when a core is taken).
        promote: ``if-none`` (promote when the stage has no promoted model yet), ``always`` or
            ``never``.

    Returns:
        ``{"model_id", "stage", "onnx", "train_seconds", "metrics", "promoted"}``.
    """
    from .train import train_stage

    if promote not in PROMOTE_POLICIES:
        raise ValueError(f"promote must be one of {PROMOTE_POLICIES}, got {promote!r}")
    res = train_stage(data_yaml, stage, out, epochs=epochs, imgsz=imgsz, batch=batch, model=model, seed=seed,
                      registry=registry, parent_model=parent_model, notes=notes, extra_args=extra_args, threads=threads)
    reg = Registry(registry if registry else out)
    m = evaluate_onnx(res.onnx, data_yaml)
    metrics = {"trainer": res.metrics.get("trainer", {}), "onnx": summary(m)}
    reg.update(res.model_id, metrics=metrics)
    promoted = promote == "always" or (promote == "if-none" and reg.promoted(stage) is None)
    if promoted:
        reg.promote(res.model_id, note="promoted on training (no earlier promoted model)"
                    if promote == "if-none" else "promoted on training")
    return {"model_id": res.model_id, "stage": stage, "onnx": str(res.onnx), "train_seconds": res.train_seconds,
            "metrics": metrics, "promoted": promoted}


@dataclass
class ModelRef:
    """One model to evaluate: its id, stage, ONNX file and (optional) PyTorch weights."""

    model_id: str
    stage: str
    onnx: Path | None
    weights: Path | None


def _stage_of_onnx(path: Path) -> str:
    d = Detector.load(path)
    return stage_of(d.task == "pose", d.names)


def resolve_models(model: str | Path, registry: str | Path | None = None) -> list[ModelRef]:
    """What ``--model M`` names: a ``.onnx`` / ``.pt`` file, a models folder (its promoted models,
    else its ``scene.onnx`` / ``board.onnx`` / ``structure.onnx``), or a model id in ``registry`` (default: the
    shipped models' registry).

    Raises:
        ModelError: when nothing usable is found.
    """
    from ..workspace import models_dir

    p = Path(model)
    if p.is_file() and p.suffix == ".onnx":
        w = p.parent / "weights.pt"
        return [ModelRef(p.parent.name if p.name == "model.onnx" else p.stem, _stage_of_onnx(p), p,
                         w if w.is_file() else None)]
    if p.is_file() and p.suffix == ".pt":
        from .torch_backend import load_state

        st = load_state(p)
        o = p.parent / "model.onnx"
        return [ModelRef(p.parent.name, stage_of(st["task"] == "pose", st["names"]), o if o.is_file() else None, p)]
    if p.is_dir():
        reg = Registry(p)
        refs = []
        for stage in STAGES:
            row = reg.promoted(stage) if reg.path.exists() else None
            if row is not None:
                o = reg.file(row)
                w = o.parent / "weights.pt"
                refs.append(ModelRef(row["model_id"], stage, o, w if w.is_file() else None))
            elif (p / f"{stage}.onnx").is_file():
                refs.append(ModelRef(f"{p.name}/{stage}", stage, p / f"{stage}.onnx", None))
        if not refs:
            raise ModelError(f"{p}: no promoted models in a registry and no scene.onnx/board.onnx/structure.onnx")
        return refs
    reg = Registry(registry or models_dir())
    try:
        row = reg.get(str(model))
    except RegistryError:
        raise ModelError(f"{model!r}: not a model file, models folder, or model id in {reg.path}") from None
    o = reg.file(row)
    w = o.parent / "weights.pt"
    return [ModelRef(row["model_id"], row["stage"], o, w if w.is_file() else None)]


def evaluate_model(ref: ModelRef, dataset: str | Path, backends: tuple[str, ...] = ("onnx", "pytorch"),
                   split: str | None = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Evaluate one model on its stage's YOLO set of ``dataset``.

    Returns:
        ``(report, rows)``: report ``{backend: full metrics dict}``, rows for the
        ``evaluation`` table. A backend whose file is absent is skipped (noted in the report).
    """
    data_yaml = resolve_data_yaml(dataset, ref.stage)
    split = split or eval_split(data_yaml)
    report: dict[str, Any] = {"model_id": ref.model_id, "stage": ref.stage, "data": str(data_yaml), "split": split}
    rows: list[dict[str, Any]] = []
    ts = now_utc()
    for b in backends:
        if b == "onnx" and ref.onnx is not None:
            m = evaluate_onnx(ref.onnx, data_yaml, split)
        elif b == "pytorch" and ref.weights is not None:
            m = evaluate_torch(ref.weights, data_yaml, split)
        else:
            report[b] = {"skipped": f"no {b} file for {ref.model_id}"}
            continue
        report[b] = m.to_dict()
        rows.extend(evaluation_rows(m, ref.model_id, b, ref.stage, ts))
    return report, rows


def promotion_decision(stage: str, candidate: dict[str, Any], current: dict[str, Any] | None) -> tuple[bool, str]:
    """The retraining rule: promote the candidate unless it is worse than the current model.

    Both are :func:`summary` dicts measured on the **same** frozen held-out split. The
    candidate is promoted when

    * there is no current promoted model, or
    * ``candidate.map50 ≥ current.map50 − 0.005`` and, for the scene stage,
      ``candidate.corner_error_px ≤ current.corner_error_px + 0.5`` (a candidate with no
      corner matches where the current model has some counts as worse).

    Returns:
        ``(promote, reason)``.
    """
    if current is None:
        return True, "no current promoted model"
    c_map, o_map = float(candidate.get("map50") or 0.0), float(current.get("map50") or 0.0)
    if c_map < o_map - MAP50_TOLERANCE:
        return False, f"mAP50 {c_map:.4f} < current {o_map:.4f} - {MAP50_TOLERANCE}"
    if stage == "scene":
        c_ce, o_ce = candidate.get("corner_error_px"), current.get("corner_error_px")
        if o_ce is not None and c_ce is None:
            return False, "candidate matched no board corners; current did"
        if o_ce is not None and c_ce > o_ce + CORNER_TOLERANCE_PX:
            return False, f"corner error {c_ce:.2f} px > current {o_ce:.2f} + {CORNER_TOLERANCE_PX} px"
    return True, f"mAP50 {c_map:.4f} vs current {o_map:.4f}: not worse"


def metrics_of(row: dict[str, Any]) -> dict[str, Any]:
    return json.loads(row.get("metrics") or "{}")


def has_yolo_sets(path: str | Path) -> bool:
    """True when ``path`` is a dataset folder that already holds the scene and board stages' YOLO
    sets (the structure set is optional: folders converted before it existed lack it)."""
    p = Path(path)
    if not p.is_dir():
        return False
    from ..workspace import DatasetDir

    ds = DatasetDir(p)
    return all(stage_yaml(ds, s).is_file() for s in ("scene", "board"))


def retrain_stage(data_yaml: str | Path, stage: str, registry: str | Path, *, epochs: int = 30,
                  imgsz: int | None = None, batch: int = 16, seed: int = 0, model: str = "yolo11n",
                  extra_args: dict[str, Any] | None = None) -> dict[str, Any]:
    """One stage of the retraining flow (see :func:`promotion_decision` for the rule).

    1. ``dataset_hash(data_yaml)`` equals the promoted model's ``dataset_hash`` → nothing to do.
    2. Otherwise train a candidate (parent = the promoted model, not promoted), score candidate
       and current promoted model on the same held-out split of this dataset, and promote the
       candidate only if it is not worse. The decision and both scores go into the candidate's
       ``metrics`` (``comparison``) and ``notes``; the previous model's files stay.

    Returns:
        ``{"stage", "action": "unchanged" | "promoted" | "rejected", "reason", "candidate",
        "current", "dataset_hash"}``.
    """
    from .data import dataset_hash

    reg = Registry(registry)
    h = dataset_hash(data_yaml)
    cur = reg.promoted(stage)
    if cur is not None and cur["dataset_hash"] == h:
        return {"stage": stage, "action": "unchanged", "reason": "dataset hash equals the promoted model's",
                "candidate": None, "current": cur["model_id"], "dataset_hash": h}
    if cur is None and any(r["stage"] == stage and r["dataset_hash"] == h for r in reg.rows()):
        hit = next(r for r in reg.rows() if r["stage"] == stage and r["dataset_hash"] == h)
        return {"stage": stage, "action": "unchanged", "reason": f"already trained on this data ({hit['model_id']})",
                "candidate": None, "current": None, "dataset_hash": h}
    if imgsz is None and cur is not None:
        imgsz = cur.get("imgsz") or json.loads(cur["params"]).get("imgsz")
    res = train_and_evaluate(data_yaml, stage, reg.root, epochs=epochs, imgsz=imgsz, batch=batch, model=model,
                             seed=seed, registry=reg.path, promote="never",
                             parent_model=cur["model_id"] if cur else None,
                             notes="retrain: annotation set changed", extra_args=extra_args)
    cand = res["metrics"]["onnx"]
    current = None
    if cur is not None:
        cur_file = reg.file(cur)
        current = summary(evaluate_onnx(cur_file, data_yaml, cand["split"])) if cur_file.is_file() else None
    ok, reason = promotion_decision(stage, cand, current)
    metrics = dict(res["metrics"], comparison={"current_model": cur["model_id"] if cur else None,
                                               "current": current, "promote": ok, "reason": reason})
    reg.update(res["model_id"], metrics=metrics)
    if ok:
        reg.promote(res["model_id"], note=f"promoted by retrain: {reason}")
    else:
        row = reg.get(res["model_id"])
        reg.update(res["model_id"], notes=f"{row['notes']}; not promoted: {reason}")
    return {"stage": stage, "action": "promoted" if ok else "rejected", "reason": reason,
            "candidate": res["model_id"], "current": cur["model_id"] if cur else None, "dataset_hash": h,
            "candidate_metrics": cand, "current_metrics": current}
