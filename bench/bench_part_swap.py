"""Which detected part kind limits the sizing: size each detected sign again with one part kind
swapped for its annotation.

For every detected sign of a rendered set that matches a truth board (as ``bench_sizing.py
--detector`` pairs them), the annotated observation of the same sign supplies the swapped
parts: the board quad (the detected references and supports kept, board-frame parts moved to
the image through the detected quad first), the references (arrows, shields, text lines), the
supports (columns, arms), or the quad and one of them. Each variant is sized by the engine as
the bulk build sizes a detected board (the annotated quad too is treated as detected), with the
shipped calibration.

    python bench/bench_part_swap.py [--n 200 --seed 6001] [--detector data/models]

Defaults: the validation scenes the sizing is calibrated on (seed 6001, 200 scenes; the cache
of ``bench_sizing.py``). Prints a markdown table and writes
bench/results/detected/part_swap.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO), str(REPO / "bench")]

import bench_sizing as B  # noqa: E402
from signscale.build.pipeline import requad  # noqa: E402
from signscale.catalogs import load_design_catalog, load_parts_catalog  # noqa: E402
from signscale.size import SizingConfig  # noqa: E402

SUPPORTS = ("column", "arm")


def variants(det_items, oracle_items) -> dict[str, list]:
    """The sizing inputs of every variant: ``name -> [(observation, truth row, photo)]``."""
    ora = {tr["sign_id"]: s for s, tr, _ in oracle_items}
    out: dict[str, list] = {}
    for s, tr, img in det_items:
        a = ora.get(tr["sign_id"])
        if a is None:
            continue
        d = requad(s, s.board.quad) if any(p.frame == "board" for p in s.parts) else s
        dref = [p for p in d.parts if p.part in B.REF_KINDS]
        dsup = [p for p in d.parts if p.part in SUPPORTS]
        aref = [p for p in a.parts if p.part in B.REF_KINDS]
        asup = [p for p in a.parts if p.part in SUPPORTS]
        aboard = replace(a.board, source=d.board.source)  # the annotated quad, sized as a detected one
        for name, obs in (("detected", s),
                          ("annotated supports", replace(d, parts=dref + asup)),
                          ("annotated references", replace(d, parts=aref + dsup)),
                          ("annotated quad", replace(d, board=aboard, parts=dref + dsup)),
                          ("annotated quad + references", replace(d, board=aboard, parts=aref + dsup)),
                          ("annotated quad + supports", replace(d, board=aboard, parts=dref + asup))):
            out.setdefault(name, []).append((obs, tr, img))
    return out


def summary(rows: list[dict]) -> dict:
    sized = [r for r in rows if r.get("w") is not None]
    ew = np.array([abs(r["w"] / r["tw"] - 1) for r in sized])
    eh = np.array([abs(r["h"] / r["th"] - 1) for r in sized])
    return {"signs": len(rows), "sized": len(sized),
            "within_8pct_w": int(np.sum(ew <= 0.08)), "within_8pct_h": int(np.sum(eh <= 0.08)),
            "p90_w": round(float(np.quantile(ew, 0.9)), 4), "p90_h": round(float(np.quantile(eh, 0.9)), 4),
            "size_class_right": round(float(np.mean([r["class_ok"] for r in sized])), 4)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=6001)
    ap.add_argument("--detector", type=Path, default=REPO / "data" / "models")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "signscale-bench-sizing")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "detected" / "part_swap.json")
    a = ap.parse_args(argv)
    prefix = "val" if a.seed == 6001 else "test"
    ds = B.ensure_dataset(a.cache / f"{prefix}-{a.seed}-{a.n}", a.n, a.seed, a.workers)
    pc, dc, cfg = load_parts_catalog(), load_design_catalog(), SizingConfig.default()
    res = {name: summary(B.run_ours(items, pc, dc, cfg)[0])
           for name, items in variants(B.load_set(ds, detector=a.detector), B.load_set(ds)).items()}
    doc = {"set": f"seed {a.seed}, {a.n} scenes", "detector": str(a.detector), "variants": res}
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"| parts (seed {a.seed}) | sized | widths / heights within 8 % | p90 W / H | size class right |\n|---|---|---|---|---|")
    for name, r in res.items():
        print(f"| {name} | {r['sized']} / {r['signs']} | {100 * r['within_8pct_w'] / r['sized']:.1f} / "
              f"{100 * r['within_8pct_h'] / r['sized']:.1f} % | {100 * r['p90_w']:.1f} / {100 * r['p90_h']:.1f} % | "
              f"{100 * r['size_class_right']:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
