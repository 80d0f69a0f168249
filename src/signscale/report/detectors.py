"""Detector metrics over model versions, from the registry and the evaluation tables.

Sources, in order of preference per (model, class):

1. ``evaluation`` rows (``signscale evaluate``): the newest row per (model, part), backend
   ``onnx`` preferred over ``pytorch`` (the ONNX model is what ``build`` runs);
2. the registry row's ``metrics`` JSON written at training: ``{"onnx": {"map50", "map50_95",
   "precision", "recall", "ap50": {class: value}, ...}}``.

Model versions are ordered by the registry's ``created_at`` (evaluation-only models: by their
first evaluation time).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa

METRICS: tuple[str, ...] = ("map50", "map50_95", "precision", "recall")


def history(registry: pa.Table | None, evaluation: pa.Table | None) -> pd.DataFrame:
    """Long table ``model_id, stage, created_at, promoted, part, metric, value, source``
    (``part`` is a class name or ``all``; ``source`` ``evaluation:<backend>`` or ``registry``),
    model versions in creation order (column ``version``: 1, 2, ... per stage)."""
    rows = []
    reg = registry.to_pandas() if registry is not None else pd.DataFrame(
        columns=["model_id", "stage", "created_at", "promoted", "metrics"])
    meta = {r.model_id: (r.stage, r.created_at, bool(r.promoted)) for r in reg.itertuples(index=False)}
    have: set[tuple[str, str]] = set()
    if evaluation is not None and evaluation.num_rows:
        ev = evaluation.to_pandas()
        ev["_b"] = (ev["backend"] != "onnx").astype(int)
        ev = ev.sort_values(["model_id", "part", "_b", "created_at"], ascending=[True, True, True, False])
        ev = ev.drop_duplicates(["model_id", "part"])
        for r in ev.itertuples(index=False):
            st, created, promoted = meta.get(r.model_id, (r.stage, r.created_at, False))
            have.add((r.model_id, r.part))
            for m in METRICS:
                v = getattr(r, m)
                if v is not None and not (isinstance(v, float) and np.isnan(v)):
                    rows.append((r.model_id, st or "", created, promoted, r.part, m, float(v), f"evaluation:{r.backend}"))
    for r in reg.itertuples(index=False):
        try:
            doc = json.loads(r.metrics or "{}")
        except ValueError:
            continue
        onnx = doc.get("onnx") if isinstance(doc, dict) else None
        if not isinstance(onnx, dict):
            continue
        if (r.model_id, "all") not in have:
            for m in METRICS:
                if isinstance(onnx.get(m), (int, float)):
                    rows.append((r.model_id, r.stage, r.created_at, bool(r.promoted), "all", m, float(onnx[m]), "registry"))
        for part, v in (onnx.get("ap50") or {}).items():
            if (r.model_id, part) not in have and isinstance(v, (int, float)):
                rows.append((r.model_id, r.stage, r.created_at, bool(r.promoted), part, "map50", float(v), "registry"))
    cols = ["model_id", "stage", "created_at", "promoted", "part", "metric", "value", "source"]
    df = pd.DataFrame(rows, columns=cols)
    if df.empty:
        df["version"] = []
        return df
    df["created_at"] = pd.to_datetime(df["created_at"], utc=True)
    first = df.groupby("model_id")["created_at"].min()
    df["_t"] = df["model_id"].map(first)
    versions = {}
    for stage, g in df.drop_duplicates("model_id").sort_values(["_t", "model_id"]).groupby("stage", sort=False):
        for i, mid in enumerate(g["model_id"]):
            versions[mid] = i + 1
    df["version"] = df["model_id"].map(versions)
    return df.sort_values(["stage", "version", "part", "metric"]).drop(columns="_t").reset_index(drop=True)


def per_class_table(hist: pd.DataFrame, stage: str, metric: str = "map50") -> pd.DataFrame:
    """Wide table: rows = model versions of ``stage`` (in order), columns = classes (+ ``all``)."""
    h = hist[(hist["stage"] == stage) & (hist["metric"] == metric)]
    if h.empty:
        return pd.DataFrame()
    w = h.pivot_table(index=["version", "model_id"], columns="part", values="value", aggfunc="first")
    cols = (["all"] if "all" in w.columns else []) + [c for c in w.columns if c != "all"]
    return w[cols].reset_index()


def latest_confusion(evaluation: pa.Table | None, registry: pa.Table | None, stage: str
                     ) -> tuple[str, list[str], np.ndarray] | None:
    """Confusion matrix of the current model of ``stage``: the promoted one if it has an
    evaluation row with a ``confusion`` JSON, else the newest such model.

    Returns:
        ``(model_id, labels (classes + 'background'), matrix[pred][true])`` or ``None``.
    """
    if evaluation is None or not evaluation.num_rows:
        return None
    ev = evaluation.to_pandas()
    ev = ev[(ev["part"] == "all") & ev["confusion"].notna()]
    if "stage" in ev:
        ev = ev[(ev["stage"] == stage) | ev["stage"].isna()]
    if ev.empty:
        return None
    promoted = set()
    if registry is not None and registry.num_rows:
        reg = registry.to_pandas()
        promoted = set(reg.loc[reg["promoted"] & (reg["stage"] == stage), "model_id"])
        stage_models = set(reg.loc[reg["stage"] == stage, "model_id"])
        if stage_models:
            ev = ev[ev["model_id"].isin(stage_models) | ev["stage"].eq(stage)]
    if ev.empty:
        return None
    ev = ev.assign(_p=ev["model_id"].isin(promoted), _b=ev["backend"] == "onnx")
    row = ev.sort_values(["_p", "_b", "created_at"], ascending=[False, False, False]).iloc[0]
    try:
        doc = json.loads(row["confusion"])
        labels = [str(x) for x in doc["labels"]]
        m = np.asarray(doc["matrix"], dtype=float)
    except (ValueError, KeyError, TypeError):
        return None
    if m.shape != (len(labels), len(labels)):
        return None
    return str(row["model_id"]), labels, m
