"""Render the preview images docs/asset_<structure_type>.png (one asset per structure type).

Usage (repo root, after ``npm ci``)::

    python tests/js/render_previews.py [--out docs]

Builds one asset per structure type from a bundled design record (a general-road board for
the roadside and cantilever types, an expressway board for the gantry), writes the GLBs to a
temporary folder and renders them with ``tests/js/three_load.mjs --render`` (three.js
GLTFLoader in headless /usr/bin/chromium, a simple daylight scene).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "src"))

from signscale.assemble import spec_from_design, write_asset  # noqa: E402
from signscale.catalogs import load_design_catalog  # noqa: E402


def pick_records() -> dict[str, object]:
    recs = load_design_catalog()
    want = {
        "roadside": lambda r: r.structure_type == "roadside" and r.column_count == 2 and r.road_class == "general",
        "cantilever_l": lambda r: r.structure_type == "cantilever_l" and r.road_class == "general"
        and r.board_width_mm >= 2500,
        "cantilever_f": lambda r: r.structure_type == "cantilever_f" and r.road_class == "general"
        and r.board_width_mm >= 2500,
        "gantry": lambda r: r.structure_type == "gantry" and r.road_class == "expressway" and r.board_width_mm >= 7000,
    }
    return {k: next(r for r in recs if f(r)) for k, f in want.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for st, rec in pick_records().items():
            p = Path(tmp) / f"asset_{st}.glb"
            write_asset(spec_from_design(rec, sign_id=f"preview-{st}"), p)
            files.append(str(p))
            print(f"{st}: {rec.design_id} board {rec.board_width_m:.2f} x {rec.board_height_m:.2f} m")
        render = Path(tmp) / "png"
        proc = subprocess.run(["node", str(ROOT / "tests" / "js" / "three_load.mjs"), "--render", str(render), *files],
                              capture_output=True, text=True, cwd=ROOT, timeout=300)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            return 1
        a.out.mkdir(parents=True, exist_ok=True)
        for r in json.loads(proc.stdout)["results"]:
            dst = a.out / Path(r["png"]).name
            shutil.copyfile(r["png"], dst)
            print(f"wrote {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
