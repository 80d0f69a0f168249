"""Phantom signs on real street photos: what a full build makes of photos without a guide board.

Usage::

    python bench/bench_street.py [--street ../shared/real-street] [--models data/models]
                                 [--out bench/results/street.json]

Runs the bulk build (``flows.build_assets.run_build``, the shipped models, no camera file) over
the real street photos, none of which holds an overhead guide board, so every sign row is a
false detection. Reports sign rows per photo, how many of them the sizing refused
(``status=failed``: no asset) and why, and the phantom assets that remain (``ok`` /
``fallback`` rows, each with a GLB), per photo and with their images. Scene-stage detections
alone (before sizing) are in ``bench_detect.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--street", default=str(REPO.parent / "shared" / "real-street"))
    ap.add_argument("--models", default=None, help="models folder (default: shipped data/models)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "street.json"))
    a = ap.parse_args(argv)
    sys.path[:0] = [str(REPO / "src"), str(REPO)]
    import pyarrow.parquet as pq

    from flows.build_assets import run_build
    from signscale.schema import atomic_write_json

    with tempfile.TemporaryDirectory() as tmp:
        rep = run_build(a.street, str(Path(tmp) / "out"), model=a.models, workers=a.workers)
        signs = pq.read_table(Path(tmp) / "out" / "signs.parquet",
                              columns=["image", "status", "basis", "asset", "board_width_m", "board_height_m"]).to_pylist()
    photos = rep["images"] - rep["failures_by_stage"].get("load", 0)
    phantom = [s for s in signs if s["status"] != "failed" and s["asset"]]
    res = {
        "photos": photos,
        "sign_rows": len(signs),
        "sign_rows_per_photo": round(len(signs) / photos, 3),
        "refused": dict(Counter(s["basis"] for s in signs if s["status"] == "failed")),
        "phantom_assets": len(phantom),
        "phantom_assets_per_photo": round(len(phantom) / photos, 3),
        "photos_with_a_phantom_asset": len({s["image"] for s in phantom}),
        "phantoms": [{k: s[k] for k in ("image", "status", "basis", "board_width_m", "board_height_m")}
                     for s in phantom],
    }
    atomic_write_json(a.out, res)
    print(json.dumps({k: v for k, v in res.items() if k != "phantoms"}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
