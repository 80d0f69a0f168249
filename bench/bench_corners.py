"""Board-corner refinement benchmark: corner error before/after :func:`refine_board_quad`.

Usage::

    signscale synth --out /tmp/h8_synth --n 60 --seed 7      # ground truth (not committed)
    python bench/bench_corners.py --dataset /tmp/h8_synth [--n 60] [--trials 3] [--seed 0]
                                  [--street /work/shared/real-street] [--json out.json]

For every annotated ``board`` of the first ``--n`` images of a native-format dataset
(``annotations.json`` + ``images/``; the synthetic board quad is the exact projected front
face), the true corners are perturbed ``--trials`` times in each mode and refined:

* ``random``: each corner moved by an independent random offset of 2–6 px (uniform length,
  uniform direction);
* ``coarse``: what a coarse keypoint model does — the whole quad scaled about its centre by
  0.97–1.03, shifted by up to ±3 px, each corner snapped to a 2.67 px grid (480 px model input
  for a 1280 px photo) plus 1 px Gaussian noise.

Corner error = Euclidean distance of a corner to its true position (px). The markdown table
gives median / p90 before and after, the fraction of quads refined, and the fraction of
corners made worse by more than 1 px, for un-occluded boards, occluded boards (annotation
``occluded``), and all. With ``--street``, random quads (8 per photo, on blue-ish regions when
there are any) are refined on the real photos to check that nothing crashes and how often the
refinement is rejected (no ground truth there).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from signscale.annotate import native  # noqa: E402
from signscale.detect.corners import refine_board_quad  # noqa: E402

GRID_PX = 1280 / 480
CFG = None


def perturb(quad: np.ndarray, mode: str, rng: np.random.Generator) -> np.ndarray:
    """A perturbed copy of ``quad`` (see the module docstring for the modes)."""
    q = np.asarray(quad, float)
    if mode == "random":
        r = rng.uniform(2.0, 6.0, 4)
        a = rng.uniform(0, 2 * np.pi, 4)
        return q + np.column_stack([r * np.cos(a), r * np.sin(a)])
    if mode == "coarse":
        c = q.mean(axis=0)
        out = c + (q - c) * rng.uniform(0.97, 1.03) + rng.uniform(-3, 3, 2)
        out = (np.floor(out / GRID_PX) + 0.5) * GRID_PX
        return out + rng.normal(0, 1.0, (4, 2))
    raise ValueError(f"unknown perturbation mode {mode!r}")


def _stats(before: list[float], after: list[float]) -> dict:
    b, a = np.asarray(before), np.asarray(after)
    if not len(b):
        return {"corners": 0}
    return {"corners": int(len(b)), "before_median": float(np.median(b)), "before_p90": float(np.percentile(b, 90)),
            "after_median": float(np.median(a)), "after_p90": float(np.percentile(a, 90)),
            "worse_1px": float(np.mean(a > b + 1.0))}


def run_synth(dataset: Path, n: int, trials: int, seed: int, modes: tuple[str, ...]) -> dict:
    aset = native.load(dataset / "annotations.json")
    rng = np.random.default_rng(seed)
    rows: dict = {}
    times = []
    for im in aset.images[:n]:
        img = cv2.imread(str(dataset / "images" / im.image))
        if img is None:
            raise SystemExit(f"{dataset / 'images' / im.image}: cannot read")
        for p in im.parts:
            if p.part != "board":
                continue
            group = "occluded" if p.occluded else "clean"
            for mode in modes:
                for _ in range(trials):
                    q = perturb(p.quad, mode, rng)
                    t0 = time.perf_counter()
                    res = refine_board_quad(img, q, config=CFG)
                    times.append(time.perf_counter() - t0)
                    eb = np.linalg.norm(q - p.quad, axis=1)
                    ea = np.linalg.norm(res.quad - p.quad, axis=1)
                    for g in (group, "all"):
                        r = rows.setdefault((mode, g), {"before": [], "after": [], "quads": 0, "refined": 0,
                                                        "reasons": {}})
                        r["before"] += eb.tolist()
                        r["after"] += ea.tolist()
                        r["quads"] += 1
                        r["refined"] += res.status == "refined"
                        if res.status == "kept" and g == "all":
                            key = res.reason.split(" (")[0].split(":")[0]
                            r["reasons"][key] = r["reasons"].get(key, 0) + 1
    out = {}
    for (mode, g), r in sorted(rows.items()):
        s = _stats(r["before"], r["after"])
        s.update(quads=r["quads"], refined_frac=r["refined"] / max(r["quads"], 1), kept_reasons=r["reasons"])
        out[f"{mode}/{g}"] = s
    out["ms_per_quad_median"] = 1000 * float(np.median(times)) if times else None
    return out


def _blue_boxes(img: np.ndarray) -> list[tuple[int, int, int, int]]:
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    m = cv2.inRange(hsv, (95, 80, 40), (130, 255, 255))
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    n, _, st, _ = cv2.connectedComponentsWithStats(m)
    return [tuple(int(v) for v in st[i, :4]) for i in range(1, n) if st[i, 2] >= 20 and st[i, 3] >= 12]


def run_street(folder: Path, seed: int, per_image: int = 8) -> dict:
    rng = np.random.default_rng(seed)
    n_img = n_q = refined = 0
    errors: list[str] = []
    moves = []
    t_all = []
    for path in sorted(folder.glob("*.jpg")):
        img = cv2.imread(str(path))
        if img is None:
            errors.append(f"{path.name}: unreadable")
            continue
        h, w = img.shape[:2]
        n_img += 1
        boxes = _blue_boxes(img)
        for k in range(per_image):
            if boxes and k % 2 == 0:
                x, y, bw, bh = boxes[int(rng.integers(len(boxes)))]
            else:
                bw, bh = int(rng.uniform(0.05, 0.3) * w), int(rng.uniform(0.03, 0.2) * h)
                x, y = int(rng.uniform(0, w - bw)), int(rng.uniform(0, h - bh))
            q = np.array([[x, y], [x + bw, y], [x + bw, y + bh], [x, y + bh]], float)
            q += rng.uniform(-0.04, 0.04, (4, 2)) * np.array([bw, bh])
            try:
                t0 = time.perf_counter()
                res = refine_board_quad(img, q, config=CFG)
                t_all.append(time.perf_counter() - t0)
            except Exception as exc:  # the point of this run: report any crash
                errors.append(f"{path.name}: {type(exc).__name__}: {exc}")
                continue
            n_q += 1
            if res.status == "refined":
                refined += 1
                moves.append(float(res.shift_px.max()))
    return {"images": n_img, "quads": n_q, "refined_frac": refined / max(n_q, 1), "errors": errors,
            "refined_max_shift_median_px": float(np.median(moves)) if moves else None,
            "ms_per_quad_median": 1000 * float(np.median(t_all)) if t_all else None}


def markdown(res: dict) -> str:
    lines = ["| perturbation | boards | corners | before median | before p90 | after median | after p90 | "
             "refined | worse > 1 px |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for key, s in res.items():
        if "/" not in key or not s.get("corners"):
            continue
        mode, g = key.split("/")
        lines.append(f"| {mode} | {g} | {s['corners']} | {s['before_median']:.2f} | {s['before_p90']:.2f} | "
                     f"{s['after_median']:.2f} | {s['after_p90']:.2f} | {100 * s['refined_frac']:.0f} % | "
                     f"{100 * s['worse_1px']:.1f} % |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, required=True, help="native dataset folder (annotations.json, images/)")
    ap.add_argument("--n", type=int, default=60, help="images to use (default 60)")
    ap.add_argument("--trials", type=int, default=3, help="perturbations per board and mode")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modes", default="random,coarse")
    ap.add_argument("--street", type=Path, default=None, help="folder of real photos (no ground truth)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    res = run_synth(a.dataset, a.n, a.trials, a.seed, tuple(a.modes.split(",")))
    print(markdown(res))
    print(f"\nrefinement time per quad (median): {res['ms_per_quad_median']:.1f} ms")
    for key, s in res.items():
        if key.endswith("/all") and s.get("kept_reasons"):
            print(f"kept ({key}): {s['kept_reasons']}")
    if a.street is not None:
        st = run_street(a.street, a.seed)
        res["street"] = st
        print(f"\nreal street photos: {st['images']} images, {st['quads']} random quads, "
              f"{100 * st['refined_frac']:.0f} % refined, {len(st['errors'])} errors, "
              f"{st['ms_per_quad_median']:.1f} ms per quad")
        for e in st["errors"]:
            print("  ERROR", e)
    if a.json:
        a.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
