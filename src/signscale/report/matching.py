"""Annotations vs detector output, per image: matches, likely annotation mistakes, image scores.

Both inputs are in the image frame: the annotated parts from
:func:`signscale.report.annotations.image_boxes` (columns ``image, part_id, part, x1, y1, x2,
y2``) and the ``detections`` table (rows with ``frame = 'image'``; ``x1..y2`` px).

Per image, detections with ``confidence >= conf`` are considered and every object ends in
exactly one *finding* (the approach of FiftyOne's mistakenness, made deterministic):

1. ``ok`` — greedy same-class matching, detections by decreasing confidence, each taking the
   unmatched annotation of its class with the highest IoU if that IoU ≥ ``iou``;
2. ``misplaced`` — an unmatched annotation and the unmatched same-class detection overlapping
   it most, when ``loc_iou`` ≤ IoU < ``iou``; score = confidence × (1 − IoU);
3. ``mislabelled`` — an unmatched annotation and an unmatched detection of another class with
   IoU ≥ ``iou``; score = the detection's confidence;
4. ``missing`` — an unmatched detection with confidence ≥ ``missing_conf`` (an object the
   annotators probably missed); score = confidence. Weaker unmatched detections are
   ``low_conf``: counted as false positives of the image, not reported as mistakes;
5. ``spurious`` — an annotation left unmatched: the detector sees nothing there; score =
   (1 − the highest IoU of any considered detection with it) × the detector's recall on that
   class over the compared images (``ok`` / all annotations of the class): an undetected part of
   a class the detector nearly always finds is suspicious, one of a class it often misses is not.

Mistakes are the findings ``misplaced, mislabelled, missing, spurious`` ranked by score.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa

MISTAKE_KINDS: tuple[str, ...] = ("missing", "spurious", "misplaced", "mislabelled")
FINDING_COLUMNS = ["image", "kind", "score", "part_id", "gt_part", "det_id", "det_part", "confidence", "iou",
                   "gx1", "gy1", "gx2", "gy2", "dx1", "dy1", "dx2", "dy2"]


@dataclass(frozen=True)
class MatchConfig:
    """Thresholds (see module docstring)."""

    conf: float = 0.25
    iou: float = 0.5
    loc_iou: float = 0.1
    missing_conf: float = 0.5


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box of ``a`` (N, 4 xyxy) with every box of ``b`` (M, 4)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _slices(images: np.ndarray) -> dict[str, slice]:
    """Image → slice of rows, for rows already sorted by image."""
    if not len(images):
        return {}
    cuts = np.flatnonzero(images[1:] != images[:-1]) + 1
    starts, ends = np.r_[0, cuts], np.r_[cuts, len(images)]
    return {str(images[s]): slice(int(s), int(e)) for s, e in zip(starts, ends)}


def _image_findings(im: str, gb: np.ndarray, gc: np.ndarray, gid: np.ndarray, db: np.ndarray, dc: np.ndarray,
                    dconf: np.ndarray, did: np.ndarray, cfg: MatchConfig) -> list[tuple]:
    out: list[tuple] = []
    iou = iou_matrix(gb, db)
    g_used = np.zeros(len(gb), dtype=bool)
    d_used = np.zeros(len(db), dtype=bool)
    nan4 = (np.nan,) * 4

    def emit(kind, score, g, d, v):
        out.append((im, kind, float(score),
                    gid[g] if g is not None else None, gc[g] if g is not None else None,
                    did[d] if d is not None else None, dc[d] if d is not None else None,
                    float(dconf[d]) if d is not None else np.nan, float(v),
                    *(tuple(gb[g]) if g is not None else nan4), *(tuple(db[d]) if d is not None else nan4)))

    same = gc[:, None] == dc[None, :]
    for d in np.argsort(-dconf, kind="stable"):
        cand = np.where(same[:, d] & ~g_used, iou[:, d], -1.0)
        g = int(np.argmax(cand)) if len(cand) else -1
        if g >= 0 and cand[g] >= cfg.iou:
            g_used[g] = d_used[d] = True
            emit("ok", 0.0, g, d, iou[g, d])
    for allow_same, kind in ((True, "misplaced"), (False, "mislabelled")):
        for g in np.flatnonzero(~g_used):
            mask = (same[g] if allow_same else ~same[g]) & ~d_used
            cand = np.where(mask, iou[g], -1.0)
            d = int(np.argmax(cand)) if len(cand) else -1
            if d < 0:
                continue
            v = cand[d]
            if allow_same and cfg.loc_iou <= v < cfg.iou:
                g_used[g] = d_used[d] = True
                emit(kind, dconf[d] * (1.0 - v), g, d, v)
            elif not allow_same and v >= cfg.iou:
                g_used[g] = d_used[d] = True
                emit(kind, dconf[d], g, d, v)
    for d in np.flatnonzero(~d_used):
        best = float(iou[:, d].max()) if len(gb) else 0.0
        emit("missing" if dconf[d] >= cfg.missing_conf else "low_conf", dconf[d] if dconf[d] >= cfg.missing_conf
             else 0.0, None, d, best)
    for g in np.flatnonzero(~g_used):
        best = float(iou[g].max()) if len(db) else 0.0
        emit("spurious", 1.0 - best, g, None, best)
    return out


def find(gt: pd.DataFrame, detections: pa.Table | pd.DataFrame, config: MatchConfig | None = None,
         images: list[str] | None = None) -> tuple[pd.DataFrame, list[str]]:
    """Every finding (see module docstring) of every image.

    Args:
        gt: annotated parts in the image frame (``image, part_id, part, x1, y1, x2, y2``).
        detections: ``detections`` table; board-frame rows are skipped (listed in problems).
        images: images to compare (default: those with annotations or detections). An image in
            neither table gives no finding.

    Returns:
        (findings DataFrame with :data:`FINDING_COLUMNS` — ``g*`` the annotated box, ``d*`` the
        detected box, NaN where absent; problems).
    """
    cfg = config or MatchConfig()
    det = detections.to_pandas() if isinstance(detections, pa.Table) else detections
    problems = []
    if len(det) and (det["frame"] != "image").any():
        n = int((det["frame"] != "image").sum())
        problems.append(f"{n} board-frame detection(s) skipped: the comparison needs image-frame boxes")
        det = det[det["frame"] == "image"]
    det = det[det["confidence"] >= cfg.conf]
    gt = gt.assign(_im=gt["image"].astype(str)).sort_values("_im", kind="stable")
    det = det.assign(_im=det["image"].astype(str)).sort_values("_im", kind="stable")
    gg, dg = _slices(gt["_im"].to_numpy()), _slices(det["_im"].to_numpy())
    gb_all = gt[["x1", "y1", "x2", "y2"]].to_numpy(float)
    gc_all = gt["part"].astype(str).to_numpy()
    gid_all = gt["part_id"].astype(str).to_numpy()
    db_all = det[["x1", "y1", "x2", "y2"]].to_numpy(float)
    dc_all = det["part"].astype(str).to_numpy()
    dconf_all = det["confidence"].to_numpy(float)
    did_all = det["det_id"].astype(str).to_numpy()
    empty = slice(0, 0)
    rows: list[tuple] = []
    names = images if images is not None else sorted(set(gg) | set(dg))
    for im in names:
        gi, di = gg.get(im, empty), dg.get(im, empty)
        rows += _image_findings(im, gb_all[gi], gc_all[gi], gid_all[gi], db_all[di], dc_all[di], dconf_all[di],
                                did_all[di], cfg)
    out = pd.DataFrame(rows, columns=FINDING_COLUMNS)
    sp = (out["kind"] == "spurious").to_numpy()
    if sp.any():
        gt_rows = out[out["gt_part"].notna()]
        recall = (gt_rows["kind"] == "ok").groupby(gt_rows["gt_part"]).mean().to_dict()
        weight = np.array([recall.get(c, 0.0) for c in out.loc[sp, "gt_part"]], dtype=float)
        out.loc[sp, "score"] = out.loc[sp, "score"].to_numpy(float) * weight
    return out, problems


def mistakes(findings: pd.DataFrame) -> pd.DataFrame:
    """The likely annotation mistakes, highest score first (ties: image, part id)."""
    m = findings[findings["kind"].isin(MISTAKE_KINDS)]
    return m.sort_values(["score", "image", "part_id", "det_id"], ascending=[False, True, True, True],
                         na_position="last").reset_index(drop=True)


def image_scores(findings: pd.DataFrame) -> pd.DataFrame:
    """Per image: ``n_gt, n_det, tp, fp, fn, f1, error`` (= 1 − F1; 0 when the image has neither),
    sorted worst first (then by number of errors, then name).

    ``fp`` counts ``missing``, ``low_conf``, ``mislabelled`` and ``misplaced`` detections; ``fn``
    counts ``spurious``, ``mislabelled`` and ``misplaced`` annotations.
    """
    cols = ["image", "n_gt", "n_det", "tp", "fp", "fn", "f1", "error"]
    if findings.empty:
        return pd.DataFrame(columns=cols)
    k = pd.crosstab(findings["image"], findings["kind"])
    for c in ("ok", "missing", "low_conf", "spurious", "misplaced", "mislabelled"):
        if c not in k.columns:
            k[c] = 0
    out = pd.DataFrame(index=k.index)
    out["tp"] = k["ok"]
    out["fp"] = k["missing"] + k["low_conf"] + k["mislabelled"] + k["misplaced"]
    out["fn"] = k["spurious"] + k["mislabelled"] + k["misplaced"]
    out["n_gt"] = out["tp"] + out["fn"]
    out["n_det"] = out["tp"] + out["fp"]
    denom = 2 * out["tp"] + out["fp"] + out["fn"]
    out["f1"] = np.where(denom > 0, 2 * out["tp"] / denom.where(denom > 0, 1), 1.0)
    out["error"] = 1.0 - out["f1"]
    out = out.reset_index().rename(columns={"index": "image"})
    out["_n_err"] = out["fp"] + out["fn"]
    out = out.sort_values(["error", "_n_err", "image"], ascending=[False, False, True])
    return out[cols].reset_index(drop=True)


def confusion(findings: pd.DataFrame, labels: list[str]) -> np.ndarray:
    """Confusion matrix ``m[pred][true]`` over ``labels + ['background']`` from the findings:
    ``ok`` → (c, c); ``mislabelled`` → (detected, annotated); ``misplaced`` → one miss and one
    false positive of its class; ``missing``/``low_conf`` → (detected, background);
    ``spurious`` → (background, annotated). Classes not in ``labels`` are ignored."""
    idx = {c: i for i, c in enumerate(labels)}
    bg = len(labels)
    m = np.zeros((bg + 1, bg + 1), dtype=int)
    for kind, gp, dp in findings[["kind", "gt_part", "det_part"]].itertuples(index=False):
        if kind in ("ok", "mislabelled") and gp in idx and dp in idx:
            m[idx[dp], idx[gp]] += 1
        elif kind == "misplaced" and gp in idx:
            m[bg, idx[gp]] += 1
            m[idx[gp], bg] += 1
        elif kind in ("missing", "low_conf") and dp in idx:
            m[idx[dp], bg] += 1
        elif kind == "spurious" and gp in idx:
            m[bg, idx[gp]] += 1
    return m
