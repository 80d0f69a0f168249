"""Sizing accuracy against ground truth: estimated signs (``signs``) joined with ``truth``.

Joining (:func:`match_truth`): rows are joined by ``image``; inside an image the estimated
signs are paired with the true signs by the smallest distances between board-quad centres
(optimal assignment), a pair being kept when the centres are closer than ``max_offset`` × the
true board quad's diagonal. When an image has exactly one estimated and one true sign and
either board quad is missing, the two are paired.

Dimensions compared (:data:`DIMENSIONS`): board width and height, column diameter and height,
arm length, clearance (each with its 90 % interval) and camera distance. Per dimension:
``error = estimate − truth`` (m) and ``rel_error = error / truth``; ``covered`` is whether the
truth lies inside ``[lo, hi]`` (only where the interval exists).

Fail-safe usage: a sign whose ``status`` is ``fallback`` (the design catalog gave its size).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa

#: dimension → (signs column, truth column, interval lo column, interval hi column)
DIMENSIONS: dict[str, tuple[str, str, str | None, str | None]] = {
    "board_width": ("board_width_m", "board_width_m", "board_width_lo_m", "board_width_hi_m"),
    "board_height": ("board_height_m", "board_height_m", "board_height_lo_m", "board_height_hi_m"),
    "column_diameter": ("column_diameter_m", "column_diameter_m", "column_diameter_lo_m", "column_diameter_hi_m"),
    "column_height": ("column_height_m", "column_height_m", "column_height_lo_m", "column_height_hi_m"),
    "arm_length": ("arm_length_m", "arm_length_m", "arm_length_lo_m", "arm_length_hi_m"),
    "clearance": ("clearance_m", "clearance_m", "clearance_lo_m", "clearance_hi_m"),
    "distance": ("distance_m", "distance_m", None, None),
}


def images_of_split(truth: pa.Table | pd.DataFrame, images_root, split: str) -> tuple[list[str], list[str]]:
    """The truth table's images that fall in ``split`` by the rule of the YOLO datasets (a hash
    of the image bytes, :func:`signscale.annotate.yolo.split_of`), so that a sizing evaluation
    uses the photos the detectors were not trained on; ``split`` ``all`` takes every image.
    Returns ``(images, missing)``: the names in the split (one per photo), and the names with
    no file under ``images_root`` (or leaving it)."""
    from ..annotate.yolo import split_of
    from ..hashing import sha256_file
    from ..workspace import PathEscapeError, safe_join

    names = sorted(set(_frame(truth)["image"].astype(str)))
    chosen, missing, files = [], [], set()
    for n in names:
        try:
            f = safe_join(images_root, n)
        except PathEscapeError:
            missing.append(n)  # a name outside the folder names no photo of the dataset
            continue
        if not f.is_file():
            missing.append(n)
        elif f not in files and (split == "all" or split_of(sha256_file(f)) == split):
            files.add(f)  # one photo under two names (a.jpg, ./a.jpg) is built once
            chosen.append(n)
    return chosen, missing

def _frame(t: pa.Table | pd.DataFrame) -> pd.DataFrame:
    return t.to_pandas() if isinstance(t, pa.Table) else t


def _centres(quads: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    c = np.full((len(quads), 2), np.nan)
    diag = np.full(len(quads), np.nan)
    for i, q in enumerate(quads):
        if q is not None and not (isinstance(q, float) and np.isnan(q)):
            a = np.asarray(q, dtype=float).reshape(4, 2)
            c[i] = a.mean(0)
            diag[i] = float(np.linalg.norm(a[2] - a[0]))
    return c, diag


def match_truth(signs: pa.Table | pd.DataFrame, truth: pa.Table | pd.DataFrame,
                max_offset: float = 0.5) -> tuple[pd.DataFrame, dict]:
    """Pair estimated signs with true signs (see module docstring).

    Returns:
        (DataFrame, one row per pair: ``image, sign_id, truth_sign_id, status, basis,
        basis_detail``, the estimate columns of :data:`DIMENSIONS` with suffix ``_est``
        (and ``_lo``/``_hi``), the truth columns with suffix ``_true``, ``road_class``,
        ``structure_type``, ``size_class`` (truth) and ``size_class_est``, ``design_id_est``,
        ``structure_type_est``;
        counts ``{"signs", "truth", "matched", "unmatched_signs", "missed_truth"}``).
    """
    from scipy.optimize import linear_sum_assignment

    s = _frame(signs).reset_index(drop=True)
    t = _frame(truth).reset_index(drop=True)
    sc, _ = _centres(s["board_quad"]) if "board_quad" in s else (np.full((len(s), 2), np.nan), None)
    tc, tdiag = _centres(t["board_quad"])
    s_groups = s.groupby("image").indices
    t_groups = t.groupby("image").indices
    pairs: list[tuple[int, int]] = []
    for im, si in s_groups.items():
        ti = t_groups.get(im)
        if ti is None:
            continue
        if len(si) == 1 and len(ti) == 1:
            a, b = int(si[0]), int(ti[0])
            if np.any(np.isnan(sc[a])) or np.any(np.isnan(tc[b])) or \
                    np.linalg.norm(sc[a] - tc[b]) <= max_offset * tdiag[b]:
                pairs.append((a, b))
            continue
        d = np.linalg.norm(sc[si][:, None, :] - tc[ti][None, :, :], axis=2)
        d = np.where(np.isnan(d), 1e12, d)
        r, c = linear_sum_assignment(d)
        for i, j in zip(r, c):
            if d[i, j] <= max_offset * tdiag[ti[j]]:
                pairs.append((int(si[i]), int(ti[j])))
    si = np.array([p[0] for p in pairs], dtype=int)
    ti = np.array([p[1] for p in pairs], dtype=int)
    out = pd.DataFrame({"image": s["image"].to_numpy()[si], "sign_id": s["sign_id"].to_numpy()[si],
                        "truth_sign_id": t["sign_id"].to_numpy()[ti]})
    for col in ("status", "basis", "basis_detail"):
        out[col] = s[col].to_numpy()[si] if col in s else None
    out["size_class_est"] = s["size_class"].to_numpy()[si] if "size_class" in s else None
    out["design_id_est"] = s["design_id"].to_numpy()[si] if "design_id" in s else None
    out["structure_type_est"] = s["structure_type"].to_numpy()[si] if "structure_type" in s else None
    for col in ("road_class", "structure_type", "size_class", "design_id"):
        out[col] = t[col].to_numpy()[ti] if col in t else None
    for dim, (scol, tcol, lo, hi) in DIMENSIONS.items():
        out[f"{dim}_est"] = pd.to_numeric(s[scol], errors="coerce").to_numpy()[si] if scol in s else np.nan
        out[f"{dim}_true"] = pd.to_numeric(t[tcol], errors="coerce").to_numpy()[ti] if tcol in t else np.nan
        if lo:
            out[f"{dim}_lo"] = pd.to_numeric(s[lo], errors="coerce").to_numpy()[si] if lo in s else np.nan
            out[f"{dim}_hi"] = pd.to_numeric(s[hi], errors="coerce").to_numpy()[si] if hi in s else np.nan
    counts = {"signs": int(len(s)), "truth": int(len(t)), "matched": int(len(out)),
              "unmatched_signs": int(len(s) - len(out)), "missed_truth": int(len(t) - len(out))}
    return out, counts


def errors(matched: pd.DataFrame) -> pd.DataFrame:
    """Long table ``image, sign_id, dimension, estimate, truth, error, rel_error, covered``
    (``covered``: NaN where the dimension has no interval), rows with both values only."""
    frames = []
    for dim, (_, _, lo, _) in DIMENSIONS.items():
        est, tru = matched[f"{dim}_est"].astype(float), matched[f"{dim}_true"].astype(float)
        ok = est.notna() & tru.notna()
        if not ok.any():
            continue
        f = pd.DataFrame({"image": matched["image"][ok], "sign_id": matched["sign_id"][ok], "dimension": dim,
                          "estimate": est[ok], "truth": tru[ok]})
        f["error"] = f["estimate"] - f["truth"]
        f["rel_error"] = f["error"] / f["truth"].where(f["truth"] != 0)
        if lo:
            l, h = matched[f"{dim}_lo"].astype(float)[ok], matched[f"{dim}_hi"].astype(float)[ok]
            has = l.notna() & h.notna()
            f["covered"] = np.where(has, ((l <= f["truth"]) & (f["truth"] <= h)).astype(float), np.nan)
        else:
            f["covered"] = np.nan
        frames.append(f)
    if not frames:
        return pd.DataFrame(columns=["image", "sign_id", "dimension", "estimate", "truth", "error", "rel_error",
                                     "covered"])
    return pd.concat(frames, ignore_index=True)


def summary(err: pd.DataFrame, signs: pa.Table | pd.DataFrame, counts: dict) -> dict:
    """Per dimension ``{n, median_abs_rel, p90_abs_rel, median_rel (bias), mae_m, coverage}``
    (coverage ``None`` without intervals), plus ``fail_safe_rate`` / ``failed_rate`` (shares of
    all estimated signs with status ``fallback`` / ``failed``) and the join counts."""
    s = _frame(signs)
    per = {}
    for dim, g in err.groupby("dimension", sort=False):
        a = g["rel_error"].abs()
        cov = g["covered"].dropna()
        per[str(dim)] = {"n": int(len(g)), "median_abs_rel": float(a.median()), "p90_abs_rel": float(a.quantile(0.9)),
                         "median_rel": float(g["rel_error"].median()), "mae_m": float(g["error"].abs().mean()),
                         "coverage": float(cov.mean()) if len(cov) else None, "n_intervals": int(len(cov))}
    n = len(s)
    status = s["status"].value_counts() if n else pd.Series(dtype=int)
    return {"dimensions": per, "counts": counts,
            "fail_safe_rate": float(status.get("fallback", 0) / n) if n else None,
            "failed_rate": float(status.get("failed", 0) / n) if n else None,
            "status": {str(k): int(v) for k, v in status.items()}}


def binned(err: pd.DataFrame, matched: pd.DataFrame, dimension: str, by: str, bins: int = 6) -> pd.DataFrame:
    """Median and 10–90 % band of ``|rel_error|`` of ``dimension`` per bin of truth column ``by``
    (numeric: quantile bins; text: one bin per value). Columns ``bin, n, median, p10, p90``."""
    e = err[err["dimension"] == dimension].merge(matched[["sign_id", "image", by]], on=["sign_id", "image"])
    if e.empty:
        return pd.DataFrame(columns=["bin", "n", "median", "p10", "p90"])
    a = e["rel_error"].abs()
    if pd.api.types.is_numeric_dtype(e[by]):
        q = pd.qcut(e[by], q=min(bins, max(1, e[by].nunique())), duplicates="drop")
        key = q.map(lambda iv: f"{iv.left:.1f}–{iv.right:.1f}").astype(str)
    else:
        key = e[by].astype(str)
    g = a.groupby(key, sort=False)
    out = pd.DataFrame({"n": g.size(), "median": g.median(), "p10": g.quantile(0.1), "p90": g.quantile(0.9)})
    out = out.reset_index().rename(columns={by: "bin", "index": "bin"})
    out.columns = ["bin", "n", "median", "p10", "p90"]
    if pd.api.types.is_numeric_dtype(e[by]):
        out["_o"] = out["bin"].map(lambda b: float(b.split("–")[0]))
        out = out.sort_values("_o").drop(columns="_o")
    return out.reset_index(drop=True)


def worst(matched: pd.DataFrame, n: int = 20) -> pd.DataFrame:
    """The ``n`` signs with the largest board size error: ``score`` = max(|rel| width, |rel| height),
    with ``basis`` and a short ``basis_summary`` from ``basis_detail`` (JSON)."""
    m = matched.copy()
    rw = ((m["board_width_est"] - m["board_width_true"]) / m["board_width_true"]).abs()
    rh = ((m["board_height_est"] - m["board_height_true"]) / m["board_height_true"]).abs()
    m["score"] = np.fmax(rw, rh)
    m = m[m["score"].notna()].sort_values(["score", "image", "sign_id"], ascending=[False, True, True]).head(n)
    m["basis_summary"] = m["basis_detail"].map(basis_summary) if "basis_detail" in m else ""
    return m.reset_index(drop=True)


def basis_summary(detail: object, limit: int = 160) -> str:
    """A one-line reading of a ``basis_detail`` JSON value (keys and short values), ≤ ``limit`` chars."""
    if detail is None or (isinstance(detail, float) and np.isnan(detail)) or detail == "":
        return ""
    try:
        doc = json.loads(detail) if isinstance(detail, str) else detail
    except ValueError:
        return str(detail)[:limit]
    if not isinstance(doc, dict):
        return str(doc)[:limit]
    parts = []
    for k, v in doc.items():
        if isinstance(v, (list, tuple)):
            v = f"[{len(v)}]"
        elif isinstance(v, dict):
            v = "{" + ",".join(list(map(str, v))[:4]) + ("…" if len(v) > 4 else "") + "}"
        elif isinstance(v, float):
            v = f"{v:.3g}"
        parts.append(f"{k}={v}")
    s = "; ".join(parts)
    return s if len(s) <= limit else s[: limit - 1] + "…"
