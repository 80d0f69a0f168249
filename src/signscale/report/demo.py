"""Synthetic inputs for the dashboard: a dataset, a build run and a models folder.

Used by the dashboard tests, its benchmark and the screenshots in ``docs/``; every table has
its real schema (written with :func:`signscale.schema.write_table`) and every folder its real
layout (:mod:`signscale.workspace`), so the dashboard reads them exactly as it reads real
outputs. Nothing here is a model of the sizing method: estimates are truth plus noise.

:func:`make_demo` writes, under ``root``:

* ``dataset/`` — ``images/*.jpg`` (drawn guide signs: board with arrow, route shield and text
  lines, column and arm), ``annotations.parquet`` (scene parts in the image frame, board parts
  in the board frame), ``invalid.parquet``, ``truth.parquet``, ``detections.parquet`` (the
  annotations with injected disagreements: dropped, swapped, shifted and extra boxes) and a few
  near-duplicate image pairs;
* ``run/`` — ``signs.parquet``, ``parts.parquet``, ``failures.parquet``, ``report.json`` and
  ``.batches/<id>.done.json`` + ``<id>.failures.parquet`` commit records;
* ``models/`` — ``registry.parquet`` (model versions per stage with improving metrics) and
  ``<model_id>/evaluation.parquet`` with confusion matrices.
"""

from __future__ import annotations

import hashlib
import json
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa

from .. import schema, vocab
from ..workspace import DatasetDir, ModelsDir, RunDir

_UNIT = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)
#: board-frame boxes (u1, v1, u2, v2) of the drawn board parts
_LAYOUT = {"arrow": (0.06, 0.22, 0.26, 0.86), "route_shield": (0.34, 0.10, 0.50, 0.40),
           "text_line": [(0.34, 0.50, 0.92, 0.66), (0.34, 0.72, 0.84, 0.88)]}


def _quad_from_box(u1, v1, u2, v2) -> np.ndarray:
    return np.array([[u1, v1], [u2, v1], [u2, v2], [u1, v2]], dtype=float)


def _to_img(h: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(uv.reshape(-1, 1, 2).astype(np.float64), h).reshape(-1, 2)


def _scene(rng: np.random.Generator, w: int, h: int, road: str, structure: str) -> dict[str, Any]:
    """Random sign geometry in pixels (board quad, column and arm rectangles, board homography)."""
    bw = rng.uniform(0.30, 0.55) * w
    aspect = rng.uniform(1.6, 2.6)
    bh = bw / aspect
    cx = rng.uniform(0.35, 0.65) * w
    cy = rng.uniform(0.22, 0.40) * h
    skew = rng.uniform(-0.12, 0.12)  # perspective: one side shorter
    hl, hr = bh * (1 + skew) / 2, bh * (1 - skew) / 2
    x1, x2 = cx - bw / 2, cx + bw / 2
    quad = np.array([[x1, cy - hl], [x2, cy - hr], [x2, cy + hr], [x1, cy + hl]])
    col_w = max(4.0, 0.03 * w)
    col_x = x1 - (rng.uniform(0.5, 2.0) * col_w if structure != "roadside" else -bw * 0.45)
    top = (cy - hl - 0.08 * h) if structure != "roadside" else cy + hl
    column = np.array([[col_x, top], [col_x + col_w, top], [col_x + col_w, h - 1.0], [col_x, h - 1.0]])
    arm = None
    if structure != "roadside":
        ay = cy - hl - 0.05 * h
        arm = np.array([[col_x, ay], [x2 - 0.1 * bw, ay], [x2 - 0.1 * bw, ay + 0.6 * col_w], [col_x, ay + 0.6 * col_w]])
    hmat = cv2.getPerspectiveTransform(_UNIT, quad.astype(np.float32)).astype(np.float64)
    return {"quad": quad, "column": column, "arm": arm, "h": hmat, "aspect": aspect}


def _draw(rng: np.random.Generator, w: int, h: int, geo: dict, road: str) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    top = np.array([rng.uniform(200, 250), rng.uniform(150, 215), rng.uniform(90, 170)])  # BGR sky
    bottom = np.minimum(top + rng.uniform(10, 60), 255)
    t = np.linspace(0, 1, h)[:, None]
    img[:] = (top * (1 - t) + bottom * t)[:, None, :].astype(np.uint8)
    horizon = int(rng.uniform(0.52, 0.72) * h)
    for _ in range(int(rng.integers(2, 7))):  # buildings / trees behind the road
        bx, bw_ = rng.uniform(0, w), rng.uniform(0.05, 0.25) * w
        bh_ = rng.uniform(0.05, 0.3) * h
        c = tuple(int(v) for v in rng.uniform(40, 200, 3))
        cv2.rectangle(img, (int(bx), int(horizon - bh_)), (int(bx + bw_), horizon), c, -1)
    img[horizon:] = tuple(int(v) for v in rng.uniform(80, 120, 3))
    vx = w * rng.uniform(0.35, 0.65)
    spread = rng.uniform(0.3, 0.6) * w
    lane = np.array([[vx - 0.04 * w, horizon], [vx + 0.04 * w, horizon], [vx + spread, h], [vx - spread, h]])
    cv2.fillPoly(img, [lane.astype(np.int32)], (70, 72, 76))
    for k in range(6):  # centre line dashes
        y0 = horizon + k * (h - horizon) // 6
        cv2.line(img, (int(vx), y0), (int(vx), y0 + (h - horizon) // 14), (230, 230, 230), 2)
    metal = (170, 170, 165)
    for r in (geo["column"], geo["arm"]):
        if r is not None:
            cv2.fillPoly(img, [np.round(r).astype(np.int32)], metal, cv2.LINE_AA)
    colour = (60, 120, 20) if road == "general" else (130, 70, 10)  # green / blue (BGR)
    q = np.round(geo["quad"]).astype(np.int32)
    cv2.fillPoly(img, [q], colour, cv2.LINE_AA)
    inner = _to_img(geo["h"], _quad_from_box(0.02, 0.04, 0.98, 0.96))
    cv2.polylines(img, [np.round(inner).astype(np.int32)], True, (245, 245, 245), 2, cv2.LINE_AA)
    a = _to_img(geo["h"], np.array([[0.16, 0.86], [0.16, 0.45], [0.08, 0.45], [0.16, 0.22], [0.24, 0.45], [0.19, 0.45],
                                    [0.19, 0.86]]))
    cv2.fillPoly(img, [np.round(a).astype(np.int32)], (245, 245, 245), cv2.LINE_AA)
    s = _to_img(geo["h"], _quad_from_box(*_LAYOUT["route_shield"]))
    cv2.fillPoly(img, [np.round(s).astype(np.int32)], (240, 240, 240) if road == "general" else (30, 120, 30),
                 cv2.LINE_AA)
    for box in _LAYOUT["text_line"]:
        u1, v1, u2, v2 = box
        n = int(rng.integers(3, 7))
        cw = (u2 - u1) / n
        for k in range(n):
            c = _to_img(geo["h"], _quad_from_box(u1 + k * cw + 0.15 * cw, v1, u1 + (k + 0.85) * cw, v2))
            cv2.fillPoly(img, [np.round(c).astype(np.int32)], (235, 235, 235), cv2.LINE_AA)
    noise = rng.normal(0, 3, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def make_demo(root: str | Path, n_images: int = 60, seed: int = 0, size: tuple[int, int] = (480, 360),
              batch_size: int = 20, n_versions: int = 4, write_images: bool = True) -> dict[str, Path]:
    """Write a synthetic dataset, run and models folder under ``root`` (see module docstring).

    Args:
        n_images: images (one sign each; ~3 % become near-duplicates of another image).
        size: image size (W, H) in px.
        batch_size: inputs per committed batch of the run.
        n_versions: model versions per stage in the registry.

    Returns:
        ``{"dataset": path, "run": path, "models": path}``.
    """
    rng = np.random.default_rng(seed)
    root = Path(root)
    ds, run, md = DatasetDir(root / "dataset"), RunDir(root / "run"), ModelsDir(root / "models")
    w, h = size
    ds.images.mkdir(parents=True, exist_ok=True)
    ann, truth, dets, invalid, signs, parts, fails = [], [], [], [], [], [], []
    fmts = ["cvat", "labelstudio", "native"]
    base_t = datetime(2025, 6, 2, 1, 0, tzinfo=timezone.utc)
    dup_of: dict[int, int] = {}
    for i in range(n_images):
        if i > 4 and rng.random() < 0.03:
            dup_of[i] = int(rng.integers(0, i))
    geos: dict[int, tuple] = {}
    dup_sources = set(dup_of.values())
    for i in range(n_images):
        name = f"cam{i % 3}/img_{i:05d}.jpg"
        if i in dup_of:
            road, structure, geo, img0 = geos[dup_of[i]]
            img = np.clip(img0.astype(int) + int(rng.integers(2, 6)), 0, 255).astype(np.uint8)
        else:
            road = "expressway" if rng.random() < 0.35 else "general"
            structure = str(rng.choice(vocab.STRUCTURE_TYPES, p=[0.3, 0.35, 0.15, 0.2]))
            geo = _scene(rng, w, h, road, structure)
            img = _draw(rng, w, h, geo, road) if write_images else None
        geos[i] = (road, structure, geo, img if i in dup_sources else None)  # keep pixels only for copies
        if write_images:
            p = ds.images / name
            p.parent.mkdir(parents=True, exist_ok=True)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 88])
            p.write_bytes(buf.tobytes())
        sid = f"s{i:05d}"
        src = fmts[i % 3] if i % 7 else "synth"
        row0 = {"image": name, "width": w, "height": h, "sign_id": sid, "occluded": False, "attributes": None,
                "source_format": src, "board_id": None}
        scene_parts = [("board", geo["quad"]), ("column", geo["column"])] + ([("arm", geo["arm"])] if geo["arm"] is not None else [])
        gt_img: list[tuple[str, str, np.ndarray]] = []
        for k, (cls, q) in enumerate(scene_parts):
            pid = f"{sid}-{cls}"
            ann.append({**row0, "part_id": pid, "part": cls, "frame": "image", "quad": q.reshape(-1).tolist(),
                        "occluded": bool(cls == "column" and rng.random() < 0.1)})
            gt_img.append((pid, cls, q))
        board_parts = [("arrow", _LAYOUT["arrow"]), ("route_shield", _LAYOUT["route_shield"])] + \
                      [("text_line", b) for b in _LAYOUT["text_line"]]
        for k, (cls, box) in enumerate(board_parts):
            pid = f"{sid}-{cls}-{k}"
            uv = _quad_from_box(*box)
            ann.append({**row0, "part_id": pid, "part": cls, "frame": "board", "board_id": f"{sid}-board",
                        "quad": uv.reshape(-1).tolist()})
            gt_img.append((pid, cls, _to_img(geo["h"], uv)))
        if rng.random() < 0.04:
            invalid.append({"file": f"exports/{src}_batch{i % 4}.json", "image": name, "part_id": f"{sid}-text_line-9",
                            "error": str(rng.choice(["self_intersecting", "out_of_bounds", "vertex_count"])),
                            "message": "text_line quad: corners cross (bow-tie)"})
        # detections with injected disagreements
        for j, (pid, cls, q) in enumerate(gt_img):
            x1, y1 = q.min(0)
            x2, y2 = q.max(0)
            bw_, bh_ = x2 - x1, y2 - y1
            r = rng.random()
            if r < 0.04:
                continue  # spurious annotation (nothing detected)
            dcls, conf = cls, float(rng.uniform(0.6, 0.99))
            jit = rng.normal(0, 0.03, 4) * [bw_, bh_, bw_, bh_]
            if r < 0.07 and cls in vocab.BOARD_PARTS:
                dcls = str(rng.choice([c for c in vocab.BOARD_PARTS if c != cls]))
            elif r < 0.10:
                jit = np.array([0.7 * bw_, 0.2 * bh_, 0.7 * bw_, 0.2 * bh_])
            dets.append({"image": name, "det_id": f"d{i}-{j}", "stage": "scene" if cls in vocab.SCENE_PARTS else "board",
                         "part": dcls, "confidence": conf, "x1": float(x1 + jit[0]), "y1": float(y1 + jit[1]),
                         "x2": float(x2 + jit[2]), "y2": float(y2 + jit[3]), "quad": None, "frame": "image",
                         "model_id": "scene-v4+board-v4"})
        if rng.random() < 0.10:
            bx, by = rng.uniform(0.05, 0.7) * w, rng.uniform(0.05, 0.5) * h
            dets.append({"image": name, "det_id": f"d{i}-x", "stage": "board", "part": "route_shield",
                         "confidence": float(rng.uniform(0.5, 0.95)), "x1": bx, "y1": by, "x2": bx + 0.06 * w,
                         "y2": by + 0.06 * w, "quad": None, "frame": "image", "model_id": "scene-v4+board-v4"})
        # truth and estimates
        bw_m = float(rng.uniform(2.2, 5.0) if road == "general" else rng.uniform(3.5, 7.5))
        bh_m = bw_m / geo["aspect"]
        dist = float(rng.uniform(12, 85))
        clearance = float(rng.uniform(4.7, 5.6) if structure != "roadside" else rng.uniform(1.0, 2.0))
        col_d = 0.2673 if structure != "gantry" else 0.3556
        truth.append({"image": name, "sign_id": sid, "design_id": f"{road[:3]}-{structure}-{int(bw_m * 10)}",
                      "structure_type": structure, "road_class": road, "size_class": "H300" if road == "general" else "H500",
                      "char_height_mm": 300.0 if road == "general" else 500.0, "board_width_m": bw_m,
                      "board_height_m": bh_m, "column_diameter_m": col_d, "column_height_m": clearance + bh_m + 0.5,
                      "arm_diameter_m": 0.2 if structure != "roadside" else None,
                      "arm_length_m": bw_m + 1.0 if structure != "roadside" else None, "clearance_m": clearance,
                      "distance_m": dist, "image_width": w, "image_height": h, "fx": 0.9 * w, "fy": 0.9 * w,
                      "cx": w / 2, "cy": h / 2, "camera_model": "phone", "camera_height_m": 1.5,
                      "rvec": [0.0, 0.0, 0.0], "tvec": [0.0, 0.0, dist], "board_quad": geo["quad"].reshape(-1).tolist()})
        key = hashlib.sha256(name.encode()).hexdigest()
        u = rng.random()
        if u < 0.03:
            fails.append({"image": name, "stage": str(rng.choice(["load", "detect", "size", "assemble"], p=[0.2, 0.4, 0.3, 0.1])),
                          "error": str(rng.choice(["DecodeError", "NoBoardQuad", "BoardTooSmall"])),
                          "message": "synthetic failure", "input_sha256": key, "_key": key})
            continue
        status = "fallback" if u < 0.13 else ("failed" if u < 0.15 else "ok")
        sigma = (0.03 + 0.0012 * dist) * (2.0 if status == "fallback" else 1.0)
        ew, eh = [float(rng.normal(0, sigma)) for _ in range(2)]
        est_w, est_h = bw_m * (1 + ew), bh_m * (1 + eh)
        lo_f, hi_f = np.exp(-1.645 * sigma * 0.9), np.exp(1.645 * sigma * 0.9)
        failed = status == "failed"
        sign_id = f"{key[:16]}-0"
        bq = (geo["quad"] + rng.normal(0, 1.0, (4, 2))).reshape(-1).tolist()
        signs.append({"image": name, "sign_id": sign_id,
                      "board_width_m": None if failed else est_w, "board_height_m": None if failed else est_h,
                      "board_width_lo_m": None if failed else est_w * lo_f, "board_width_hi_m": None if failed else est_w * hi_f,
                      "board_height_lo_m": None if failed else est_h * lo_f,
                      "board_height_hi_m": None if failed else est_h * hi_f, "road_class": road,
                      "structure_type": structure, "design_id": truth[-1]["design_id"] if status == "fallback" else None,
                      "basis": (f"design:{truth[-1]['design_id']}" if status == "fallback" else
                                "failed:board_too_small" if failed else "parts:arrow_width+route_shield"),
                      "column_diameter_m": None if failed else col_d * (1 + float(rng.normal(0, 0.08))),
                      "column_height_m": None if failed else truth[-1]["column_height_m"] * (1 + float(rng.normal(0, 0.06))),
                      "distance_m": None if failed else dist * (1 + float(rng.normal(0, 0.05))),
                      "clearance_m": None if failed else clearance * (1 + float(rng.normal(0, 0.05))),
                      "asset": None if failed else f"assets/{sign_id}.glb", "status": status,
                      "size_class": truth[-1]["size_class"], "char_height_mm": truth[-1]["char_height_mm"],
                      "confidence": float(rng.uniform(0.5, 0.95)), "camera_source": "exif", "board_quad": bq,
                      "basis_detail": json.dumps({"status_reason": "no_reference" if status == "fallback" else None,
                                                  "references": [{"part": "arrow", "scale": 1.0 + ew}],
                                                  "size_class": truth[-1]["size_class"], "aspect_method": "focal"}),
                      "lat": None, "lon": None, "heading_deg": None, "input_sha256": key, "_key": key})
        if not failed:
            for cls, dim in (("board", est_w), ("column", col_d), ("arrow", 0.3)):
                parts.append({"sign_id": sign_id, "part_id": f"{sign_id}-{cls}", "part": cls, "source": "detected",
                              "confidence": 0.9, "x1": None, "y1": None, "x2": None, "y2": None, "quad": None,
                              "width_m": dim})
    # ---- dataset tables
    schema.write_table(ann, ds.annotations_table, "annotations")
    schema.write_table(invalid, ds.invalid, "invalid")
    schema.write_table(truth, ds.truth, "truth")
    schema.write_table(dets, ds.detections, "detections")
    # ---- run: batches over the inputs in order
    run.batches.mkdir(parents=True, exist_ok=True)
    names = [f"cam{i % 3}/img_{i:05d}.jpg" for i in range(n_images)]
    t = base_t.timestamp()
    fail_by_image = {f["image"]: f for f in fails}
    for b in range(0, n_images, batch_size):
        chunk = names[b:b + batch_size]
        secs = float(len(chunk) * rng.uniform(0.25, 0.45))
        t += secs + float(rng.uniform(0.5, 3.0))
        bid = "b-" + hashlib.sha256("".join(chunk).encode()).hexdigest()[:24]
        bf = [fail_by_image[n] for n in chunk if n in fail_by_image]
        tab = schema.to_table(bf, "failures") if bf else schema.empty("failures").append_column(
            "_key", pa.array([], pa.string()))
        schema.write_table(tab, run.batch_table(bid, "failures"), "failures")
        stage = {"load": 0.05 * secs, "detect": 0.55 * secs, "size": 0.25 * secs, "assemble": 0.15 * secs}
        schema.atomic_write_json(run.batches / f"{bid}.done.json",
                                 {"batch_id": bid, "keys": [hashlib.sha256(n.encode()).hexdigest() for n in chunk],
                                  "committed_at": t, "seconds": secs, "n": len(chunk), "stage_seconds": stage,
                                  "images": chunk})
    schema.write_table([{k: v for k, v in s.items() if k != "_key"} for s in signs], run.signs, "signs")
    schema.write_table(parts, run.parts, "parts")
    schema.write_table([{k: v for k, v in f.items() if k != "_key"} for f in fails], run.failures, "failures")
    schema.atomic_write_json(run.report, {"images": n_images, "signs": len(signs), "failures": len(fails),
                                          "finished_at": datetime.fromtimestamp(t, timezone.utc).isoformat()})
    # ---- models
    reg, n_cls = [], {"scene": vocab.SCENE_PARTS, "board": vocab.BOARD_PARTS}
    for stage, classes in n_cls.items():
        for v in range(1, n_versions + 1):
            mid = f"{stage}-v{v}"
            ap = {c: float(np.clip(0.35 + 0.12 * v + rng.normal(0, 0.04) - 0.05 * k, 0, 0.98))
                  for k, c in enumerate(classes)}
            m = {"onnx": {"map50": float(np.mean(list(ap.values()))), "map50_95": float(np.mean(list(ap.values())) * 0.6),
                          "precision": 0.5 + 0.1 * v, "recall": 0.45 + 0.1 * v, "ap50": ap, "split": "test"}}
            created = base_t - timedelta(days=30 * (n_versions - v))
            reg.append({"model_id": mid, "stage": stage, "path": f"{mid}/model.onnx", "dataset_hash": f"h{v}",
                        "params": "{}", "metrics": json.dumps(m), "files": "{}", "created_at": created,
                        "parent_model": f"{stage}-v{v - 1}" if v > 1 else None, "promoted": v == n_versions,
                        "notes": None, "promoted_at": created if v == n_versions else None, "imgsz": 640})
            if v == n_versions:
                labels = list(classes) + ["background"]
                k = len(labels)
                mat = np.zeros((k, k), dtype=int)
                for j in range(k - 1):
                    tot = int(rng.integers(40, 120))
                    hit = int(tot * ap[classes[j]])
                    mat[j, j] = hit
                    mat[k - 1, j] = tot - hit
                    mat[j, k - 1] = int(rng.integers(1, 12))
                    if k > 3:
                        mat[(j + 1) % (k - 1), j] = int(rng.integers(0, 6))
                ev = [{"model_id": mid, "backend": "onnx", "dataset_hash": f"h{v}", "split": "test", "part": "all",
                       "precision": m["onnx"]["precision"], "recall": m["onnx"]["recall"], "map50": m["onnx"]["map50"],
                       "map50_95": m["onnx"]["map50_95"], "corner_error_px": 2.1 if stage == "scene" else None,
                       "created_at": created + timedelta(hours=1), "stage": stage, "n_images": 40,
                       "confusion": json.dumps({"labels": labels, "matrix": mat.tolist()}), "ms_per_image": 43.0}]
                ev += [{"model_id": mid, "backend": "onnx", "dataset_hash": f"h{v}", "split": "test", "part": c,
                        "precision": None, "recall": None, "map50": ap[c], "map50_95": ap[c] * 0.6,
                        "created_at": created + timedelta(hours=1), "stage": stage} for c in classes]
                schema.write_table(ev, md.model(mid) / "evaluation.parquet", "evaluation")
    schema.write_table(reg, md.registry, "registry")
    return {"dataset": ds.root, "run": run.root, "models": md.root}


def main(argv: list[str] | None = None) -> int:
    """``python -m signscale.report.demo --out DIR [--n N] [--seed S]``: demo inputs in
    ``DIR/inputs`` and their dashboard in ``DIR/site`` (what the screenshots in docs/ show)."""
    import argparse

    from . import inputs, site

    ap = argparse.ArgumentParser(description="synthetic dashboard inputs and their dashboard")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--thumbs", type=int, default=24, help="thumbnails per gallery")
    a = ap.parse_args(argv)
    dirs = make_demo(a.out / "inputs", n_images=a.n, seed=a.seed)
    s = site.build_site(a.out / "site", [inputs.load_dataset(dirs["dataset"])], [inputs.load_run(dirs["run"])],
                        inputs.load_models(dirs["models"]), site.SiteOptions(max_thumbs=a.thumbs))
    print(f"{a.out / 'site' / 'index.html'} ({s['files']} files, {s['seconds']} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
