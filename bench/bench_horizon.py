"""Horizon benchmark: the camera pitch from the road's vanishing point against the true pitch.

On rendered scenes (the sizing benchmark's sets, rendered and cached the same way), every photo's
horizon (:func:`signscale.geometry.horizon.estimate_horizon`, given the camera file's intrinsics)
is compared with the camera's true pitch (from the truth's board-to-camera rotation, boards
being plumb): how often a horizon is found, the error's median / 90th percentile, the share of
true pitches inside the estimate's ±1.645 σ (the σ the sizing uses, with the roll's share:
:func:`signscale.size.config.with_horizon`), and the time per photo; per camera mount, next to
the mount's pitch prior (``SizingConfig``) that the engine has without a horizon.

    python bench/bench_horizon.py [--n 200 --seed 6001] [--results bench/results/horizon.json]

``MODEL_SIGMA_DEG`` of :mod:`signscale.geometry.horizon` was chosen on the validation set
(seed 6001) so that about 90 % or more of the true pitches lie within ±1.645 σ.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO / "bench")]

from bench_sizing import camera_file, ensure_dataset, true_pitch_roll  # noqa: E402

from signscale import schema  # noqa: E402
from signscale.build.cameras import read_camera_file  # noqa: E402
from signscale.geometry.horizon import estimate_horizon  # noqa: E402
from signscale.size.config import SizingConfig, pitch_prior, with_horizon  # noqa: E402


def summarise(rows: list[dict]) -> dict:
    found = [r for r in rows if r["pitch_deg"] is not None]
    out = {"photos": len(rows), "found": len(found), "found_share": round(len(found) / max(len(rows), 1), 3)}
    if found:
        e = np.array([r["pitch_deg"] - r["true_pitch_deg"] for r in found])
        z = e / np.array([r["sigma_deg"] for r in found])
        out.update({"error_median_deg": round(float(np.median(e)), 3),
                    "abs_error_median_deg": round(float(np.median(np.abs(e))), 3),
                    "abs_error_p90_deg": round(float(np.quantile(np.abs(e), 0.9)), 3),
                    "abs_error_max_deg": round(float(np.abs(e).max()), 3),
                    "sigma_median_deg": round(float(np.median([r["sigma_deg"] for r in found])), 3),
                    "coverage90": round(float(np.mean(np.abs(z) <= 1.645)), 3)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=6001)
    ap.add_argument("--cache", type=Path, default=Path("/tmp") / "signscale-bench-sizing")
    ap.add_argument("--prefix", default=None, help="cache folder prefix (default: val for seed 6001, else test)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "horizon.json")
    a = ap.parse_args(argv)
    import cv2

    prefix = a.prefix or ("val" if a.seed == 6001 else "test")
    ds = ensure_dataset(a.cache / f"{prefix}-{a.seed}-{a.n}", a.n, a.seed, a.workers)
    cams = read_camera_file(camera_file(ds))
    first: dict[str, dict] = {}
    for tr in schema.read_table(ds.truth, "truth").to_pylist():
        first.setdefault(tr["image"], tr)
    rows, times = [], []
    cfg = SizingConfig()
    for name, tr in sorted(first.items()):
        img = cv2.imread(str(ds.images / name), cv2.IMREAD_COLOR)
        cam = cams.camera_for(name, int(tr["image_width"]), int(tr["image_height"]))
        t0 = time.perf_counter()
        hz = estimate_horizon(img, cam)
        times.append(time.perf_counter() - t0)
        # the σ the sizing gives it: with the roll's share for the mount (size.config.with_horizon)
        sig = with_horizon(pitch_prior(cam, cfg), hz, cam, cfg)[1]["sigma_deg"] if hz else None
        rows.append({"image": name, "mount": cam.mount, "true_pitch_deg": true_pitch_roll(tr)[0],
                     "pitch_deg": hz.pitch_deg if hz else None, "sigma_deg": sig})
    priors = {"vehicle": cfg.vehicle_pitch_sigma_deg, "handheld": cfg.handheld_pitch_sigma_deg}
    doc = {"set": f"seed {a.seed}, {a.n} scenes", "all": summarise(rows),
           "by_mount": {m: {**summarise([r for r in rows if r["mount"] == m]), "prior_sigma_deg": priors.get(m)}
                        for m in sorted({r["mount"] for r in rows})},
           "ms_per_photo_median": round(1000 * float(np.median(times)), 2),
           "argv": " ".join(argv if argv is not None else sys.argv[1:])}
    print(json.dumps(doc, indent=1))
    a.results.parent.mkdir(parents=True, exist_ok=True)
    schema.atomic_write_json(a.results, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
