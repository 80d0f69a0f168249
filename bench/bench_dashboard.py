"""Dashboard build time for N signs (issue 9 bar: 10,000 signs in ≤ 60 s).

Generates the inputs synthetically with :func:`signscale.report.demo.make_demo` — a dataset of
N images (one sign each: ~7 annotated parts, detections with injected disagreements, truth,
invalid items), a build run of N inputs (signs, parts, failures, batch commit records) and a
models folder — then times, in one process:

1. loading the three folders (``signscale.report.inputs``: tables + the content-hash split of
   every image);
2. building the site (``signscale.report.site.build_site``: every plot, thumbnail and page,
   perceptual hashes of all N images, the annotation ↔ detection comparison, the truth join).

Generation is not part of the measured time. The figure the issue asks for is load + build.

    python bench/bench_dashboard.py --n 10000

Prints a markdown table and one JSON line (``--json FILE`` also writes it to FILE).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000, help="signs: images are generated until the run holds at "
                    "least N signs (~3 %% of the inputs fail)")
    ap.add_argument("--size", default="320x240", help="image size WxH of the generated photos")
    ap.add_argument("--batch", type=int, default=100, help="inputs per committed batch of the run")
    ap.add_argument("--workdir", type=Path, help="keep inputs and site here (default: a temporary folder)")
    ap.add_argument("--budget", type=float, default=60.0, help="seconds allowed for load + build")
    ap.add_argument("--json", type=Path, help="also write the result JSON here")
    a = ap.parse_args(argv)
    os.environ.setdefault("MPLCONFIGDIR", tempfile.mkdtemp(prefix="mpl-"))

    from signscale.report import demo, inputs, site

    w, h = (int(v) for v in a.size.lower().split("x"))
    tmp = tempfile.TemporaryDirectory(prefix="bench-dashboard-") if a.workdir is None else None
    root = Path(tmp.name) if tmp else a.workdir
    t0 = time.perf_counter()
    n_images = int(a.n / 0.965) + 20  # the demo run fails ~3 % of its inputs
    dirs = demo.make_demo(root / "inputs", n_images=n_images, seed=0, size=(w, h), batch_size=a.batch)
    gen_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    ds = inputs.load_dataset(dirs["dataset"])
    rn = inputs.load_run(dirs["run"])
    md = inputs.load_models(dirs["models"])
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary = site.build_site(root / "site", [ds], [rn], md)
    build_s = time.perf_counter() - t0
    total = load_s + build_s
    res = {
        "signs": rn.signs.num_rows, "images": n_images, "annotated_parts": ds.annotations.num_rows,
        "detections": ds.detections.num_rows, "image_size": [w, h], "generate_s": round(gen_s, 2),
        "load_s": round(load_s, 2), "build_s": round(build_s, 2), "total_s": round(total, 2),
        "budget_s": a.budget, "within_budget": total <= a.budget, "files_written": summary["files"],
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "cpu_count": os.cpu_count(),
    }
    print(f"| signs | images | parts | load (s) | build (s) | total (s) | budget (s) | files | peak RSS (MB) |\n"
          f"|---|---|---|---|---|---|---|---|---|\n"
          f"| {res['signs']} | {n_images} | {res['annotated_parts']} | {res['load_s']} | {res['build_s']} | "
          f"{res['total_s']} | {a.budget:g} | {res['files_written']} | {res['peak_rss_mb']} |")
    line = json.dumps(res)
    print(line)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(line + "\n")
    if tmp:
        tmp.cleanup()
    return 0 if res["within_budget"] else 1


if __name__ == "__main__":
    sys.exit(main())
