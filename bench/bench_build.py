"""Bulk-build benchmarks (issue 8 bars), measured in one run on the same images.

1. throughput: end-to-end images/s of the build vs raw onnxruntime detector throughput
   (every ONNX stage and the crop warps, without the corner refinement) on the same images,
   same thread count; also the CPU seconds per image of both (all threads of this process).
   First one cold build (detectors, catalogs and modules loaded inside it), then
   ``--rounds`` rounds of a raw pass followed by a warm build (as the raw pass, with the
   detectors and modules already loaded): other jobs on the cores change from minute to
   minute, so each build is compared with the raw pass right before it, and the median of
   the rounds' ratios is the figure;
2. memory: peak RSS of a build over N_small and N_large images (fresh processes);
3. Dask: images/s with one and with two local Dask workers (one inference thread each).

Images: the bundled samples, replicated with distinct bytes (a counter appended after the JPEG
end marker, which decoders ignore) so every copy is a separate input.

    python bench/bench_build.py --throughput-n 200 --memory 1000 10000 --dask-n 200

Prints a markdown table and writes bench/results/build.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]


def make_images(src: Path, dst: Path, n: int) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    samples = sorted(src.glob("*.jpg"))
    for i in range(n):
        p = samples[i % len(samples)]
        (dst / f"img{i:06d}.jpg").write_bytes(p.read_bytes() + f"signscale-bench-{i}".encode())
    return dst


def _cpu_s() -> float:
    """CPU seconds of this process so far (all threads, user + system)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def raw_detector_throughput(images: Path, models: Path, workers: int, stages=None) -> tuple[float, float]:
    """(images/s, CPU seconds per image) of every ONNX stage on pre-decoded images."""
    import cv2

    from signscale.detect.onnx import TwoStageConfig, load_detectors

    stages = stages or load_detectors(models, intra_op_threads=1)
    files = sorted(images.glob("*.jpg"))
    imgs = [cv2.imread(str(p)) for p in files]  # decoding outside the timed loop: raw inference only
    raw = TwoStageConfig(refine_corners=False)  # both ONNX stages (+ crop warps), no corner refinement

    def one(img):
        return stages.detect(img, raw)

    with ThreadPoolExecutor(workers) as ex:
        list(ex.map(one, imgs[:4]))  # warm-up
        t0, c0 = time.perf_counter(), _cpu_s()
        list(ex.map(one, imgs))
        return len(imgs) / (time.perf_counter() - t0), (_cpu_s() - c0) / len(imgs)


def build_local(images: Path, out: Path, models: Path, workers: int, batch_size: int = 32) -> dict:
    """The build driver with a plain thread pool (no Prefect): what the flow runs per batch."""
    from flows.build_assets import run_build

    with ThreadPoolExecutor(workers) as ex:
        return run_build(str(images), str(out), camera=None, model=str(models), workers=workers,
                         batch_size=batch_size, submit=lambda b, ctx: ex.submit(_process, b, ctx))


def _process(batch, ctx):
    from signscale.build.run import process_batch

    return process_batch(batch, ctx)


def throughput_rounds(imgs: Path, tmp: Path, models: Path, workers: int, rounds: int) -> dict:
    """One cold build, then ``rounds`` × (raw pass, warm build); every figure of every round."""
    from signscale.detect.onnx import load_detectors

    def timed_build(out: Path) -> tuple[float, float, dict]:
        c0 = _cpu_s()
        rep = build_local(imgs, out, models, workers)
        return rep["images_per_s"], (_cpu_s() - c0) / len(list(imgs.glob("*.jpg"))), rep

    stages = load_detectors(models, intra_op_threads=1)
    raw, raw_cpu = raw_detector_throughput(imgs, models, workers, stages)
    cold, cold_cpu, rep = timed_build(tmp / "tp-out-cold")
    out: dict = {"cold": {"raw_img_s": round(raw, 2), "build_img_s": cold, "ratio": round(cold / raw, 3),
                          "raw_cpu_ms": round(1000 * raw_cpu, 1), "build_cpu_ms": round(1000 * cold_cpu, 1),
                          "cpu_ratio": round(raw_cpu / cold_cpu, 3), "stage_seconds": rep["stage_seconds"]},
                 "rounds": []}
    for k in range(rounds):
        raw, raw_cpu = raw_detector_throughput(imgs, models, workers, stages)
        e2e, e2e_cpu, _ = timed_build(tmp / f"tp-out-{k}")
        out["rounds"].append({"raw_img_s": round(raw, 2), "build_img_s": e2e, "ratio": round(e2e / raw, 3),
                              "raw_cpu_ms": round(1000 * raw_cpu, 1), "build_cpu_ms": round(1000 * e2e_cpu, 1),
                              "cpu_ratio": round(raw_cpu / e2e_cpu, 3), "load_avg_1min": round(os.getloadavg()[0], 1)})
    if out["rounds"]:
        import statistics

        out["ratio_median"] = statistics.median(r["ratio"] for r in out["rounds"])
        out["cpu_ratio_median"] = statistics.median(r["cpu_ratio"] for r in out["rounds"])
    return out


def peak_rss_mb(images: Path, out: Path, models: Path, workers: int) -> tuple[float, float]:
    code = ("import sys; sys.path[:0]=[%r,%r]; from bench.bench_build import build_local; from pathlib import Path;"
            "r=build_local(Path(%r), Path(%r), Path(%r), %d); print(r['images_per_s'])"
            % (str(REPO / "src"), str(REPO), str(images), str(out), str(models), workers))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    _, status, ru = os.wait4(p.pid, 0)
    if status != 0:
        raise RuntimeError(f"build over {images} failed (status {status})")
    return ru.ru_maxrss / 1024.0, time.perf_counter() - t0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dask_throughput(images: Path, models: Path, n_workers: int, tmp: Path) -> float:
    """images/s of the Dask path (tasks on workers; no Prefect): ``process_batch`` per batch."""
    from distributed import Client

    from signscale.build import run as br
    from signscale.build.cameras import CameraTable
    from signscale.build.pipeline import BuildContext
    from signscale.workspace import RunDir

    port = _free_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "src"), str(REPO)]),
               OMP_NUM_THREADS="1", DASK_TEMPORARY_DIRECTORY=str(tmp / "dask"))
    bindir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", "127.0.0.1:0"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    addr = f"tcp://127.0.0.1:{port}"
    try:
        for _ in range(n_workers):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", addr, "--nthreads", "1", "--no-dashboard",
                                           "--host", "127.0.0.1"], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(addr, timeout=60) as c:
            c.wait_for_workers(n_workers, timeout=120)
            run = RunDir(tmp / f"dask-out-{n_workers}")
            plan = br.plan_build(str(images), run)
            ctx = BuildContext(run=run, models_dir=models, cameras=CameraTable())
            batches = list(plan.batches(8))
            c.gather(c.map(br.process_batch, batches[:n_workers], ctx=ctx, pure=False))  # warm-up: model load
            t0 = time.perf_counter()
            results = c.gather(c.map(br.process_batch, batches, ctx=ctx, pure=False))
            dt = time.perf_counter() - t0
            return sum(len(r.results) for r in results) / dt
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=REPO / "data" / "models")
    ap.add_argument("--samples", type=Path, default=REPO / "data" / "samples" / "images")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--throughput-n", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3, help="raw pass + warm build rounds (median ratio)")
    ap.add_argument("--memory", type=int, nargs=2, default=None, metavar=("N_SMALL", "N_LARGE"))
    ap.add_argument("--dask-n", type=int, default=0)
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "build.json")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tmp = Path(tempfile.mkdtemp(prefix="bench-build-"))
    res: dict = {"workers": a.workers, "cpu_count": os.cpu_count()}
    try:
        imgs = make_images(a.samples, tmp / "tp", a.throughput_n)
        res.update(throughput_n=a.throughput_n, **throughput_rounds(imgs, tmp, a.models, a.workers, a.rounds))
        if a.memory:
            for n in a.memory:
                d = make_images(a.samples, tmp / f"mem{n}", n)
                rss, wall = peak_rss_mb(d, tmp / f"mem{n}-out", a.models, a.workers)
                res[f"peak_rss_mb_{n}"] = round(rss, 1)
                res[f"wall_s_{n}"] = round(wall, 1)
                shutil.rmtree(d)
            res["rss_ratio"] = round(res[f"peak_rss_mb_{a.memory[1]}"] / res[f"peak_rss_mb_{a.memory[0]}"], 3)
        if a.dask_n:
            d = make_images(a.samples, tmp / "dask-imgs", a.dask_n)
            one = dask_throughput(d, a.models, 1, tmp)
            two = dask_throughput(d, a.models, 2, tmp)
            res.update(dask_n=a.dask_n, dask_1_worker_img_s=round(one, 2), dask_2_workers_img_s=round(two, 2),
                       dask_speedup=round(two / one, 3))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")
    print("| metric | value |\n|---|---|")
    for k, v in res.items():
        if k not in ("cold", "rounds"):
            print(f"| {k} | {v} |")
    cols = ("raw_img_s", "build_img_s", "ratio", "raw_cpu_ms", "build_cpu_ms", "cpu_ratio")
    print("\n| build | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols))
    for name, r in [("cold", res.get("cold"))] + [(f"warm {i + 1}", r) for i, r in enumerate(res.get("rounds", []))]:
        if r:
            print(f"| {name} | " + " | ".join(str(r[c]) for c in cols) + " |")


if __name__ == "__main__":
    main()
