"""Detection metrics of a detector (ONNX or PyTorch backend) on one split of a YOLO set.

One implementation for both backends, so their numbers are comparable:

* **mAP50 / mAP50-95** — per class, predictions (``conf ≥ 0.001``) sorted by score are
  matched greedily to the unmatched ground-truth box of that class with the highest IoU
  (≥ threshold); AP is the area under the monotone precision envelope sampled at 101 recall
  points (COCO / Ultralytics interpolation); mAP50-95 averages IoU 0.50:0.05:0.95. Means are
  over the classes present in the ground truth.
* **precision / recall** per class at ``conf ≥ 0.25`` and IoU 0.5.
* **corner error** (scene stage) — ground-truth boards matched one-to-one to predicted boards
  (``conf ≥ 0.25``) by IoU ≥ 0.5, largest IoU first; the error of a match is the mean
  Euclidean distance of the 4 predicted corner keypoints to the true corners, in pixels of
  the original image. Mean and median over matches.
* **confusion matrix** ``[pred][true]`` of size ``(nc + 1)²`` (last index = background) at
  ``conf ≥ 0.25``: class-agnostic one-to-one matches by IoU ≥ 0.5.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from .data import GroundTruth, YoloSet, dataset_hash, read_labels, read_yolo_set
from .onnx import Detection, box_iou

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
CONF_EVAL = 0.25
CONF_MAP = 0.001


def load_ground_truth(ys: YoloSet, split: str, nk: int) -> list[GroundTruth]:
    """Ground truth of every image of ``split`` (boxes/keypoints in pixels)."""
    out = []
    for img in ys.images(split):
        im = cv2.imread(str(img), cv2.IMREAD_UNCHANGED)
        if im is None:
            raise ValueError(f"{img}: unreadable image")
        h, w = im.shape[:2]
        c, b, k = read_labels(ys.label_for(img, split), w, h, nk, n_classes=len(ys.names))
        out.append(GroundTruth(img, w, h, c, b, k))
    return out


def compute_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """101-point interpolated AP of one PR curve (recall increasing)."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    return float(np.trapezoid(np.interp(x, mrec, mpre), x))


def _match_greedy(iou: np.ndarray, thr: float) -> list[tuple[int, int]]:
    """One-to-one pairs (row, col) with IoU ≥ thr, largest IoU first."""
    pairs = []
    if iou.size == 0:
        return pairs
    used_r, used_c = set(), set()
    for idx in np.argsort(-iou, axis=None, kind="stable"):
        r, c = np.unravel_index(idx, iou.shape)
        if iou[r, c] < thr:
            break
        if r in used_r or c in used_c:
            continue
        used_r.add(int(r))
        used_c.add(int(c))
        pairs.append((int(r), int(c)))
    return pairs


@dataclass
class Metrics:
    """Result of :func:`compute_metrics` (see module docstring for definitions)."""

    names: tuple[str, ...]
    per_class: dict[str, dict[str, float | int | None]]
    map50: float
    map50_95: float
    precision: float
    recall: float
    corner_error_px: float | None
    corner_error_median_px: float | None
    corner_matches: int
    confusion: list[list[int]]
    n_images: int
    n_instances: int
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "map50": self.map50, "map50_95": self.map50_95, "precision": self.precision, "recall": self.recall,
            "corner_error_px": self.corner_error_px, "corner_error_median_px": self.corner_error_median_px,
            "corner_matches": self.corner_matches, "n_images": self.n_images, "n_instances": self.n_instances,
            "per_class": self.per_class,
            "confusion": {"labels": list(self.names) + ["background"], "matrix": self.confusion},
            **self.extra,
        }


def compute_metrics(gts: Sequence[GroundTruth], preds: Sequence[Sequence[Detection]], names: Sequence[str],
                    corner_class: int | None = 0, conf: float = CONF_EVAL) -> Metrics:
    """Metrics of predictions ``preds[i]`` (detections of image ``gts[i]``) against the truth.

    Args:
        corner_class: class id whose keypoints are the board corners (``None``: no corner error).
    """
    if len(gts) != len(preds):
        raise ValueError(f"{len(gts)} ground-truth images but {len(preds)} prediction lists")
    nc = len(names)
    nt = len(IOU_THRESHOLDS)
    scores: list[list[float]] = [[] for _ in range(nc)]
    tps: list[list[np.ndarray]] = [[] for _ in range(nc)]
    n_gt = np.zeros(nc, int)
    confusion = np.zeros((nc + 1, nc + 1), int)
    corner_errs: list[float] = []
    for gt, dets in zip(gts, preds):
        for c in gt.classes:
            if 0 <= c < nc:
                n_gt[c] += 1
        for c in range(nc):
            gi = np.nonzero(gt.classes == c)[0]
            pd = sorted([d for d in dets if d.class_id == c], key=lambda d: -d.confidence)
            if not pd:
                continue
            iou = box_iou(np.array([d.box for d in pd]), gt.boxes[gi]) if gi.size else np.zeros((len(pd), 0))
            tp = np.zeros((len(pd), nt), bool)
            for t, thr in enumerate(IOU_THRESHOLDS):
                taken = np.zeros(gi.size, bool)
                for i in range(len(pd)):
                    if not gi.size:
                        break
                    cand = np.where(taken, -1.0, iou[i])
                    j = int(np.argmax(cand))
                    if cand[j] >= thr:
                        taken[j] = True
                        tp[i, t] = True
            scores[c].extend(d.confidence for d in pd)
            tps[c].append(tp)
        # confusion matrix (class-agnostic matching)
        kept = [d for d in dets if d.confidence >= conf]
        iou = box_iou(np.array([d.box for d in kept]).reshape(-1, 4), gt.boxes)
        pairs = _match_greedy(iou, 0.5)
        mp, mg = {p for p, _ in pairs}, {g for _, g in pairs}
        for p, g in pairs:
            confusion[kept[p].class_id, gt.classes[g]] += 1
        for g in range(len(gt.classes)):
            if g not in mg:
                confusion[nc, gt.classes[g]] += 1
        for p in range(len(kept)):
            if p not in mp:
                confusion[kept[p].class_id, nc] += 1
        # board corners
        if corner_class is not None and gt.keypoints is not None:
            gi = np.nonzero(gt.classes == corner_class)[0]
            bd = [d for d in kept if d.class_id == corner_class and d.keypoints is not None]
            if gi.size and bd:
                iou = box_iou(np.array([d.box for d in bd]), gt.boxes[gi])
                for p, g in _match_greedy(iou, 0.5):
                    err = np.linalg.norm(bd[p].keypoints[:4] - gt.keypoints[gi[g]][:4], axis=1).mean()
                    corner_errs.append(float(err))
    per_class: dict[str, dict[str, float | int | None]] = {}
    ap50s, aps, ps, rs = [], [], [], []
    for c, name in enumerate(names):
        s = np.asarray(scores[c])
        tp = np.concatenate(tps[c]) if tps[c] else np.zeros((0, nt), bool)
        order = np.argsort(-s, kind="stable")
        tp = tp[order]
        s = s[order]
        if n_gt[c] == 0:
            per_class[name] = {"ap50": None, "ap50_95": None, "precision": None, "recall": None,
                               "n_instances": 0, "n_predictions": int((s >= conf).sum())}
            continue
        ap = np.zeros(nt)
        if len(s):
            ctp = np.cumsum(tp, axis=0)
            cfp = np.cumsum(~tp, axis=0)
            rec = ctp / n_gt[c]
            prec = ctp / np.maximum(ctp + cfp, 1)
            ap = np.array([compute_ap(rec[:, t], prec[:, t]) for t in range(nt)])
        sel = s >= conf
        n_tp = int(tp[sel, 0].sum()) if len(s) else 0
        n_pred = int(sel.sum())
        p = n_tp / n_pred if n_pred else 0.0
        r = n_tp / n_gt[c]
        per_class[name] = {"ap50": float(ap[0]), "ap50_95": float(ap.mean()), "precision": p, "recall": r,
                           "n_instances": int(n_gt[c]), "n_predictions": n_pred}
        ap50s.append(ap[0])
        aps.append(ap.mean())
        ps.append(p)
        rs.append(r)
    mean = (lambda v: float(np.mean(v)) if v else 0.0)
    return Metrics(tuple(names), per_class, mean(ap50s), mean(aps), mean(ps), mean(rs),
                   float(np.mean(corner_errs)) if corner_errs else None,
                   float(np.median(corner_errs)) if corner_errs else None, len(corner_errs),
                   confusion.tolist(), len(gts), int(n_gt.sum()))


Predictor = Callable[[np.ndarray], list[Detection]]


def evaluate_predictor(predict: Predictor, data_yaml: str | Path, split: str = "test",
                       names: Sequence[str] | None = None) -> Metrics:
    """Run ``predict`` (BGR image → detections at conf ≥ 0.001) over a split and score it.

    The mean inference time per image (pre/post-processing included) is in
    ``metrics.extra["ms_per_image"]``.
    """
    ys = read_yolo_set(data_yaml)
    names = tuple(names or ys.names)
    if tuple(ys.names) != names:
        raise ValueError(f"{data_yaml}: classes {list(ys.names)} differ from the model's {list(names)}")
    nk = ys.kpt_shape[0] if ys.kpt_shape else 0
    gts = load_ground_truth(ys, split, nk)
    if not gts:
        raise ValueError(f"{data_yaml}: split {split!r} has no images")
    preds, elapsed = [], 0.0
    for gt in gts:
        img = cv2.imread(str(gt.image), cv2.IMREAD_COLOR)
        t0 = time.perf_counter()
        preds.append(predict(img))
        elapsed += time.perf_counter() - t0
    m = compute_metrics(gts, preds, names, corner_class=0 if nk else None)
    m.extra["ms_per_image"] = 1000.0 * elapsed / len(gts)
    m.extra["split"] = split
    m.extra["dataset_hash"] = dataset_hash(data_yaml)
    return m


def evaluation_rows(metrics: Metrics, model_id: str, backend: str, stage: str, created_at) -> list[dict[str, Any]]:
    """Rows of the ``evaluation`` table: one per class with ground truth, plus ``all``."""
    base = {"model_id": model_id, "backend": backend, "dataset_hash": metrics.extra.get("dataset_hash", ""),
            "split": metrics.extra.get("split", ""), "created_at": created_at, "stage": stage,
            "n_images": metrics.n_images, "ms_per_image": metrics.extra.get("ms_per_image")}
    rows = [dict(base, part="all", precision=metrics.precision, recall=metrics.recall, map50=metrics.map50,
                 map50_95=metrics.map50_95, corner_error_px=metrics.corner_error_px,
                 corner_error_median_px=metrics.corner_error_median_px, n_instances=metrics.n_instances,
                 confusion=json.dumps({"labels": list(metrics.names) + ["background"], "matrix": metrics.confusion}))]
    for name, pc in metrics.per_class.items():
        rows.append(dict(base, part=name, precision=pc["precision"], recall=pc["recall"], map50=pc["ap50"],
                         map50_95=pc["ap50_95"], n_instances=pc["n_instances"],
                         corner_error_px=metrics.corner_error_px if name == metrics.names[0] and
                         metrics.corner_error_px is not None else None,
                         corner_error_median_px=metrics.corner_error_median_px if name == metrics.names[0] and
                         metrics.corner_error_px is not None else None))
    return rows
