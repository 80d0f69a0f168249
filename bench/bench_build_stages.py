"""CPU time per image of each stage of the bulk build, against the raw detector (one thread).

Runs the build's per-image steps one after the other on the bundled samples — hash + decode,
every ONNX stage without and with the corner refinement, sizing (as the build sizes a detected
sign: with a refused quad refined again), assembly, table rows — and
times each with the process CPU clock; the sizing engine's calls into
``signscale.size.references`` and ``signscale.size.fusion`` are timed apart (wrapped where
:mod:`signscale.size.estimate` calls them). Every pass covers all samples; the figure of a
stage is its least disturbed pass (the minimum), since other jobs share the cores.

    python bench/bench_build_stages.py [--passes 8]

Prints a markdown table (ms per image and × the raw detector) and writes
bench/results/build_stages.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]

from bench.machine import describe  # noqa: E402

#: Calls of the sizing engine into modules timed on their own (those present are wrapped).
ENGINE_CALLS = ("measure_references", "board_quad_check", "board_colour", "fuse")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=REPO / "data" / "models")
    ap.add_argument("--samples", type=Path, default=REPO / "data" / "samples" / "images")
    ap.add_argument("--passes", type=int, default=8)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "build_stages.json")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)  # one thread per core, as in the build's worker processes

    from signscale.assemble import asset_glb, signal_record, spec_from_estimate
    from signscale.build.cameras import CameraTable
    from signscale.build.load import decode_image
    from signscale.build.pipeline import estimate_detected_sign, part_rows, sign_row
    from signscale.catalogs import load_design_catalog, load_parts_catalog
    from signscale.detect import onnx
    from signscale.detect.onnx import TwoStageConfig, load_detectors
    from signscale.size import SizingConfig
    from signscale.size import estimate as engine
    from signscale.size.estimate import photo_horizon

    files = sorted(a.samples.glob("*.jpg"))
    datas = [p.read_bytes() for p in files]
    stages = load_detectors(a.models, intra_op_threads=1)
    pc, dc, cfg, cams = load_parts_catalog(), load_design_catalog(), SizingConfig.default(), CameraTable()
    acc: dict[str, float] = {}

    def timed(name, f):
        def g(*args, **kw):
            t0 = time.process_time()
            try:
                return f(*args, **kw)
            finally:
                acc[name] = acc.get(name, 0.0) + time.process_time() - t0
        return g

    for name in ENGINE_CALLS:
        if hasattr(engine, name):
            setattr(engine, name, timed(f"size: {name}", getattr(engine, name)))
    # the refinement itself, where detect_sign_parts calls it (a difference of two detector runs
    # would carry their inference-time scatter)
    onnx._refined_board_quad = timed("corner refinement", onnx._refined_board_quad)

    def stage(name, f, *args, **kw):
        return timed(name, f)(*args, **kw)

    passes, n_signs = [], 0
    for k in range(a.passes + 1):  # pass 0 warms up (first calls import and compile)
        acc.clear()
        n_signs = 0
        for data, p in zip(datas, files):
            img = stage("load: hash + decode", lambda d: (hashlib.sha256(d).hexdigest(), decode_image(d, p.name))[1], data)
            cam = cams.camera_for(p.name, img.width, img.height, img.exif)
            stage("raw detector", stages.detect, img.bgr, TwoStageConfig(refine_corners=False))
            obs = stages.detect(img.bgr, TwoStageConfig())
            # once per photo, as the build does (signscale.build.pipeline.process_image)
            hz = stage("size: horizon (once per photo)", photo_horizon, img.bgr, cam, cfg) if obs else None
            for o in obs:
                n_signs += 1
                est = stage("size: all", estimate_detected_sign, o, cam, pc, dc, img.bgr, config=cfg, horizon=hz)
                if est.status != "failed":
                    spec = stage("assemble", spec_from_estimate, est)
                    stage("assemble", lambda s: (asset_glb(s), signal_record(s)), spec)
                stage("table rows", lambda e: (sign_row(e, p.name, "", None, cam.source, None), part_rows(e)), est)
        if k:
            passes.append(dict(acc))
    best = {name: min(ps[name] for ps in passes) / len(files) for name in passes[0]}
    raw = best.pop("raw detector")
    rows = {"load: hash + decode": best.pop("load: hash + decode"), "corner refinement": best.pop("corner refinement")}
    engine_calls = {name: best.pop(name) for name in list(best) if name.startswith("size: ") and name != "size: all"}
    rows["size: engine (rectification, Monte Carlo, hypotheses, fail-safe, pose, parts)"] = \
        best.pop("size: all") - sum(engine_calls.values())
    rows.update(engine_calls)
    rows.update(best)
    extra = sum(rows.values())
    res = {"machine": describe(), "images": len(files), "signs_per_pass": n_signs, "passes": a.passes,
           "load_avg_1min": round(os.getloadavg()[0], 1), "raw_detector_cpu_ms": round(1000 * raw, 2),
           "stages_cpu_ms": {k: round(1000 * v, 2) for k, v in rows.items()},
           "all_but_inference_cpu_ms": round(1000 * extra, 2), "all_but_inference_x_raw": round(extra / raw, 3)}
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")
    print(f"{len(files)} images, {n_signs} signs, least disturbed of {a.passes} passes, load {res['load_avg_1min']}\n")
    print("| stage | CPU ms per image | × raw detector |\n|---|---:|---:|")
    print(f"| raw detector (every ONNX stage + crop warps) | {1000 * raw:.1f} | 1.00 |")
    for k, v in rows.items():
        print(f"| {k} | {1000 * v:.1f} | {v / raw:.2f} |")
    print(f"| **everything but inference** | {1000 * extra:.1f} | {extra / raw:.2f} |")


if __name__ == "__main__":
    main()
