"""Benchmark of the scene generator: images per second with N workers; optional contact sheet.

Usage::

    python bench/bench_synth.py --n 40 --workers 2                 # speed at 1280×720
    python bench/bench_synth.py --sheet docs/synth_contact_sheet.png  # 16-scene contact sheet

The speed run renders and JPEG-encodes scenes exactly as ``signscale synth`` does (without
writing files) and prints one JSON line: images, workers, wall seconds, images/s, and the
projected minutes for 2,000 scenes (target: < 10 min on 2 cores, i.e. ≥ 3.4 img/s).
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

from signscale.catalogs import load_design_catalog, load_parts_catalog  # noqa: E402
from signscale.synth.batch import SceneFailure, render_many  # noqa: E402
from signscale.synth.params import SceneConfig  # noqa: E402
from signscale.synth.scene import render_scene  # noqa: E402
from signscale.vocab import STRUCTURE_TYPES  # noqa: E402


def bench(n: int, workers: int, seed: int, width: int, height: int) -> dict:
    recs, parts = load_design_catalog(), load_parts_catalog()
    cfg = SceneConfig(width=width, height=height)
    t0 = time.perf_counter()
    ok = fail = 0
    for res in render_many(seed, range(n), recs, parts, cfg, workers=workers):
        if isinstance(res, SceneFailure):
            fail += 1
        else:
            ok += 1
    wall = time.perf_counter() - t0
    ips = ok / wall if wall > 0 else float("nan")
    return {"images": ok, "failures": fail, "workers": workers, "width": width, "height": height,
            "wall_s": round(wall, 2), "images_per_s": round(ips, 3),
            "minutes_for_2000": round(2000 / ips / 60, 2) if ips > 0 else None,
            "note": "includes process-pool start-up (spawn)"}


def contact_sheet(path: Path, seed: int, cols: int = 4, rows: int = 4, tile_w: int = 400) -> dict:
    """16 scenes covering every structure type and both road classes, with board outlines."""
    recs, parts = load_design_catalog(), load_parts_catalog()
    cfg = SceneConfig(width=1280, height=720)
    want = [(st, rc) for st in STRUCTURE_TYPES for rc in ("general", "expressway")]
    chosen, seen = [], set()
    i = 0
    while len(chosen) < cols * rows and i < 400:
        res = render_scene(seed, i, recs, parts, cfg)
        key = (res.truth[0]["structure_type"], res.truth[0]["road_class"])
        need = [k for k in want if k not in seen]
        if key in need or (not need) or (len(chosen) >= len(want) and len(chosen) < cols * rows):
            chosen.append(res)
            seen.add(key)
        i += 1
    tile_h = tile_w * 9 // 16
    sheet = np.full((rows * (tile_h + 22), cols * tile_w, 3), 30, np.uint8)
    for k, res in enumerate(chosen[: cols * rows]):
        img = cv2.imdecode(np.frombuffer(res.jpeg, np.uint8), cv2.IMREAD_COLOR)
        tile = cv2.resize(img, (tile_w, tile_h), interpolation=cv2.INTER_AREA)
        y, x = (k // cols) * (tile_h + 22), (k % cols) * tile_w
        sheet[y:y + tile_h, x:x + tile_w] = tile
        t = res.truth[0]
        label = f"{t['structure_type']} / {t['road_class']} / {t['camera_model']} / {t['distance_m']:.0f} m"
        cv2.putText(sheet, label, (x + 4, y + tile_h + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230), 1,
                    cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return {"sheet": str(path), "scenes": [r.annotation.image for r in chosen[: cols * rows]],
            "covered": sorted(f"{a}/{b}" for a, b in seen)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--sheet", type=Path, help="write a 16-scene contact sheet PNG instead of benchmarking")
    a = ap.parse_args(argv)
    if a.sheet:
        print(json.dumps(contact_sheet(a.sheet, a.seed)))
    else:
        print(json.dumps(bench(a.n, a.workers, a.seed, a.width, a.height)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
