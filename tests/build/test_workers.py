"""Local worker processes of the build: same rows as threads, a dying worker is one failure row,
workers end with a killed build, and the executor choice."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from flows.build_assets import choose_executor, run_build
from signscale.build.run import process_batch
from signscale.build.workers import ProcessWorkers

REPO = Path(__file__).resolve().parents[2]


def process_batch_or_die(batch, ctx):
    """The build's batch function, except that an image named ``crash*`` kills its worker."""
    if any(Path(it.rel).name.startswith("crash") for it in batch):
        os._exit(9)
    return process_batch(batch, ctx)


def _rows(out: Path, name: str):
    rows = pq.read_table(out / f"{name}.parquet").to_pylist()
    return sorted(tuple(sorted((k, str(v)) for k, v in r.items())) for r in rows)


@pytest.fixture(scope="module")
def few_images(sample_images, tmp_path_factory):
    d = tmp_path_factory.mktemp("few")
    for p in sorted(sample_images.glob("*.jpg"))[:4]:
        shutil.copy(p, d / p.name)
    (d / "corrupt.jpg").write_bytes(b"not a jpeg")
    return d


def test_worker_processes_give_the_rows_of_threads(few_images, shipped_models, tmp_path):
    a = run_build(str(few_images), str(tmp_path / "proc"), model=str(shipped_models), workers=2, batch_size=2,
                  executor="processes")
    b = run_build(str(few_images), str(tmp_path / "thr"), model=str(shipped_models), workers=2, batch_size=2,
                  executor="threads")
    assert a["executor"] == "processes" and a["worker_processes"] == 2 and a["worker_restarts"] == 0
    assert b["executor"] == "threads"
    for name in ("signs", "parts", "failures", "signals"):
        assert _rows(tmp_path / "proc", name) == _rows(tmp_path / "thr", name), name
    assert sorted(p.name for p in (tmp_path / "proc" / "assets").iterdir()) == \
        sorted(p.name for p in (tmp_path / "thr" / "assets").iterdir())
    for p in (tmp_path / "proc" / "assets").iterdir():
        assert p.read_bytes() == (tmp_path / "thr" / "assets" / p.name).read_bytes(), p.name


def test_an_image_that_kills_its_worker_is_a_failure_row_and_the_batch_goes_on(few_images, shipped_models,
                                                                               tmp_path):
    from signscale.build.cameras import CameraTable
    from signscale.build.pipeline import BuildContext
    from signscale.build.run import plan_build
    from signscale.workspace import RunDir

    imgs = tmp_path / "imgs"
    shutil.copytree(few_images, imgs)
    shutil.copy(next(few_images.glob("*.jpg")), imgs / "crash.jpg")
    run = RunDir(tmp_path / "out")
    plan = plan_build(str(imgs), run)
    ctx = BuildContext(run=run, models_dir=shipped_models, cameras=CameraTable())
    batch = plan.pending[:3]
    assert [Path(it.rel).name for it in batch].count("crash.jpg") == 1
    with ProcessWorkers(2, shipped_models, fn=process_batch_or_die, chunk=2) as pool:
        res = pool.run(batch, ctx)
        # the crash broke the shared pool once; the broken chunks' images were redone one by
        # one apart, the crashing one in two fresh processes (a private pool each)
        assert pool.restarts == 1 and pool.isolated_pools >= 2
        again = pool.run([it for it in batch if it.rel != "crash.jpg"], ctx)  # the pool works on
        assert pool.restarts == 1
    assert res.keys == [it.key for it in batch]
    by_image = {r.image: r for r in res.results}
    assert set(by_image) == {it.rel for it in batch}
    dead = by_image["crash.jpg"]
    assert [(f["stage"], f["error"]) for f in dead.failures] == [("worker", "worker_died")]
    assert dead.key == next(it.key for it in batch if it.rel == "crash.jpg") and not dead.signs
    others = [r for r in res.results if r.image != "crash.jpg"]
    assert [r.key for r in others] == [r.key for r in again.results]
    assert [r.signs for r in others] == [r.signs for r in again.results]
    assert all(not any(f["stage"] == "worker" for f in r.failures) for r in others)


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


_KILLED_PARENT = """
import sys, time
sys.path[:0] = {paths!r}
from signscale.build.workers import ProcessWorkers
from test_workers import sleepy_batch
pool = ProcessWorkers(2, {models!r}, fn=sleepy_batch)
futs = [pool.submit(["x"], None) for _ in range(2)]  # one sleeping chunk each
while len(pool.pids()) < 2:
    time.sleep(0.05)
time.sleep(1.0)  # both workers started and busy
print(" ".join(map(str, pool.pids())), flush=True)
time.sleep(600)
"""


def sleepy_batch(batch, ctx):
    time.sleep(120)


def test_workers_end_when_the_build_is_killed(shipped_models, tmp_path):
    code = _KILLED_PARENT.format(paths=[str(REPO / "src"), str(REPO), str(Path(__file__).parent)],
                                 models=str(shipped_models))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)], "worker processes outlived the killed build"


@pytest.mark.parametrize("images, workers, executor, dask, want", [
    ("/data/imgs", 2, "processes", None, "processes"),
    ("s3://bucket/imgs", 4, "processes", None, "processes"),
    ("/data/imgs", 1, "processes", None, "threads"),
    ("/data/imgs", 2, "threads", None, "threads"),
    ("memory://imgs", 2, "processes", None, "threads"),
    ("/data/imgs", 2, "processes", "tcp://127.0.0.1:8786", "dask"),
])
def test_executor_choice(images, workers, executor, dask, want):
    assert choose_executor(images, workers, executor, dask) == want


def test_report_says_threads_when_a_dask_address_comes_without_the_flows_task_runner(few_images, shipped_models,
                                                                                      tmp_path):
    """``run_build`` called directly (no flow, so no DaskTaskRunner) runs its batches on threads."""
    rep = run_build(str(few_images), str(tmp_path / "o"), model=str(shipped_models), workers=2, batch_size=2,
                    dask="tcp://127.0.0.1:9")  # never contacted
    assert rep["executor"] == "threads"
    assert rep["processed"] == 5


def test_a_rerun_with_other_settings_redoes_the_images_or_keeps_them(few_images, shipped_models, tmp_path):
    out = str(tmp_path / "o")
    kw = dict(model=str(shipped_models), workers=2, batch_size=2, executor="threads")
    first = run_build(str(few_images), out, **kw)
    assert first["processed"] == 5 and first["changed_settings"] == 0
    assert run_build(str(few_images), out, **kw)["processed"] == 0
    kept = run_build(str(few_images), out, texture=True, keep_changed=True, **kw)  # other settings, kept
    assert kept["processed"] == 0 and kept["changed_settings"] == kept["changed_settings_kept"] == 5
    redone = run_build(str(few_images), out, texture=True, **kw)
    assert redone["processed"] == 5 and redone["changed_settings"] == 5 and redone["changed_settings_kept"] == 0
    assert run_build(str(few_images), out, texture=True, **kw)["processed"] == 0


def test_settings_digest_follows_the_model_files_and_options(shipped_models, tmp_path):
    from signscale.build.pipeline import settings_digest

    models = tmp_path / "models"
    shutil.copytree(shipped_models, models)

    def digest(**kw):
        return settings_digest(models, **kw)

    base = digest()
    assert digest() == base
    assert digest(texture=True) != base
    assert digest(camera_height_m=1.2) != base
    (models / "board.onnx").write_bytes((models / "board.onnx").read_bytes() + b"\0")  # another board model
    assert digest() != base
    # the files are hashed once per process while their stat stamps stay; a rewrite of the
    # same size with the modification time set back is still seen (its change time moved)
    grown = digest()
    f = models / "scene.onnx"
    st, data = f.stat(), bytearray(f.read_bytes())
    data[-1] ^= 0xFF
    time.sleep(0.01)
    f.write_bytes(bytes(data))
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert f.stat().st_size == st.st_size and f.stat().st_mtime_ns == st.st_mtime_ns
    assert digest() != grown


def test_small_batches_give_each_worker_several_chunks(shipped_models):
    pool = ProcessWorkers(2, shipped_models, chunk=4)  # no process starts before a submit
    try:
        assert [pool.chunk_for(n) for n in (64, 16, 11, 8, 7, 6, 1, 0)] == [4, 4, 2, 2, 1, 1, 1, 1]
    finally:
        pool.close()


def test_resources_are_loaded_afresh_by_a_refresh_when_their_files_changed(shipped_models, tmp_path):
    from signscale.build.pipeline import load_resources

    models = tmp_path / "models"
    shutil.copytree(shipped_models, models)
    first = load_resources(models)
    assert load_resources(models) is first and load_resources(models, refresh=True) is first  # unchanged
    st = (models / "board.onnx").stat()
    os.utime(models / "board.onnx", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # e.g. a promoted model
    assert load_resources(models) is first  # per image: the cache, no file checks
    again = load_resources(models, refresh=True)  # per build
    assert again is not first and load_resources(models) is again


def test_a_batch_forgets_stale_resources_and_refuses_other_files_than_the_builds(shipped_models, tmp_path):
    from signscale.build.cameras import CameraTable
    from signscale.build.pipeline import (BuildContext, ResourcesChangedError, files_digest, load_resources,
                                          settings_digest)
    from signscale.workspace import RunDir

    models = tmp_path / "models"
    shutil.copytree(shipped_models, models)
    ctx = BuildContext(run=RunDir(tmp_path / "o"), models_dir=models, cameras=CameraTable(),
                       files=files_digest(models))
    first = load_resources(models)
    ctx.check_resources()
    assert load_resources(models) is first  # nothing changed: kept
    settings = settings_digest(models)
    (models / "structure.onnx").unlink()  # the models changed on this worker's disk
    assert settings_digest(models) != settings and files_digest(models) != ctx.files
    with pytest.raises(ResourcesChangedError, match="not the ones the build started with"):
        ctx.check_resources()
    assert load_resources(models) is not first  # the stale detectors were dropped all the same
    BuildContext(run=ctx.run, models_dir=models, cameras=CameraTable(), files=files_digest(models)).check_resources()


def test_a_warm_pool_uses_the_model_promoted_between_two_builds(few_images, shipped_models, tmp_path):
    """Worker processes kept from one build to the next (a server's pool, as the bench keeps one;
    Dask workers live on the same way) load a model promoted in between, instead of recording
    the old model's results as done with the new one."""
    models = tmp_path / "models"
    shutil.copytree(shipped_models, models)
    kw = dict(model=str(models), workers=2, batch_size=2, executor="processes")
    with ProcessWorkers(2, models) as pool:
        run_build(str(few_images), str(tmp_path / "warm"), pool=pool, **kw)
        (models / "structure.onnx").unlink()  # the models changed: columns and arms from the scene model
        r = run_build(str(few_images), str(tmp_path / "warm"), pool=pool, **kw)
    assert r["changed_settings"] == r["processed"] == 5
    run_build(str(few_images), str(tmp_path / "fresh"), model=str(models), workers=2, batch_size=2,
              executor="threads")
    for name in ("signs", "parts", "failures"):
        assert _rows(tmp_path / "warm", name) == _rows(tmp_path / "fresh", name), name


def test_unknown_executor_and_bad_worker_count_are_refused(shipped_models):
    with pytest.raises(ValueError, match="executor must be one of"):
        choose_executor("/data", 2, "gpu", None)
    with pytest.raises(ValueError, match="worker processes must be ≥ 1"):
        ProcessWorkers(0, shipped_models)


@pytest.fixture
def cv2_threads():
    """OpenCV's thread count and the Dask pin's state, restored after the test."""
    import cv2

    from signscale.build import pipeline

    before = cv2.getNumThreads()
    yield cv2
    cv2.setNumThreads(before)
    pipeline._DASK_PINNED.clear()


def test_a_dask_worker_pins_opencv_to_one_thread_and_the_build_process_is_left_alone(cv2_threads, monkeypatch):
    import importlib
    import types

    importlib.import_module("distributed")  # imported, as in the flow process with --dask

    from signscale.build import pipeline

    cv2 = cv2_threads
    cv2.setNumThreads(2)
    # outside a worker (distributed imported, as in the flow process with --dask): untouched
    assert pipeline.pin_threads_on_dask_worker() is False
    assert cv2.getNumThreads() == 2
    # distributed never imported: not a Dask worker either
    monkeypatch.delitem(sys.modules, "distributed")
    assert pipeline.pin_threads_on_dask_worker() is False
    assert cv2.getNumThreads() == 2
    # inside a worker: one OpenCV thread, once per process
    fake = types.SimpleNamespace(get_worker=lambda: object())
    monkeypatch.setitem(sys.modules, "distributed", fake)
    assert pipeline.pin_threads_on_dask_worker() is True
    assert cv2.getNumThreads() == 1
    cv2.setNumThreads(3)
    assert pipeline.pin_threads_on_dask_worker() is True  # already pinned: not set again
    assert cv2.getNumThreads() == 3


def test_pin_process_threads_sets_opencv_and_leaves_a_given_omp_setting(cv2_threads, monkeypatch):
    from signscale.build.pipeline import pin_process_threads

    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    pin_process_threads(1)
    assert cv2_threads.getNumThreads() == 1
    assert os.environ["OMP_NUM_THREADS"] == "3"
    monkeypatch.delenv("OMP_NUM_THREADS")
    pin_process_threads(2)
    assert cv2_threads.getNumThreads() == 2
    assert os.environ["OMP_NUM_THREADS"] == "2"


def test_a_pool_found_broken_when_a_chunk_is_submitted_redoes_that_chunk(shipped_models):
    """A worker died after the last chunk went out and before the next one: the pool refuses
    the submit itself. That chunk is redone like a chunk whose worker died under it (the
    batch goes on), instead of the error stopping the build."""
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from signscale.build.run import BatchResult, PlannedItem, batch_result

    class Broken:
        def submit(self, *a, **kw):
            raise BrokenProcessPool("a child process terminated abruptly")

        def shutdown(self, *a, **kw):
            pass

    class Inline(Broken):
        def submit(self, fn, items, ctx):
            fut: Future = Future()
            fut.set_result(fn(items, ctx))
            return fut

    def fn(items, ctx) -> BatchResult:
        return batch_result(items, [_worker_result(it) for it in items], 0.0)

    items = [PlannedItem(f"im{i}.jpg", f"/x/im{i}.jpg", f"k{i}", "s") for i in range(4)]
    pool = ProcessWorkers(2, shipped_models, fn=fn, chunk=2)
    pool._pool.shutdown()
    pool._pool = Broken()
    pool._new_pool = lambda n: Inline()
    res = pool.run(items, None)
    assert [r.image for r in res.results] == [it.rel for it in items]
    assert pool.restarts == 1 and all(not r.failures for r in res.results)


def _worker_result(it):
    from signscale.build.pipeline import ImageResult

    return ImageResult(key=it.key, image=it.rel, sha256=it.sha256)
