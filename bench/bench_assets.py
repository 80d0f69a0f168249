"""Benchmark: time to build one sign asset (spec → trimesh.Scene) and to export it as GLB.

Usage::

    python bench/bench_assets.py [--repeat 200] [--texture] [--json OUT.json]

For one design record of each structure type (bundled design catalog) it times, per asset,
``spec_from_estimate`` + ``build_asset`` ("build", the figure the ≤ 20 ms target is about)
and ``export_glb`` ("export"), after one warm-up call (imports, caches). It prints the median
and 90th percentile in milliseconds and exits 1 when a median build exceeds 20 ms.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT))

from signscale.assemble import build_asset, export_glb, spec_from_estimate  # noqa: E402
from signscale.catalogs import load_design_catalog  # noqa: E402
from signscale.size.model import Interval, PartEstimate, SignEstimate  # noqa: E402

TARGET_MS = 20.0


def _estimate(rec) -> SignEstimate:
    w, h = rec.board_width_m * 1.04, rec.board_height_m * 0.97
    iw, ih = Interval(w, w * 0.95, w * 1.05), Interval(h, h * 0.95, h * 1.05)
    return SignEstimate(sign_id=f"bench-{rec.design_id}", status="ok", basis="parts:arrow+route_shield",
                        board_width=iw, board_height=ih, road_class=rec.road_class, structure_type=rec.structure_type,
                        design=rec, parts=[PartEstimate("board-0", "board", "detected", 0.9, None,
                                                        {"width": iw, "height": ih})])


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--texture", action="store_true", help="with a 512x512 board texture")
    ap.add_argument("--json", type=Path, help="also write the results here")
    a = ap.parse_args(argv)
    records = {}
    for r in load_design_catalog():
        records.setdefault(r.structure_type, r)
    tex = np.full((512, 512, 3), 128, np.uint8) if a.texture else None
    rows = []
    ok = True
    for st, rec in records.items():
        est = _estimate(rec)
        export_glb(build_asset(spec_from_estimate(est), texture=tex))  # warm-up
        build, export = [], []
        nbytes = 0
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            scene = build_asset(spec_from_estimate(est), texture=tex)
            t1 = time.perf_counter()
            nbytes = len(export_glb(scene))
            t2 = time.perf_counter()
            build.append((t1 - t0) * 1e3)
            export.append((t2 - t1) * 1e3)
        row = {"structure_type": st, "design_id": rec.design_id, "nodes": len(scene.graph.nodes) - 1,
               "build_ms_median": round(statistics.median(build), 3), "build_ms_p90": round(_pct(build, 90), 3),
               "export_ms_median": round(statistics.median(export), 3), "export_ms_p90": round(_pct(export, 90), 3),
               "glb_bytes": nbytes, "textured": tex is not None, "repeat": a.repeat}
        ok &= row["build_ms_median"] <= TARGET_MS
        rows.append(row)
    print(f"{'structure':14} {'nodes':>5} {'build ms (med/p90)':>20} {'export ms (med/p90)':>20} {'GLB bytes':>10}")
    for r in rows:
        print(f"{r['structure_type']:14} {r['nodes']:5d} {r['build_ms_median']:9.2f} / {r['build_ms_p90']:7.2f}"
              f" {r['export_ms_median']:9.2f} / {r['export_ms_p90']:7.2f} {r['glb_bytes']:10d}")
    print(f"target: build <= {TARGET_MS:g} ms per asset: {'met' if ok else 'NOT met'}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
