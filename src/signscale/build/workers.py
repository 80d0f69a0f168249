"""Local worker processes for the bulk build: one process per core, each with its own detectors.

Why processes and not threads: the ONNX inference releases the GIL, but everything around it
(corner refinement, sizing, meshing: numpy calls on small arrays, ~20 ms per image) holds it,
so two threads on two cores serialise a third of the work. Measured on the 2-core machine
(``bench/bench_build.py``): threads reach 0.54–0.70× the raw detector's images/s, worker
processes 0.70–0.73× on the same images, before any other change.

:class:`ProcessWorkers` is a ``concurrent.futures.ProcessPoolExecutor`` with

* the ``spawn`` start method (the parent holds onnxruntime threads, which a ``fork`` would
  copy in an undefined state);
* an initializer that loads the detectors and catalogs once per process (so the first batch
  of a worker is not slower than the others);
* chunks: a batch (the unit of commit) is handed to the workers in chunks of a few images
  (single images for a small batch, such as the last ones of a run: ``run.batch_sizes``), so
  both workers stay busy until the run's last images, whatever the batch size;
* crash isolation: a worker that dies (a native crash, the kernel's OOM killer) breaks the
  pool and every chunk in it. The pool is restarted; the broken chunks' images are re-run one
  at a time in a private single-worker pool, and an image that kills that worker twice (each
  time in a fresh process) becomes a ``worker`` failure row — the rest of the batch and the
  run go on.

Only the parent writes the run's files (:func:`signscale.build.run.commit_batch`), so a worker
that dies, or outlives a killed parent for the rest of its batch, never leaves a partial file.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable

from .pipeline import ImageResult, fail_result, load_resources, pin_process_threads
from .run import BatchResult, PlannedItem, batch_result, process_batch

#: ``(batch, ctx) -> BatchResult``: what a worker runs (a module-level function: it is pickled).
BatchFn = Callable[..., BatchResult]


def _init_worker(models_dir: str, intra_op_threads: int) -> None:
    # one process per core: OpenCV's own thread pool would only oversubscribe the cores
    pin_process_threads(intra_op_threads)
    _exit_with_parent()
    load_resources(Path(models_dir))


def _exit_with_parent() -> None:
    """End this worker as soon as the build process is gone (killed, even by SIGKILL).

    A pool worker waits for work on a pipe whose write end it also holds, so it would never
    see the parent's death and would stay behind forever; a daemon thread waits on the
    parent's sentinel instead and ends the process (mid-batch too: only the parent writes)."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(3)

    threading.Thread(target=watch, name="signscale-parent-watch", daemon=True).start()


class ProcessWorkers:
    """``n`` spawned worker processes that run batches of the build (see the module docstring).

    Args:
        n: number of worker processes (≥ 1).
        models_dir: detectors folder, loaded by each process when it starts.
        fn: the batch function (default :func:`signscale.build.run.process_batch`).
        chunk: images per task handed to a worker: a batch is split into chunks that any free
            worker takes, so workers stay busy to the end of a run (a batch is the unit of
            commit, not of work).
    """

    def __init__(self, n: int, models_dir: str | os.PathLike, fn: BatchFn = process_batch, chunk: int = 4):
        if int(n) < 1:
            raise ValueError(f"worker processes must be ≥ 1, got {n}")
        self.n = int(n)
        self.models_dir = str(models_dir)
        self.fn = fn
        self.chunk = max(1, int(chunk))
        self.restarts = 0  # of the main pool
        self.isolated_pools = 0  # single-worker pools started to find images that kill workers
        self._lock = threading.Lock()
        self._isolation = threading.Lock()
        self._waiters: ThreadPoolExecutor | None = None  # threads of submit(), waiting on chunks
        self._pool, self._generation = self._new_pool(self.n), 0

    def _new_pool(self, n: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(self.models_dir, 1))

    def _restart(self, generation: int) -> None:
        """Replace the pool broken in ``generation`` (once, whichever thread sees it first)."""
        with self._lock:
            if self._generation != generation:
                return
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool, self._generation = self._new_pool(self.n), generation + 1
            self.restarts += 1

    def _submit(self, chunk: list[PlannedItem], ctx) -> tuple[Future, int]:
        """(the chunk's future, the pool generation it went to). A pool found broken already
        (a worker died since the last chunk went out, and no thread has replaced the pool yet)
        gives a future holding that error, so the chunk is handled as any broken chunk is."""
        with self._lock:
            try:
                return self._pool.submit(self.fn, chunk, ctx), self._generation
            except BrokenProcessPool as exc:
                fut: Future = Future()
                fut.set_exception(exc)
                return fut, self._generation

    def run(self, batch: list[PlannedItem], ctx) -> BatchResult:
        """Run one batch on the worker processes and wait for its result (thread-safe).

        The chunks of a batch run in the shared pool. A chunk whose pool broke (its own image
        or another chunk's killed a worker) is re-run in :meth:`_isolate`, apart from the
        shared pool and from other threads' retries, so an image is only ever blamed for a
        crash of its own."""
        step = self.chunk_for(len(batch))
        chunks = [batch[i:i + step] for i in range(0, len(batch), step)]
        pending = [(c, *self._submit(c, ctx)) for c in chunks]
        results: list[ImageResult] = []
        seconds = 0.0
        for c, fut, gen in pending:
            try:
                res = fut.result()
                results.extend(res.results)
                seconds += res.seconds
            except BrokenProcessPool:
                self._restart(gen)
                redone = self._isolate(c, ctx)
                results.extend(redone)
                seconds += sum(sum(r.seconds.values()) for r in redone)
        return batch_result(batch, results, seconds)

    def chunk_for(self, n_items: int) -> int:
        """Images per task for a batch of ``n_items``: ``chunk``, fewer for a small batch so
        that it gives each worker at least two tasks (a run's small last batches then end
        within about one image of each other on every worker, instead of one whole chunk)."""
        return max(1, min(self.chunk, n_items // (2 * self.n)))

    def _isolate(self, items: list[PlannedItem], ctx) -> list[ImageResult]:
        """Run ``items`` one at a time in a private single-worker pool (one isolation at a
        time); an image that kills that worker twice, each time in a fresh process, becomes a
        ``worker`` failure row."""
        out: list[ImageResult] = []
        with self._isolation:
            pool = None
            try:
                for item in items:
                    for attempt in range(2):
                        if pool is None:
                            pool = self._new_pool(1)
                            self.isolated_pools += 1
                        try:
                            out.extend(pool.submit(self.fn, [item], ctx).result().results)
                            break
                        except BrokenProcessPool:
                            pool.shutdown(wait=False, cancel_futures=True)
                            pool = None
                    else:
                        out.append(_worker_died(item))
            finally:
                if pool is not None:
                    pool.shutdown(wait=True)
        return out

    def submit(self, batch: list[PlannedItem], ctx) -> Future:
        """:meth:`run` on a waiting thread of this pool (for drivers that take futures)."""
        with self._lock:
            if self._waiters is None:
                self._waiters = ThreadPoolExecutor(thread_name_prefix="signscale-batch-wait")
            return self._waiters.submit(self.run, batch, ctx)

    def pids(self) -> list[int]:
        """Process ids of the current pool's live workers (monitoring; empty before the first
        batch: workers start on demand). Reads the executor's process table."""
        with self._lock:
            return list(getattr(self._pool, "_processes", None) or {})

    def close(self) -> None:
        with self._lock:
            waiters, self._waiters = self._waiters, None
        if waiters is not None:
            waiters.shutdown(wait=True)
        with self._lock:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ProcessWorkers":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _worker_died(item: PlannedItem) -> ImageResult:
    res = ImageResult(key=item.key, image=item.rel, sha256=item.sha256)
    return fail_result(res, "worker", "worker_died",
                       f"{item.rel}: the worker process died while processing this image (twice, each in a "
                       "fresh process: a native crash or the out-of-memory killer); the rest of the run went on")
