"""Bulk-run health from a run folder's batch commit records and failure rows.

Inputs are :class:`signscale.report.inputs.RunInputs` fields: ``batches`` (one dict per
committed batch: ``batch_id, committed_at`` (Unix s), ``seconds`` (processing time), ``n``
(inputs), ``stage_seconds``) and ``batch_failures`` (``batch_id, committed_at, stage, error``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa


def timeline(batches: list[dict]) -> pd.DataFrame:
    """One row per batch in commit order: ``batch_id, committed_at`` (UTC timestamp), ``n``,
    ``seconds``, ``images_per_s`` (n / processing seconds), ``cumulative`` (inputs so far),
    ``elapsed_s`` (since the first commit) and one ``stage_<name>_s`` column per stage."""
    cols = ["batch_id", "committed_at", "n", "seconds", "images_per_s", "cumulative", "elapsed_s"]
    if not batches:
        return pd.DataFrame(columns=cols)
    df = pd.DataFrame([{k: b.get(k) for k in ("batch_id", "committed_at", "n", "seconds")} for b in batches])
    stages = sorted({s for b in batches for s in (b.get("stage_seconds") or {})})
    for s in stages:
        df[f"stage_{s}_s"] = [float((b.get("stage_seconds") or {}).get(s, 0.0)) for b in batches]
    df = df.sort_values("committed_at", kind="stable").reset_index(drop=True)
    t = df["committed_at"].astype(float)
    df["elapsed_s"] = t - t.iloc[0]
    df["committed_at"] = pd.to_datetime(t, unit="s", utc=True)
    df["images_per_s"] = df["n"] / df["seconds"].where(df["seconds"] > 0)
    df["cumulative"] = df["n"].cumsum()
    return df


def failures_over_time(batch_failures: pd.DataFrame, batches: list[dict], bins: int = 20) -> pd.DataFrame:
    """Failures per stage per time bin of commit time.

    Returns:
        DataFrame indexed by bin start (UTC timestamp) with one column per stage (counts); at
        most ``bins`` equal-width bins spanning the first to the last batch commit. Empty when
        there are no batches.
    """
    if not batches:
        return pd.DataFrame()
    t = np.array([b["committed_at"] for b in batches], dtype=float)
    lo, hi = float(t.min()), float(t.max())
    nb = max(1, min(bins, len(batches)))
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, nb + 1)
    stages = sorted(batch_failures["stage"].astype(str).unique()) if len(batch_failures) else []
    out = pd.DataFrame(0, index=pd.to_datetime(edges[:-1], unit="s", utc=True), columns=stages)
    if len(batch_failures):
        idx = np.clip(np.searchsorted(edges, batch_failures["committed_at"].astype(float), side="right") - 1, 0, nb - 1)
        for s, i in zip(batch_failures["stage"].astype(str), idx):
            out.iat[int(i), stages.index(s)] += 1
    return out


def summary(signs: pa.Table | None, failures: pa.Table | None, report: dict | None, batches: list[dict]) -> dict:
    """Headline numbers of a run: ``images`` (inputs in committed batches, else report.json),
    ``signs``, ``failures``, ``failures_by_stage``, ``signs_by_status``, ``images_per_s`` (inputs
    over the summed batch processing time), ``wall_images_per_s`` (inputs over the wall time from
    the start of the first batch — its commit time minus its processing time — to the last
    commit), ``batches``."""
    rep = report or {}
    n_in = int(sum(b["n"] for b in batches)) if batches else rep.get("images")
    proc = float(sum(b["seconds"] for b in batches)) if batches else None
    first = min(batches, key=lambda b: b["committed_at"]) if batches else None
    span = (max(b["committed_at"] for b in batches) - first["committed_at"] + first["seconds"]) if batches else None
    fdf = failures.to_pandas() if failures is not None else None
    sdf = signs.select(["status"]).to_pandas() if signs is not None else None
    return {
        "images": n_in,
        "signs": int(len(sdf)) if sdf is not None else rep.get("signs"),
        "failures": int(len(fdf)) if fdf is not None else rep.get("failures"),
        "failures_by_stage": ({str(k): int(v) for k, v in fdf["stage"].value_counts().items()} if fdf is not None
                              else rep.get("failures_by_stage", {})),
        "failures_by_error": ({str(k): int(v) for k, v in fdf["error"].value_counts().head(20).items()}
                              if fdf is not None else {}),
        "signs_by_status": ({str(k): int(v) for k, v in sdf["status"].value_counts().items()} if sdf is not None
                            else rep.get("signs_by_status", {})),
        "images_per_s": (n_in / proc) if proc else rep.get("images_per_s"),
        "wall_images_per_s": (n_in / span) if span else None,
        "batches": len(batches),
        "finished_at": rep.get("finished_at"),
    }
