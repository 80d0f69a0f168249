"""A scheduled build that finds nothing new (issue 8): the whole build driver's time on a run
folder of N inputs that are all committed, with the current code (inputs keyed from their
stamps, the tables kept: ``finish_tables``) and the way every build did it before session 23
(``rehash=True`` and the compaction record removed: every input read and hashed, the four
tables and the signals file compacted again).

The run folder is made by the real build driver (``flows.build_assets.run_build``: planning,
batch commits, compaction, report) over the bundled samples replicated with distinct bytes,
with each image's results copied from the real results of its sample (sign ids and asset
names made its own) instead of running the detectors on it: what a rerun costs does not
depend on how the rows were made, and a 10,000-image folder is made in seconds.

    python bench/bench_rerun.py --n 10000 --rounds 3

Prints a markdown table and writes bench/results/rerun.json.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
from concurrent.futures import Future
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]

from bench.bench_build import make_images  # noqa: E402
from bench.machine import describe  # noqa: E402


def sample_results(models: Path, tmp: Path) -> dict[bytes, object]:
    """The real :class:`ImageResult` of each bundled sample, by the sample's bytes."""
    from signscale.build import run as br
    from signscale.build.cameras import CameraTable
    from signscale.build.pipeline import BuildContext
    from signscale.workspace import RunDir

    samples = REPO / "data" / "samples" / "images"
    run = RunDir(tmp / "samples-out")
    plan = br.plan_build(str(samples), run)
    ctx = BuildContext(run=run, models_dir=models, cameras=CameraTable())
    results = br.process_batch(plan.items, ctx).results
    return {(samples / it.rel).read_bytes(): r for it, r in zip(plan.items, results)}


def copied_batch(batch, results: dict[bytes, object], sample_bytes: list[bytes]):
    """A batch's results copied from its images' samples (the copies are a sample's bytes plus a
    counter after the JPEG end marker), with the image's own key, sign ids and asset names."""
    from signscale.build.run import batch_result

    out = []
    for it in batch:
        data = Path(it.url).read_bytes()
        src = results[next(b for b in sample_bytes if data.startswith(b))]
        old, new = src.key[:16], it.key[:16]
        r = copy.copy(src)
        r.key, r.image, r.sha256 = it.key, it.rel, it.sha256
        r.signs = [{**d, "image": it.rel, "sign_id": d["sign_id"].replace(old, new),
                    "asset": d["asset"].replace(old, new) if d.get("asset") else None} for d in src.signs]
        r.parts = [{**d, "sign_id": d["sign_id"].replace(old, new)} for d in src.parts]
        r.signals = [{**d, "sign_id": d["sign_id"].replace(old, new)} for d in src.signals]
        r.failures = [{**d, "image": it.rel, "input_sha256": it.sha256} for d in src.failures]
        r.assets = {k.replace(old, new): v for k, v in src.assets.items()}
        out.append(r)
    return batch_result(batch, out, 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "rerun.json")
    a = ap.parse_args()
    from flows.build_assets import run_build
    from signscale import hashing
    from signscale.workspace import RunDir

    models = REPO / "data" / "models"
    res: dict = {"machine": describe(), "n": a.n, "current": [], "before": []}
    with tempfile.TemporaryDirectory(prefix="signscale-bench-rerun-") as d:
        tmp = Path(d)
        results = sample_results(models, tmp)
        sample_bytes = sorted(results, key=len, reverse=True)  # a longer sample first: no prefix mix-up
        imgs = make_images(REPO / "data" / "samples" / "images", tmp / "imgs", a.n)
        time.sleep(hashing.RACY_S + 0.5)  # the copies settle: none is in the racy window

        def submit(batch, ctx, pool):
            fut: Future = Future()
            fut.set_result(copied_batch(batch, results, sample_bytes))
            return fut

        out = tmp / "out"
        t0 = time.perf_counter()
        first = run_build(str(imgs), str(out), model=str(models), workers=1, submit=submit)
        res["first_build_s"] = round(time.perf_counter() - t0, 2)
        res["signs"], res["parts"] = first["signs"], first["parts"]
        run = RunDir(out)
        for _ in range(a.rounds):
            for kind in ("current", "before"):
                if kind == "before":
                    run.compacted.unlink(missing_ok=True)
                t0 = time.perf_counter()
                rep = run_build(str(imgs), str(out), model=str(models), workers=1, submit=submit,
                                rehash=kind == "before")
                res[kind].append(round(time.perf_counter() - t0, 3))
                assert rep["processed"] == 0 and rep["signs"] == first["signs"]
                res[f"{kind}_report"] = {k: rep[k] for k in ("inputs_hashed", "inputs_stamp_reused",
                                                              "tables_rewritten")}
    for kind in ("current", "before"):
        res[f"{kind}_median_s"] = statistics.median(res[kind])
    res["speedup"] = round(res["before_median_s"] / res["current_median_s"], 1)
    print("| rerun with nothing new | inputs | signs | s (median) | runs |")
    print("|---|---:|---:|---:|---|")
    print(f"| current: stamps, tables kept | {a.n} | {res['signs']} | {res['current_median_s']} | {res['current']} |")
    print(f"| before: every input read, tables compacted | {a.n} | {res['signs']} | {res['before_median_s']} | "
          f"{res['before']} |")
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
