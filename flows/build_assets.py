"""Bulk sizing-to-mesh: ``signscale build`` and ``signscale demo`` as Prefect flows.

The flow only wires :mod:`signscale.build.run`: plan (list + key inputs, resume), process
batches as tasks (on threads that hand the work to local worker processes by default —
:mod:`signscale.build.workers` — or on a Dask cluster with ``dask=ADDRESS``), commit each
finished batch from the flow process (the only writer), compact, report.
"""

from __future__ import annotations

import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema
from signscale.build import run as br
from signscale.build.cameras import read_camera_file
from signscale.build.pipeline import BuildContext, files_digest, settings_digest
from signscale.build.inputs import check_image_root, is_url, list_images, local_path, process_local
from signscale.build.remote import RemoteRun
from signscale.build.workers import ProcessWorkers
from signscale.workspace import RunDir, check_output_folder, models_dir, sample_images_dir


@task(cache_policy=NO_CACHE, retries=0)
def process_batch_task(batch: list[br.PlannedItem], ctx: BuildContext, pool: ProcessWorkers | None = None
                       ) -> br.BatchResult:
    """One batch: on a worker process of ``pool`` (the task's thread waits for it), else here."""
    return pool.run(batch, ctx) if pool is not None else br.process_batch(batch, ctx)


#: ``executor`` values of :func:`run_build` (``dask`` is chosen by passing an address).
EXECUTORS = ("processes", "threads")


def choose_executor(images: str, workers: int, executor: str, dask: str | None) -> str:
    """Where batches run: ``dask`` (an address was given), ``processes`` (local default with
    more than one worker) or ``threads`` (one worker, asked for, or inputs on a filesystem that
    exists only in this process, such as fsspec's ``memory://``)."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if dask:
        return "dask"
    if executor == "threads" or workers <= 1 or process_local(images):
        return "threads"
    return "processes"


def _task_runner(workers: int, dask: str | None):
    if dask:
        from prefect_dask import DaskTaskRunner

        return DaskTaskRunner(address=dask)
    from prefect.task_runners import ThreadPoolTaskRunner

    return ThreadPoolTaskRunner(max_workers=max(1, workers))


def _progress(total: int):
    from tqdm import tqdm

    return tqdm(total=total, unit="img", file=sys.stderr, disable=total == 0 or not sys.stderr.isatty(),
                smoothing=0.1, dynamic_ncols=True)


def balanced_batch_size(n_pending: int, batch_size: int, workers: int) -> int:
    """``batch_size``, or smaller so that each worker gets at least 4 batches of a small run
    (where a batch is the unit of work: threads and Dask; worker processes take chunks).

    Workers take batches as they free up, so the run's end leaves the other workers idle for
    at most one batch: with 2 workers, 100 images in batches of 32 (32, 32, 32, 4) leave one
    worker idle for 28 of the run's 64 image-times (the workers 78 % used); in batches of 13,
    for at most 13.
    """
    return max(1, min(int(batch_size), math.ceil(n_pending / (4 * max(1, int(workers))))))


def run_build(images: str, out: str, camera: str | None = None, model: str | None = None, workers: int = 2,
              force: bool = False, texture: bool = False, batch_size: int = 64, submit=None,
              executor: str = "processes", dask: str | None = None, pool: ProcessWorkers | None = None,
              keep_changed: bool = False, rehash: bool = False) -> dict:
    """The build driver (called inside the flow).

    ``submit(batch, ctx, pool)`` returns a future of the batch's :class:`~signscale.build.run.BatchResult`
    (default: ``pool.submit``, or a pool of ``workers`` threads); ``pool`` is the run's
    :class:`~signscale.build.workers.ProcessWorkers` when :func:`choose_executor` picks processes
    (``None`` otherwise). A ``pool`` passed in is used and left open (a warm pool across runs);
    else one is started for the run and closed at its end.
    """
    t_start = time.perf_counter()
    where = choose_executor(images, workers, executor, dask)
    mdir = Path(model) if model else models_dir()
    # before anything loads the models: a promotion while they load is then redone next time,
    # never recorded as done with the new files
    settings = settings_digest(mdir, texture)
    files = files_digest(mdir)  # the same files' (hashed once per process): checked by every batch
    own_pool = pool is None and where == "processes"
    if own_pool:
        pool = ProcessWorkers(workers, mdir)
    threads = None
    if submit is None and where == "processes":  # no flow task runner: straight to the workers
        def submit(batch, ctx, pool):
            return pool.submit(batch, ctx)
    elif submit is None:  # no flow task runner: at most `workers` batches at once
        where = "threads"  # also when a Dask address was given: without the flow's task runner, no Dask
        threads = ThreadPoolExecutor(max(1, workers), thread_name_prefix="signscale-batch")

        def submit(batch, ctx, _pool):
            return threads.submit(br.process_batch, batch, ctx)
    try:
        report = _run_build(t_start, images, out, camera, mdir, workers, force, texture, batch_size, submit,
                            pool if where == "processes" else None, where, keep_changed=keep_changed,
                            settings=settings, files=files, rehash=rehash)
    finally:
        if own_pool:
            pool.close()
        if threads is not None:
            threads.shutdown(wait=True)
    return report


def _run_build(t_start: float, images: str, out: str, camera: str | None, mdir: Path, workers: int, force: bool,
               texture: bool, batch_size: int, submit, pool: ProcessWorkers | None, where: str, *,
               keep_changed: bool = False, settings: str = "", files: str = "", rehash: bool = False) -> dict:
    check_image_root(images)  # a wrong IMAGES leaves no empty --out behind
    remote = RemoteRun(out) if is_url(out) else None
    run = remote.local if remote else RunDir(check_output_folder(local_path(out)))
    cameras = read_camera_file(camera)  # whole-run input: a bad file stops here, before any write
    # the files' digest travels with every batch: a worker with other files refuses it
    ctx = BuildContext(run=run, models_dir=mdir, cameras=cameras, texture=texture, files=files)
    # whole-run inputs too: missing/unloadable detectors or catalogs stop here (cached per process,
    # loaded afresh when their files changed since the last build of this process)
    ctx.resources(refresh=True)
    with br.BuildLock(run):
        listing = None
        if remote:
            if force:  # listed whole first: a listing that fails leaves the URL's batches as they are
                listing = list(list_images(images))
                br.reset(run)
                remote.clear_batches()
            remote.reconcile(br.TABLES)
            remote.pull()
            remote.clean_uploads()
        # an input processed with other settings is redone (or kept)
        plan = br.plan_build(images, run, force=force and not remote, keep_changed=keep_changed,
                             work=lambda it: br.work_key(it.key, settings, cameras.row_key(it.rel)),
                             rehash=rehash or force, listing=listing)
        del listing
        if remote:
            # batches made to replace those holding inputs no longer listed go up first, then
            # the retired ones (for those inputs, or for changed settings) are removed there
            for bid in plan.replacements:
                doc = br.read_record(run.batches / f"{bid}.done.json")
                if doc is not None:  # not retired in turn
                    remote.push_replacement(bid, br.replaced_batches(doc)[::-1], br.TABLES)
            remote.retire(plan.retired, br.TABLES)
        # worker processes take a batch in chunks, so any batch size keeps them busy to the end;
        # batches that are the unit of work (threads, Dask) are made small enough to balance
        size = batch_size if pool is not None else balanced_batch_size(len(plan.pending), batch_size, workers)
        batches = list(plan.batches(size, tail=2 * max(1, workers)))  # a short last commit (batch_sizes)
        window = max(2, 2 * max(1, workers))
        processed = 0
        stage_seconds: dict[str, float] = {}
        bar = _progress(len(plan.pending))
        in_flight: list = []
        try:
            for batch in batches:
                in_flight.append(submit(batch, ctx.for_items(batch), pool))  # its camera rows only
                if len(in_flight) >= window:
                    processed += _drain(run, in_flight, bar, stage_seconds, first_only=True, remote=remote)
            processed += _drain(run, in_flight, bar, stage_seconds, first_only=False, remote=remote)
        finally:
            bar.close()
        counts, rewritten = br.finish_tables(run, plan)  # kept as they are when nothing changed
        br.prune_assets(run)
        report = br.build_report(run, plan, counts, time.perf_counter() - t_start, processed, stage_seconds)
        report["executor"] = where  # processes | threads | dask (see choose_executor)
        report["tables_rewritten"] = rewritten
        if pool is not None:
            report["worker_processes"], report["worker_restarts"] = pool.n, pool.restarts
        report["camera_rows_unmatched"] = cameras.unmatched({it.rel for it in plan.items})
        schema.atomic_write_json(run.report, report)
        if remote:
            remote.push_outputs([p.name for p in run.outputs()])
            remote.prune_assets(br.referenced_assets(run))
    return report


def _drain(run: RunDir, in_flight: list, bar, stage_seconds: dict, first_only: bool, remote=None) -> int:
    n = 0
    while in_flight:
        fut = in_flight.pop(0)
        res: br.BatchResult = fut.result()
        br.commit_batch(run, res)
        if remote:
            remote.push_batch(res.batch_id, [a for r in res.results for a in r.assets], br.TABLES)
        for r in res.results:
            for k, v in r.seconds.items():
                stage_seconds[k] = stage_seconds.get(k, 0.0) + v
        n += len(res.results)
        bar.update(len(res.results))
        if first_only:
            break
    return n


def _report_markdown(report: dict, out: str) -> str:
    lines = [f"# signscale build → `{out}`", "", "| metric | value |", "|---|---|"]
    for k in ("images", "processed", "skipped", "signs", "parts", "failures", "seconds", "images_per_s"):
        lines.append(f"| {k} | {report.get(k)} |")
    if report.get("failures_by_stage"):
        lines += ["", "| failed stage | count |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in sorted(report["failures_by_stage"].items())]
    return "\n".join(lines)


@flow(name="build-assets", log_prints=True)
def build_flow(images: str, out: str, camera: str | None = None, model: str | None = None, workers: int = 2,
               dask: str | None = None, force: bool = False, texture: bool = False, batch_size: int = 64,
               executor: str = "processes", keep_changed: bool = False, rehash: bool = False) -> dict:
    """Bulk sizing-to-mesh over an image folder (local path or fsspec URL).

    An input already done with the same settings (detector files, catalogs, calibration,
    texture, its camera row) is skipped; one done with other settings is redone, unless
    ``keep_changed`` keeps its earlier results (``report.json``: ``changed_settings``,
    ``changed_settings_kept``). An input whose stamp (size, times and inode, or an object's
    version) is what it was when an earlier build of ``out`` hashed it is not read again to be
    keyed; ``rehash`` reads every input (``report.json``: ``inputs_hashed``, ``inputs_stamp_reused``).
    The top-level tables are kept when nothing they are made of changed (``tables_rewritten``).

    Batches are Prefect tasks on threads (or on the Dask cluster at ``dask``); with the
    ``processes`` executor each task's thread hands its batch to one of ``workers`` local
    worker processes (:mod:`signscale.build.workers`)."""
    def submit(batch, ctx, pool):
        return process_batch_task.submit(batch, ctx, pool)

    report = run_build(images, out, camera=camera, model=model, workers=workers, force=force,
                       texture=texture, batch_size=batch_size, submit=submit, executor=executor, dask=dask,
                       keep_changed=keep_changed, rehash=rehash)
    create_markdown_artifact(markdown=_report_markdown(report, out), key="build-report",
                             description="signscale build report")
    return report


def build(images: str, out: str, *, dask: str | None = None, workers: int = 2, **kw) -> dict:
    """Run :func:`build_flow` with the task runner chosen by ``dask`` / ``workers``."""
    f = build_flow.with_options(task_runner=_task_runner(workers, dask))
    return f(images=images, out=out, dask=dask, workers=workers, **kw)


@flow(name="demo")
def demo_flow(out: str = "demo-out") -> dict:
    """The main job on the bundled defaults: sample images + shipped models + catalogs."""
    samples = sample_images_dir()
    cam = samples / "cameras.csv"
    report = build_flow.with_options(task_runner=_task_runner(2, None))(
        images=str(samples / "images"), out=out, camera=str(cam) if cam.exists() else None)
    print_summary(out, samples)
    return report


def report_line(report: dict, out: str) -> str:
    """The one line ``signscale build`` prints at its end: what was listed, processed and
    found, the failures by stage, where the report is."""
    by_stage = ", ".join(f"{stage} {n}" for stage, n in sorted((report.get("failures_by_stage") or {}).items()))
    fails = f"{report['failures']} failure(s)" + (f" ({by_stage})" if by_stage else "")
    no_sign = (report.get("images_by_outcome") or {}).get("no_sign", 0)
    rate = f"{report['images_per_s']} img/s; " if report.get("images_per_s") is not None else ""
    unmatched = report.get("camera_rows_unmatched") or []
    cams = f"{len(unmatched)} camera row(s) naming no image ({', '.join(unmatched[:3])}" + \
        (", ..." if len(unmatched) > 3 else "") + "); " if unmatched else ""
    return (f"{report['images']} image(s): {report['processed']} processed, {report['skipped']} already done; "
            f"{report['signs']} sign(s), {no_sign} image(s) without a sign, {fails}; {cams}{rate}"
            f"report: {out.rstrip('/')}/report.json")


def print_summary(out: str, samples: Path | None = None) -> None:
    """Print the signs table (and the error against truth where the samples carry it)."""
    import numpy as np
    import pandas as pd

    run = RunDir(Path(out))
    signs = schema.read_table(run.signs, "signs").to_pandas()
    cols = ["image", "sign_id", "status", "road_class", "structure_type", "board_width_m", "board_height_m",
            "distance_m", "clearance_m", "basis"]
    truth_path = samples / "truth.parquet" if samples else None
    if truth_path is not None and truth_path.exists() and len(signs):
        truth = schema.read_table(truth_path, "truth").to_pandas()
        true_w, true_h = [], []
        for _, s in signs.iterrows():
            cand = truth[truth["image"].map(lambda p: Path(p).name) == Path(s["image"]).name]
            quad = s["board_quad"]
            if quad is None or np.size(quad) != 8 or cand.empty:
                true_w.append(np.nan)
                true_h.append(np.nan)
                continue
            c = np.asarray(quad, float).reshape(4, 2).mean(0)
            d = [np.linalg.norm(np.asarray(q, float).reshape(4, 2).mean(0) - c) for q in cand["board_quad"]]
            t = cand.iloc[int(np.argmin(d))]
            true_w.append(t["board_width_m"])
            true_h.append(t["board_height_m"])
        signs["true_w_m"], signs["true_h_m"] = true_w, true_h
        signs["w_err_%"] = (signs["board_width_m"] / signs["true_w_m"] - 1) * 100
        signs["h_err_%"] = (signs["board_height_m"] / signs["true_h_m"] - 1) * 100
        cols += ["true_w_m", "true_h_m", "w_err_%", "h_err_%"]
    with pd.option_context("display.width", 250, "display.max_columns", 30, "display.precision", 3):
        print(signs[[c for c in cols if c in signs.columns]].to_string(index=False) if len(signs) else "no signs")
    print(f"\nassets: {run.assets}/  tables: {run.signs}, {run.parts}, {run.failures}, {run.images}  report: {run.report}")
