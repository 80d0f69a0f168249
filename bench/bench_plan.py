"""Planning a rerun (issue 8, scheduled builds over a growing image root): how long
``plan_build`` takes to key N inputs that an earlier build of the same run folder already
hashed, with the input stamps (the default: unchanged files are not read) and with
``rehash=True`` (every input read and hashed, as every build did before the stamps).

Two image roots, the bundled samples replicated with distinct bytes (as in ``bench_build.py``):

1. a local folder (the files in the page cache: the cheapest case for reading them);
2. the same files behind an fsspec filesystem that waits ``--latency-ms`` before each file it
   opens and lists a version with each file (``slowfile://``, a local filesystem with an object
   store's first-byte latency and listing; no network), which is what a bucket of images costs
   to read.

Each case: one plan that hashes everything (and records the stamps), then ``--rounds``
alternating plans with stamps and with ``rehash``; the medians. Only planning is timed (the
listing, reading and hashing, the commit records' scan): no image is processed.

    python bench/bench_plan.py --n 10000 --slow-n 2000 --latency-ms 20

Prints a markdown table and writes bench/results/plan.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]

from bench.bench_build import make_images  # noqa: E402
from bench.machine import describe  # noqa: E402


def _slow_filesystem(latency_s: float):
    """Register ``slowfile://``: the local filesystem, ``latency_s`` before each file opened,
    and in its listings a ``generation`` (inode and modification time), which stands for the
    version an object store lists with every object (S3 and Azure ETags, GCS generations)."""
    import fsspec
    from fsspec.implementations.local import LocalFileSystem

    class SlowFileSystem(LocalFileSystem):
        protocol = ("slowfile",)
        root_marker = "/"

        def _open(self, path, mode="rb", **kw):
            time.sleep(latency_s)
            return super()._open(path, mode=mode, **kw)

        def ls(self, path, detail=False, **kw):
            out = super().ls(path, detail=detail, **kw)
            if detail:
                for info in out:
                    if info.get("type") == "file":
                        info["generation"] = f"{info['ino']}.{int(info['mtime'] * 1e9)}"
            return out

        @classmethod
        def _strip_protocol(cls, path):
            path = str(path)
            if path.startswith("slowfile://"):
                path = path[len("slowfile://"):]
            return LocalFileSystem._strip_protocol(path)

    fsspec.register_implementation("slowfile", SlowFileSystem, clobber=True)


def plan_times(images: str, tmp: Path, rounds: int) -> dict:
    from signscale.build import run as br
    from signscale.workspace import RunDir

    run = RunDir(tmp / "plan-out")
    shutil.rmtree(run.root, ignore_errors=True)
    t0 = time.perf_counter()
    first = br.plan_build(images, run)
    out = {"n": len(first.items), "first_s": round(time.perf_counter() - t0, 3), "first_hashed": first.hashed,
           "stamps_s": [], "rehash_s": []}
    for _ in range(rounds):
        for kind, kw in (("stamps", {}), ("rehash", {"rehash": True})):
            t0 = time.perf_counter()
            plan = br.plan_build(images, run, **kw)
            out[f"{kind}_s"].append(round(time.perf_counter() - t0, 4))
            out[f"{kind}_hashed"] = plan.hashed
            assert [it.key for it in plan.items] == [it.key for it in first.items]
    for kind in ("stamps", "rehash"):
        out[f"{kind}_median_s"] = round(statistics.median(out[f"{kind}_s"]), 4)
    out["speedup"] = round(out["rehash_median_s"] / out["stamps_median_s"], 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10000, help="inputs of the local case")
    ap.add_argument("--slow-n", type=int, default=2000, help="inputs of the slowfile:// case (0: skip it)")
    ap.add_argument("--latency-ms", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "plan.json")
    a = ap.parse_args()
    from signscale import hashing
    from signscale.build import run as br

    res: dict = {"machine": describe(), "plan_threads": br.PLAN_THREADS, "racy_seconds": hashing.RACY_S}
    with tempfile.TemporaryDirectory(prefix="signscale-bench-plan-") as d:
        tmp = Path(d)
        imgs = make_images(REPO / "data" / "samples" / "images", tmp / "imgs", max(a.n, a.slow_n))
        time.sleep(hashing.RACY_S + 0.5)  # the copies settle: none is in the racy window
        res["local"] = plan_times(str(imgs), tmp, a.rounds)
        if a.slow_n:
            _slow_filesystem(a.latency_ms / 1000.0)
            slow = tmp / "slow"
            slow.mkdir()
            for p in sorted(imgs.glob("*.jpg"))[:a.slow_n]:
                os.link(p, slow / p.name)  # the same file: its bytes and inode (a new change time)
            time.sleep(hashing.RACY_S + 0.5)
            res["slowfile"] = {**plan_times(f"slowfile://{slow}", tmp, a.rounds), "latency_ms": a.latency_ms}
    rows = [("local folder", res["local"])] + ([("slowfile:// (%g ms per open)" % a.latency_ms, res["slowfile"])]
                                               if a.slow_n else [])
    print("| image root | inputs | first plan (hashes all), s | rerun with stamps, s | rerun with rehash, s | × |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in rows:
        print(f"| {name} | {r['n']} | {r['first_s']} | {r['stamps_median_s']} | {r['rehash_median_s']} | "
              f"{r['speedup']} |")
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
