"""Board-corner error of the shipped two-stage pipeline on held-out synthetic photos.

For every image of a dataset's held-out ``test`` split (the converter's content-hash split),
runs ``detect_sign_parts`` at full resolution with and without the corner refinement and
compares each detected board quad with the annotated one (matched by nearest centre, within
half the board's size). Also reports board recall/precision at that matching.

    python bench/bench_pipeline_corners.py --dataset DATASET_DIR [--models data/models] [--split test]

Prints a markdown table and writes bench/results/pipeline_corners.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--models", type=Path, default=REPO / "data" / "models")
    ap.add_argument("--split", default="test", help="test | val | train | all (every image: for a set none of "
                    "the models was trained on)")
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "pipeline_corners.json")
    a = ap.parse_args()

    import cv2

    from signscale.annotate import native
    from signscale.annotate.yolo import split_of
    from signscale.detect.onnx import TwoStageConfig, load_detectors
    from signscale.workspace import DatasetDir

    ds = DatasetDir(a.dataset)
    aset = native.load(ds.annotations)
    stages = load_detectors(a.models, intra_op_threads=2)
    errs = {"keypoints": [], "refined": []}
    n_true = n_found = n_det = 0
    for im in aset.images:
        path = ds.images / Path(im.image).name
        data = path.read_bytes()
        if a.split != "all" and split_of(hashlib.sha256(data).hexdigest()) != a.split:
            continue
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        truth = [p.quad for p in im.parts if p.part == "board" and p.frame == "image"]
        n_true += len(truth)
        runs = {k: stages.detect(img, TwoStageConfig(refine_corners=(k == "refined")))
                for k in errs}
        n_det += len(runs["refined"])
        for k, signs in runs.items():
            for t in truth:
                c = t.mean(0)
                size = float(np.linalg.norm(t[1] - t[0]))
                best = min(signs, key=lambda s: np.linalg.norm(s.board.quad.mean(0) - c), default=None)
                if best is None or np.linalg.norm(best.board.quad.mean(0) - c) > 0.5 * size:
                    continue
                if k == "refined":
                    n_found += 1
                errs[k].extend(np.linalg.norm(best.board.quad - t, axis=1).tolist())
    res = {"split": a.split, "boards_true": n_true, "boards_detected": n_det, "boards_matched": n_found,
           "board_recall": round(n_found / max(1, n_true), 3), "board_precision": round(n_found / max(1, n_det), 3)}
    for k, v in errs.items():
        v = np.asarray(v)
        res[f"corner_median_px_{k}"] = round(float(np.median(v)), 2) if len(v) else None
        res[f"corner_p90_px_{k}"] = round(float(np.percentile(v, 90)), 2) if len(v) else None
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")
    print("| metric | value |\n|---|---|")
    for k, v in res.items():
        print(f"| {k} | {v} |")


if __name__ == "__main__":
    main()
