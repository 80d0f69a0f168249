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
* crash isolation: a worker that dies (a native crash, the kernel's OOM killer) breaks a
  process pool and every batch in it. The pool is restarted and the batch retried once; if it
  breaks the pool again, its images are run one at a time, each in a fresh pool when needed,
  and an image that kills its worker becomes a ``worker`` failure row — the rest of the batch
  and the run go on.

Only the parent writes the run's files (:func:`signscale.build.run.commit_batch`), so a worker
that dies, or outlives a killed parent for the rest of its batch, never leaves a partial file.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable

from .pipeline import ImageResult, fail_result, load_resources
from .run import BatchResult, PlannedItem, batch_id, process_batch

#: ``(batch, ctx) -> BatchResult``: what a worker runs (a module-level function: it is pickled).
BatchFn = Callable[..., BatchResult]


def _init_worker(models_dir: str, intra_op_threads: int) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", str(intra_op_threads))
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
    """

    def __init__(self, n: int, models_dir: str | os.PathLike, fn: BatchFn = process_batch):
        if int(n) < 1:
            raise ValueError(f"worker processes must be ≥ 1, got {n}")
        self.n = int(n)
        self.models_dir = str(models_dir)
        self.fn = fn
        self.restarts = 0
        self._lock = threading.Lock()
        self._pool, self._generation = self._new_pool(), 0

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.n, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(self.models_dir, 1))

    def _current(self) -> tuple[ProcessPoolExecutor, int]:
        with self._lock:
            return self._pool, self._generation

    def _restart(self, generation: int) -> None:
        """Replace the pool broken in ``generation`` (once, whichever thread sees it first)."""
        with self._lock:
            if self._generation != generation:
                return
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool, self._generation = self._new_pool(), generation + 1
            self.restarts += 1

    def _attempt(self, batch: list[PlannedItem], ctx) -> BatchResult | None:
        """Run ``batch`` in the current pool; ``None`` (pool restarted) when a worker died."""
        pool, gen = self._current()
        try:
            return pool.submit(self.fn, batch, ctx).result()
        except BrokenProcessPool:
            self._restart(gen)
            return None

    def run(self, batch: list[PlannedItem], ctx) -> BatchResult:
        """Run one batch on a worker process and wait for its result (thread-safe)."""
        for _ in range(2):
            res = self._attempt(batch, ctx)
            if res is not None:
                return res
        results: list[ImageResult] = []  # the batch kills its worker: find the image(s) that do
        for item in batch:
            one = self._attempt([item], ctx) or self._attempt([item], ctx)
            results.extend(one.results if one is not None else [_worker_died(item)])
        return BatchResult(batch_id(batch), [it.key for it in batch], results,
                           sum(sum(r.seconds.values()) for r in results))

    def submit(self, batch: list[PlannedItem], ctx) -> Future:
        """:meth:`run` in a background thread (for drivers that take futures)."""
        return thread_future(self.run, batch, ctx)

    def pids(self) -> list[int]:
        """Process ids of the current pool's live workers (monitoring; empty before the first
        batch: workers start on demand). Reads the executor's process table."""
        with self._lock:
            return list(getattr(self._pool, "_processes", None) or {})

    def close(self) -> None:
        with self._lock:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ProcessWorkers":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def thread_future(fn: Callable, *args) -> Future:
    """``fn(*args)`` run in a new daemon thread, as a future (its result or its exception)."""
    fut: Future = Future()

    def go() -> None:
        try:
            fut.set_result(fn(*args))
        except BaseException as exc:  # noqa: BLE001 - handed to whoever waits on the future
            fut.set_exception(exc)

    threading.Thread(target=go, daemon=True).start()
    return fut


def _worker_died(item: PlannedItem) -> ImageResult:
    res = ImageResult(key=item.key, image=item.rel, sha256=item.sha256)
    return fail_result(res, "worker", "worker_died",
                       f"{item.rel}: the worker process died while processing this image (twice, each in a "
                       "fresh process: a native crash or the out-of-memory killer); the rest of the run went on")
