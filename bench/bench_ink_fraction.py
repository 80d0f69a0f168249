"""How much of the nominal size of a text line or route shield its ink occupies, on rendered scenes.

Usage::

    python bench/bench_ink_fraction.py [--n 200] [--seed 6001] [--cache DIR] [--workers 2]

The sizing engine measures a detected text line's height from its ink
(:func:`signscale.size.references.measure_text_line`) and relates it to the parts catalog
through two typeface constants (``SizingConfig.kanji_ink_fraction`` / ``latin_ink_fraction``).
This script measures them: it renders (or reuses) a synthetic set, takes every annotated text
line (exact box: a Japanese line's box is its character frame, H high; a romaji line's box runs
from the capital height to the baseline, H/2 high; known script), perturbs the box as a
detector would (height × U(0.85, 1.15), shifted by U(−0.1, 0.1) of its height, seeded) so that
only the region of interest comes from the box, measures the ink height with fraction 1 and
reports ink height / nominal height per script: median, the robust 1-σ spread (1.4826 MAD
of the log ratio, which is what ``*_ink_spread`` holds), and the same per band of ink height in
photo px. Writes ``bench/results/ink_fraction.md`` and ``.json``.

Use a validation seed (default 6001, the calibration set), never the held-out test seed.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO))

from signscale import schema  # noqa: E402
from signscale.annotate import native  # noqa: E402
from signscale.geometry.rectify import BoardGeometryError, rectify_board  # noqa: E402
from signscale.size import SizingConfig, observations_from_annotations  # noqa: E402
from signscale.size.config import InkModel  # noqa: E402
from signscale.size.references import (PixelMeasurementError, measure_shield, measure_text_line,  # noqa: E402
                                       part_uv)

PX_BANDS = ((4, 6), (6, 8), (8, 10), (10, 13), (13, 17), (17, 25), (25, 1e9))


def robust_sigma(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if len(x) else float("nan")


def measure(ds_root: Path, seed: int) -> dict[str, list[dict]]:
    import cv2

    from bench_sizing import camera_of  # the benchmark's truth camera

    aset = native.load(ds_root / "annotations.json")
    truth = {r["sign_id"]: r for r in schema.read_table(ds_root / "truth.parquet", "truth").to_pylist()}
    raw = InkModel(1.0, 0.0, 0.0, 0.0)  # report the ink height itself
    cfg = replace(SizingConfig(), kanji_ink=raw, latin_ink=raw, text_min_ink_px=4.0, text_max_box_ratio=math.inf,
                  shield_ink=raw, shield_ink_h=raw, shield_min_px=4.0, shield_max_box_ratio=math.inf)
    rng = np.random.default_rng(seed)
    out: dict[str, list[dict]] = {"kanji": [], "latin": [], "shield width": [], "shield height": []}
    for im in aset.images:
        img = cv2.imread(str(ds_root / "images" / im.image), cv2.IMREAD_COLOR)
        for s in observations_from_annotations(im):
            tr = truth.get(s.sign_id)
            if tr is None:
                continue
            try:
                plane = rectify_board(s.board.quad, camera_of(tr), (im.width, im.height))
            except BoardGeometryError:
                continue
            for o in s.parts:
                if o.part == "route_shield":
                    uv = part_uv(o, plane)
                    lo, hi = uv.min(axis=0), uv.max(axis=0)
                    size = hi - lo
                    k = rng.uniform(0.85, 1.25, 2)
                    c = (lo + hi) / 2 + rng.uniform(-0.1, 0.1, 2) * size
                    j = np.array([c - k * size / 2, [c[0] + k[0] * size[0] / 2, c[1] - k[1] * size[1] / 2],
                                  c + k * size / 2, [c[0] - k[0] * size[0] / 2, c[1] + k[1] * size[1] / 2]])
                    try:
                        (mu, mv), _, det = measure_shield(img, plane, j, cfg)
                    except PixelMeasurementError as e:
                        for key in ("shield width", "shield height"):
                            out[key].append({"error": str(e).split(" (")[0]})
                        continue
                    sign = f"{im.image}|{s.sign_id}"
                    out["shield width"].append({"ratio": mu / size[0], "ink_px": det["outline_photo_px"][0], "sign": sign})
                    out["shield height"].append({"ratio": mv / size[1], "ink_px": det["outline_photo_px"][1], "sign": sign})
                    continue
                if o.part != "text_line":
                    continue
                script = "latin" if o.attributes.get("script") == "latin" else "kanji"
                uv = part_uv(o, plane)
                v0, v1 = float(uv[:, 1].min()), float(uv[:, 1].max())
                h = v1 - v0
                k, dv = rng.uniform(0.85, 1.15), rng.uniform(-0.1, 0.1) * h
                cv_ = (v0 + v1) / 2 + dv
                j = uv.copy()
                j[:, 1] = np.where(uv[:, 1] < (v0 + v1) / 2, cv_ - k * h / 2, cv_ + k * h / 2)
                try:
                    val, _, det = measure_text_line(img, plane, j, script == "latin", cfg)
                except PixelMeasurementError as e:
                    out[script].append({"error": str(e).split(" (")[0]})
                    continue
                out[script].append({"ratio": val / h, "ink_px": det["ink_photo_px"], "sign": f"{im.image}|{s.sign_id}"})
    return out


def shared_fraction(e: np.ndarray, signs: list[str]) -> float:
    """The fraction of the residuals' variance common to the lines of one sign (the photo's
    blur and sampling; the intra-class correlation from signs with ≥ 2 lines): shared variance
    = var of the sign means − within-sign variance / lines per sign."""
    by: dict[str, list[float]] = {}
    for x, sg in zip(e, signs):
        by.setdefault(sg, []).append(float(x))
    multi = [np.array(v) for v in by.values() if len(v) >= 2]
    if len(multi) < 5:
        return 0.0
    n = float(np.mean([len(m) for m in multi]))
    within = np.concatenate([m - m.mean() for m in multi])
    var_within = float(np.mean(within ** 2)) * n / (n - 1)
    var_means = float(np.var([m.mean() for m in multi]))
    shared = max(0.0, var_means - var_within / n)
    return shared / (shared + var_within) if shared + var_within > 0 else 0.0


def fit_model(px: np.ndarray, lr: np.ndarray, signs: list[str], min_px: float) -> InkModel:
    """Fit :class:`~signscale.size.config.InkModel` to (ink px, log(ink / nominal)) of the lines
    at least ``min_px`` tall (the engine measures no shorter ones): the fraction is the median,
    the spread the robust σ of lines ≥ 15 px, the scatter term a grid fit to the robust σ of the
    ink-height bands, the shared part from the lines of the same sign (:func:`shared_fraction`)."""
    keep = px >= min_px
    signs = [sg for sg, k in zip(signs, keep) if k]
    px, lr = px[keep], lr[keep]
    f = float(np.median(lr))
    e = lr - f
    spread = robust_sigma(e[px >= 15]) if np.sum(px >= 15) >= 10 else robust_sigma(e)
    bins = [(max(lo, min_px), hi) for lo, hi in PX_BANDS if hi > min_px and np.sum((px >= max(lo, min_px)) & (px < hi)) >= 10]
    meas = [(float(np.median(px[(px >= lo) & (px < hi)])), robust_sigma(e[(px >= lo) & (px < hi)]),
             int(np.sum((px >= lo) & (px < hi)))) for lo, hi in bins]
    best_a = None
    for a in np.arange(0.0, 12.0001, 0.05):
        cost = sum(n * (math.log(math.hypot(spread, (a / m) ** 3)) - math.log(max(sd, 1e-4))) ** 2 for m, sd, n in meas)
        if best_a is None or cost < best_a[0]:
            best_a = (cost, a)
    shared = spread * math.sqrt(shared_fraction(e, signs))
    return InkModel(round(math.exp(f), 4), round(spread, 4), round(float(best_a[1]), 2), round(shared, 4))


def summarise(rows: list[dict], min_px: float) -> dict:
    ok = [r for r in rows if "ratio" in r]
    lr = np.log([r["ratio"] for r in ok]) if ok else np.array([])
    px = np.array([r["ink_px"] for r in ok])
    res = {"lines": len(rows), "measured": len(ok), "median_fraction": float(np.exp(np.median(lr))) if ok else None,
           "spread_log": robust_sigma(lr), "p10_p90": [float(np.exp(np.quantile(lr, q))) for q in (0.1, 0.9)] if ok else None,
           "bands": []}
    for lo, hi in PX_BANDS:
        sel = (px >= lo) & (px < hi)
        if sel.sum():
            res["bands"].append({"ink_px": [lo, hi if hi < 1e9 else None], "n": int(sel.sum()),
                                 "median_fraction": float(np.exp(np.median(lr[sel]))), "spread_log": robust_sigma(lr[sel])})
    if sum(r["ink_px"] >= min_px for r in ok) >= 20:
        m = fit_model(px, lr, [r["sign"] for r in ok], min_px)
        res["model"] = {"fraction": m.fraction, "spread": m.spread, "scatter_px": m.scatter_px, "shared": m.shared}
        for band in res["bands"]:
            lo, hi = band["ink_px"][0], band["ink_px"][1] or 1e9
            mid = float(np.median(px[(px >= lo) & (px < hi)]))
            band["model_sigma"] = m.sigma_at(mid)
    errs: dict[str, int] = {}
    for r in rows:
        if "error" in r:
            key = "".join("N" if ch.isdigit() else ch for ch in r["error"]).replace("N.N", "N").replace("NN", "N")
            errs[key] = errs.get(key, 0) + 1
    res["failures"] = errs
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=6001)
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "signscale-bench-sizing")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(REPO / "bench"))
    from bench_sizing import ensure_dataset

    t0 = time.perf_counter()
    ds = ensure_dataset(a.cache / f"val-{a.seed}-{a.n}", a.n, a.seed, a.workers)
    rows = measure(Path(ds.root), a.seed)
    c0 = SizingConfig()
    mins = {"kanji": c0.text_min_ink_px, "latin": c0.text_min_ink_px, "shield width": c0.shield_min_px,
            "shield height": c0.shield_min_px}
    res = {k: summarise(v, mins[k]) for k, v in rows.items()}
    lines = ["# Text-line ink fraction", "",
             f"Annotated text lines of {a.n} synthetic scenes (seed {a.seed}), region of interest from the box "
             f"perturbed as a detector would; `python bench/bench_ink_fraction.py {' '.join(argv or sys.argv[1:])}` "
             f"in {time.perf_counter() - t0:.0f} s.", "",
             "| part | measured / parts | median ink / nominal | 1-σ spread (log) | p10 – p90 | fitted `InkModel(fraction, spread, scatter_px, shared)` | failures |",
             "|---|---|---|---|---|---|---|"]
    for k, r in res.items():
        mo = r.get("model")
        model = (f"InkModel({mo['fraction']}, {mo['spread']}, {mo['scatter_px']}, {mo['shared']})"
                 if mo else "–")
        fails = ", ".join(f"{e}: {n}" for e, n in sorted(r["failures"].items(), key=lambda x: -x[1]))
        med = f"{r['median_fraction']:.3f}" if r["median_fraction"] else "–"
        pp = f"{r['p10_p90'][0]:.3f} – {r['p10_p90'][1]:.3f}" if r["p10_p90"] else "–"
        lines.append(f"| {k} | {r['measured']}/{r['lines']} | {med} | {r['spread_log']:.3f} | {pp} | {model} | {fails} |")
    lines += ["", f"By ink extent in the photo (measured, and the fitted model at the band's median; the engine "
              f"measures text lines of at least `text_min_ink_px` = {c0.text_min_ink_px:g} px and shields of at least "
              f"`shield_min_px` = {c0.shield_min_px:g} px, and uses the box below):", "",
              "| part | ink px | n | median ink / nominal | robust 1-σ (log) | model σ |",
              "|---|---|---|---|---|---|"]
    for k, r in res.items():
        for b in r["bands"]:
            lines.append(f"| {k} | {b['ink_px'][0]}–{b['ink_px'][1] or '∞'} | {b['n']} | {b['median_fraction']:.3f} | "
                         f"{b['spread_log']:.3f} | {b.get('model_sigma', float('nan')):.3f} |")
    md = "\n".join(lines) + "\n"
    print(md)
    a.results.mkdir(parents=True, exist_ok=True)
    schema.atomic_write_text(a.results / "ink_fraction.md", md)
    schema.atomic_write_json(a.results / "ink_fraction.json", {"n": a.n, "seed": a.seed, "results": res})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
