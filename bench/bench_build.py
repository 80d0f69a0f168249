"""Bulk-build benchmarks (issue 8 bars), measured in one run on the same images.

1. throughput: end-to-end images/s of the build vs raw onnxruntime detector throughput
   (every ONNX stage and the crop warps, without the corner refinement) on the same images,
   both on ``--workers`` cores with one inference thread each (the raw pass: that many
   threads of this process; the build: its default executor, that many worker processes);
   also the CPU seconds per image of both (every thread and worker process). First one cold
   build (worker processes started, detectors and catalogs loaded inside it), then
   ``--rounds`` rounds of a raw pass followed by a warm build (as the raw pass, with the
   detectors already loaded: one kept pool of worker processes): other jobs on the cores
   change from minute to minute, so each build is compared with the raw passes right before
   and right after it (their mean: a last raw pass closes the rounds), and the median of the
   rounds' bracketed ratios is the figure (the ratio to the raw pass before alone is kept too);
2. memory: peak resident memory of a build over N_small and N_large images (fresh processes;
   the build process and its worker processes together, sampled every 0.2 s);
3. Dask: images/s with one and with two local Dask workers (one inference thread each), on one
   cluster in alternating passes (one worker pinned, then both; see :func:`dask_rounds`).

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
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO)]

from bench.machine import describe  # noqa: E402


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


def build_local(images: Path, out: Path, models: Path, workers: int, batch_size: int = 64,
                executor: str = "processes", pool=None) -> dict:
    """The build driver without Prefect: what the flow runs, batches on ``executor``
    (``pool``: warm :class:`~signscale.build.workers.ProcessWorkers` to reuse)."""
    from flows.build_assets import run_build

    return run_build(str(images), str(out), camera=None, model=str(models), workers=workers,
                     batch_size=batch_size, executor=executor, pool=pool)


def throughput_rounds(imgs: Path, tmp: Path, models: Path, workers: int, rounds: int,
                      executor: str = "processes") -> dict:
    """One cold build (its worker processes started inside it), then ``rounds`` × (raw pass,
    warm build on one kept pool of worker processes); every figure of every round. CPU
    seconds count this process and its (finished) children: the pools' workers."""
    from signscale.build.workers import ProcessWorkers
    from signscale.detect.onnx import load_detectors

    n_img = len(list(imgs.glob("*.jpg")))

    def timed_build(out: Path) -> tuple[float, float, dict]:
        """A build with its own workers (their CPU is counted when they exit)."""
        c0 = _cpu_s() + _children_cpu_s()
        rep = build_local(imgs, out, models, workers, executor=executor)
        return rep["images_per_s"], (_cpu_s() + _children_cpu_s() - c0) / n_img, rep

    stages = load_detectors(models, intra_op_threads=1)
    raw, raw_cpu = raw_detector_throughput(imgs, models, workers, stages)
    cold, cold_cpu, rep = timed_build(tmp / "tp-out-cold")
    out: dict = {"cold": {"raw_img_s": round(raw, 2), "build_img_s": cold, "ratio": round(cold / raw, 3),
                          "raw_cpu_ms": round(1000 * raw_cpu, 1), "build_cpu_ms": round(1000 * cold_cpu, 1),
                          "cpu_ratio": round(raw_cpu / cold_cpu, 3), "stage_seconds": rep["stage_seconds"]},
                 "rounds": []}
    warm = ProcessWorkers(workers, models) if executor == "processes" and workers > 1 else None
    if warm is not None:
        build_local(imgs, tmp / "tp-out-warmup", models, workers, executor=executor, pool=warm)
    for k in range(rounds):
        raw, raw_cpu = raw_detector_throughput(imgs, models, workers, stages)
        parent_cpu = None
        if warm is not None:  # fresh CPU clocks: the kept pool's workers run this build only
            c0 = _cpu_s()
            w0 = _workers_cpu_s(warm)
            e2e = build_local(imgs, tmp / f"tp-out-{k}", models, workers, executor=executor, pool=warm)["images_per_s"]
            parent_cpu = (_cpu_s() - c0) / n_img
            e2e_cpu = parent_cpu + (_workers_cpu_s(warm) - w0) / n_img
        else:
            e2e, e2e_cpu, _ = timed_build(tmp / f"tp-out-{k}")
        out["rounds"].append({"raw_img_s": round(raw, 2), "build_img_s": e2e, "ratio": round(e2e / raw, 3),
                              "raw_cpu_ms": round(1000 * raw_cpu, 1), "build_cpu_ms": round(1000 * e2e_cpu, 1),
                              "cpu_ratio": round(raw_cpu / e2e_cpu, 3), "load_avg_1min": round(os.getloadavg()[0], 1)})
        if parent_cpu is not None:  # the build process itself: planning, commits, compaction
            out["rounds"][-1]["parent_cpu_ms"] = round(1000 * parent_cpu, 1)
    # one more raw pass (with the kept pool still up, like the others): every build then lies
    # between two raw passes, and its bracketed ratio (the build against the mean of the raw
    # pass before and the one after) cancels a drift of the machine's speed over the round
    last_raw = raw_detector_throughput(imgs, models, workers, stages)[0] if rounds else None
    if warm is not None:
        warm.close()
    out["executor"] = executor if workers > 1 else "threads"
    if out["rounds"]:
        import statistics

        after = [r["raw_img_s"] for r in out["rounds"][1:]] + [round(last_raw, 2)]
        for r, raw_after in zip(out["rounds"], after):
            r["raw_after_img_s"] = raw_after
            r["ratio_bracketed"] = round(r["build_img_s"] / ((r["raw_img_s"] + raw_after) / 2), 3)
        out["ratio_median"] = statistics.median(r["ratio"] for r in out["rounds"])
        out["ratio_bracketed_median"] = statistics.median(r["ratio_bracketed"] for r in out["rounds"])
        out["cpu_ratio_median"] = statistics.median(r["cpu_ratio"] for r in out["rounds"])
    return out


def _children_cpu_s() -> float:
    """CPU seconds of this process's finished (waited-for) children, user + system."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _proc_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of a live process, from /proc."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _workers_cpu_s(pool) -> float:
    """CPU seconds of a :class:`ProcessWorkers` pool's live worker processes."""
    return sum(_proc_cpu_s(pid) for pid in pool.pids())


def _tree_rss_mb(pid: int) -> float:
    """Resident memory of a process and all its descendants (MB), from /proc."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            for t in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (t / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total / 1024.0


def peak_rss_mb(images: Path, out: Path, models: Path, workers: int) -> tuple[float, float]:
    code = ("import sys; sys.path[:0]=[%r,%r]; from bench.bench_build import build_local; from pathlib import Path;"
            "r=build_local(Path(%r), Path(%r), Path(%r), %d); print(r['images_per_s'])"
            % (str(REPO / "src"), str(REPO), str(images), str(out), str(models), workers))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak = 0.0
    while p.poll() is None:  # the build and its worker processes together, sampled
        peak = max(peak, _tree_rss_mb(p.pid))
        time.sleep(0.2)
    if p.returncode != 0:
        raise RuntimeError(f"build over {images} failed (status {p.returncode})")
    return peak, time.perf_counter() - t0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dask_rounds(images: Path, models: Path, tmp: Path, rounds: int = 5, n_workers: int = 2) -> dict:
    """images/s of the Dask path (``process_batch`` per batch of 8 as tasks; no Prefect) on one
    worker and on ``n_workers``, measured on one cluster: a scheduler and ``n_workers`` worker
    processes (one thread each) on 127.0.0.1, every worker warmed by a batch of its own (models
    loaded, first calls made). Then ``rounds`` × (a pass pinned to one worker, the workers
    taking turns; a pass on all of them), closed by one more pinned pass: each all-workers
    pass is compared with the mean of the pinned passes right before and after it, which
    cancels a drift of the machine's speed (two separate clusters measured minutes apart
    swung the one-worker figure by 25 %). The idle workers of a pinned pass only heartbeat.
    Also the worker processes' CPU seconds per image of each pass (``_cpu_s`` run on each).
    """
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
            workers = sorted(c.scheduler_info()["workers"])
            run = RunDir(tmp / "dask-out")
            plan = br.plan_build(str(images), run)
            ctx = BuildContext(run=run, models_dir=models, cameras=CameraTable())
            batches = list(plan.batches(8))
            n_img = sum(len(b) for b in batches)
            c.gather([c.submit(br.process_batch, batches[0], ctx, workers=[w], allow_other_workers=False,
                               pure=False) for w in workers])  # warm-up: every worker loads its models

            def workers_cpu_s() -> float:
                return sum(c.run(_cpu_s).values())

            cpu_ms: dict[str, list[float]] = {"one": [], "all": []}

            def timed(on: list[str], kind: str) -> float:
                c0, t0 = workers_cpu_s(), time.perf_counter()
                res = c.gather(c.map(br.process_batch, batches, ctx=ctx, pure=False, workers=on,
                                     allow_other_workers=False))
                dt = time.perf_counter() - t0
                cpu_ms[kind].append(round(1000 * (workers_cpu_s() - c0) / n_img, 1))
                assert sum(len(r.results) for r in res) == n_img
                return n_img / dt

            ones = [timed([workers[0]], "one")]
            alls = []
            for k in range(rounds):
                alls.append(timed(workers, "all"))
                ones.append(timed([workers[(k + 1) % n_workers]], "one"))
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    ratios = [a / ((ones[k] + ones[k + 1]) / 2) for k, a in enumerate(alls)]
    return {"dask_workers": n_workers, "dask_rounds": rounds,
            "dask_1_worker_img_s_all": [round(v, 2) for v in ones],
            "dask_n_workers_img_s_all": [round(v, 2) for v in alls],
            "dask_ratios_bracketed": [round(v, 3) for v in ratios],
            # CPU of every worker process per image of a pass (the idle ones' heartbeats included)
            "dask_1_worker_cpu_ms_all": cpu_ms["one"], "dask_n_workers_cpu_ms_all": cpu_ms["all"],
            "dask_1_worker_img_s": round(statistics.median(ones), 2),
            "dask_2_workers_img_s": round(statistics.median(alls), 2),
            "dask_speedup": round(statistics.median(ratios), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=REPO / "data" / "models")
    ap.add_argument("--samples", type=Path, default=REPO / "data" / "samples" / "images")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--throughput-n", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3, help="raw pass + warm build rounds (median ratio)")
    ap.add_argument("--executor", choices=("processes", "threads"), default="processes")
    ap.add_argument("--memory", type=int, nargs=2, default=None, metavar=("N_SMALL", "N_LARGE"))
    ap.add_argument("--dask-n", type=int, default=0)
    ap.add_argument("--dask-rounds", type=int, default=5, help="one-worker / two-worker pass pairs (median ratio)")
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results" / "build.json")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)  # one thread per core, as in the build's worker processes
    tmp = Path(tempfile.mkdtemp(prefix="bench-build-"))
    res: dict = {"workers": a.workers, "cpu_count": os.cpu_count(), "machine": describe()}
    try:
        imgs = make_images(a.samples, tmp / "tp", a.throughput_n)
        res.update(throughput_n=a.throughput_n, **throughput_rounds(imgs, tmp, a.models, a.workers, a.rounds, a.executor))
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
            res.update(dask_n=a.dask_n, **dask_rounds(d, a.models, tmp, a.dask_rounds))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")
    print("| metric | value |\n|---|---|")
    for k, v in res.items():
        if k not in ("cold", "rounds"):
            print(f"| {k} | {v} |")
    cols = ("raw_img_s", "build_img_s", "raw_after_img_s", "ratio", "ratio_bracketed", "raw_cpu_ms", "build_cpu_ms",
            "cpu_ratio")
    print("\n| build | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols))
    for name, r in [("cold", res.get("cold"))] + [(f"warm {i + 1}", r) for i, r in enumerate(res.get("rounds", []))]:
        if r:
            print(f"| {name} | " + " | ".join(str(r.get(c, "–")) for c in cols) + " |")


if __name__ == "__main__":
    main()
