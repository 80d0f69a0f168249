"""Detector benchmark: ONNX vs PyTorch inference time, held-out mAP, false detections on real photos.

Usage::

    python bench/bench_detect.py --models data/models --dataset DATASET [--street ../shared/real-street]
                                 [--threads 2] [--repeat 20] [--out bench/detect.json]

* timing: the same letterboxed input through onnxruntime (``Detector``) and through the PyTorch
  network (``TorchDetector``, same pre/post-processing) and Ultralytics' own ``.pt`` predictor,
  per image incl. pre/post-processing, median of ``--repeat`` runs, for each stage;
* accuracy: :func:`signscale.detect.workflow.evaluate_model` on the held-out ``test`` split
  (mAP50, mAP50-95, per-class AP50, corner error mean/median);
* supports in the photo (when the models include a structure stage): the staged pipeline's
  columns and arms (structure model on the windows of the scene model's boards) scored on the
  whole test photos (:func:`signscale.detect.workflow.evaluate_supports_in_photo`), next to the
  scene model's own column/arm AP50;
* false detections per image on the real street photos (none holds an overhead guide board):
  scene-stage detections with conf ≥ 0.25, per class, and what the pipeline reports as signs
  (boards at its threshold, ``TwoStageConfig.scene_conf``) with their supports; skipped when the
  folder is absent.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path


def _time(fn, repeat: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(ts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=None, help="models folder (default: shipped data/models)")
    ap.add_argument("--dataset", required=True, help="dataset folder with yolo/scene_pose and yolo/board")
    ap.add_argument("--street", default=str(Path(__file__).resolve().parents[2] / "shared" / "real-street"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    from signscale.env import configure_offline

    configure_offline()
    import cv2

    from signscale.detect.data import read_yolo_set, resolve_data_yaml
    from signscale.detect.onnx import Detector, TwoStageConfig, detect_sign_parts
    from signscale.detect.torch_backend import TorchDetector
    from signscale.detect.train import prepare_ultralytics
    from signscale.detect.workflow import evaluate_model, evaluate_supports_in_photo, resolve_models
    from signscale.workspace import models_dir

    prepare_ultralytics()
    import torch
    from ultralytics import YOLO

    torch.set_num_threads(a.threads)
    refs = resolve_models(a.models or models_dir())
    report: dict = {"threads": a.threads, "stages": {}}
    for ref in refs:
        y = resolve_data_yaml(a.dataset, ref.stage)
        img = cv2.imread(str(read_yolo_set(y).images("test")[0]))
        ort = Detector.load(ref.onnx, intra_op_threads=a.threads)
        timing = {"onnx_ms": _time(lambda: ort.predict(img), a.repeat)}
        if ref.weights is not None:
            pt = TorchDetector.load(ref.weights, intra_op_threads=a.threads)
            timing["pytorch_ms"] = _time(lambda: pt.predict(img), a.repeat)
            best = ref.weights.parent / "best.pt"
            if best.is_file():  # our own checkpoint, listed with its sha256 in the registry
                yp = YOLO(str(best))
                timing["ultralytics_pt_ms"] = _time(
                    lambda: yp.predict(img, imgsz=ort.imgsz, verbose=False, device="cpu"), a.repeat)
        rep, _ = evaluate_model(ref, a.dataset, backends=("onnx",), split="test")
        m = rep["onnx"]
        report["stages"][ref.stage] = {
            "model_id": ref.model_id, "imgsz": ort.imgsz, "timing": timing,
            "test": {k: m[k] for k in ("map50", "map50_95", "corner_error_px", "corner_error_median_px",
                                       "n_images")},
            "ap50": {k: v["ap50"] for k, v in m["per_class"].items()},
        }
    street = Path(a.street)
    by_stage = {r.stage: r for r in refs}
    scene_ref, structure_ref = by_stage.get("scene"), by_stage.get("structure")
    structure = Detector.load(structure_ref.onnx, intra_op_threads=a.threads) if structure_ref else None
    det = Detector.load(scene_ref.onnx, intra_op_threads=a.threads) if scene_ref else None
    if det is not None and structure is not None:
        m = evaluate_supports_in_photo(det, structure, resolve_data_yaml(a.dataset, "scene"), "test",
                                       board_conf=TwoStageConfig().scene_conf)
        report["supports_in_photo"] = {"ap50": {k: m.per_class[k]["ap50"] for k in ("column", "arm")},
                                       "ap50_95": {k: m.per_class[k]["ap50_95"] for k in ("column", "arm")},
                                       "recall": {k: m.per_class[k]["recall"] for k in ("column", "arm")},
                                       "n_images": m.n_images}
    if street.is_dir() and det is not None:
        files = sorted(street.glob("*.jpg"))
        counts: dict[str, int] = {}
        signs = supports = 0
        for f in files:
            im = cv2.imread(str(f))
            if im is None:
                continue
            for d in det.predict(im, conf=0.25):
                counts[d.part] = counts.get(d.part, 0) + 1
            found = detect_sign_parts(im, det, None, TwoStageConfig(refine_corners=False), structure)
            signs += len(found)
            supports += sum(p.part in ("column", "arm") for s in found for p in s.parts)
        n = max(len(files), 1)
        report["real_street"] = {"images": len(files), "false_per_image": sum(counts.values()) / n,
                                 "per_class": {k: v / n for k, v in counts.items()},
                                 "pipeline_signs_per_image": signs / n, "pipeline_supports_per_image": supports / n}
    else:
        report["real_street"] = {"skipped": f"{street} not found"}
    text = json.dumps(report, indent=2)
    print(text)
    if a.out:
        from signscale.schema import atomic_write_text

        atomic_write_text(a.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
