"""The bulk build end to end with the shipped models: CLI, SIGKILL + resume, Dask, fsspec, demo."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from test_remote_turns import _kill_second_upload  # the kill between a batch's commit and its upload

REPO = Path(__file__).resolve().parents[2]
SIGNSCALE = [sys.executable, "-m", "signscale.cli"]


def _env(api_url: str) -> dict:
    env = dict(os.environ)
    env["PREFECT_API_URL"] = api_url
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), str(REPO)])
    return env


def _rows(out: Path, name: str, drop=()):
    rows = pq.read_table(out / f"{name}.parquet").to_pylist()
    return sorted(tuple(sorted((k, str(v)) for k, v in r.items() if k not in drop)) for r in rows)


@pytest.fixture(scope="module")
def images(sample_images, tmp_path_factory):
    """The bundled samples plus a corrupt file, an empty file and a folder named like an image."""
    d = tmp_path_factory.mktemp("imgs")
    for p in sorted(sample_images.glob("*.jpg")):
        shutil.copy(p, d / p.name)
    (d / "corrupt.jpg").write_bytes(b"this is text, not a jpeg")
    (d / "empty.png").write_bytes(b"")
    (d / "folder.jpg").mkdir()
    return d


@pytest.fixture(scope="module")
def clean_run(images, shipped_models, prefect_api_url, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    r = subprocess.run(SIGNSCALE + ["build", str(images), "--out", str(out), "--batch-size", "2"],
                       env=_env(prefect_api_url), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    (out.parent / f"{out.name}.stdout").write_text(r.stdout)
    return out


def test_build_prints_one_line_of_what_it_did(clean_run, images):
    lines = (clean_run.parent / f"{clean_run.name}.stdout").read_text().strip().splitlines()
    rep = json.loads((clean_run / "report.json").read_text())
    n_images = len(list(images.iterdir()))
    assert len(lines) == 1 and lines[0].startswith(f"{n_images} image(s): {n_images} processed, 0 already done; ")
    no_sign = rep["images_by_outcome"]["no_sign"]
    assert rep["images_by_outcome"] == {"signs": n_images - 3 - no_sign, "no_sign": no_sign, "failed": 3}
    assert f"{rep['signs']} sign(s), {no_sign} image(s) without a sign, 3 failure(s) (load 3);" in lines[0]
    assert lines[0].endswith(f"report: {clean_run}/report.json")


def test_build_outputs_follow_the_contract(clean_run, images):
    signs = pq.read_table(clean_run / "signs.parquet").to_pylist()
    assert signs, "the shipped models found no sign in the bundled samples"
    for s in signs:
        assert s["status"] in ("ok", "fallback", "failed")
        if s["status"] != "failed":
            assert (clean_run / s["asset"]).is_file()
            assert s["board_width_lo_m"] <= s["board_width_m"] <= s["board_width_hi_m"]
    fails = {f["image"]: f for f in pq.read_table(clean_run / "failures.parquet").to_pylist()}
    assert fails["corrupt.jpg"]["stage"] == "load" and fails["corrupt.jpg"]["error"] == "not_an_image"
    assert fails["empty.png"]["error"] == "empty"
    assert fails["folder.jpg"]["error"] == "unreadable"
    parts = pq.read_table(clean_run / "parts.parquet").to_pylist()
    assert {p["sign_id"] for p in parts} == {s["sign_id"] for s in signs}
    # images.parquet: every listed input once, in path order, with what came of it
    per = pq.read_table(clean_run / "images.parquet").to_pylist()
    assert [r["image"] for r in per] == sorted(p.name for p in images.iterdir())
    n_signs = {r["image"]: 0 for r in per}
    for s in signs:
        n_signs[s["image"]] += 1
    for r in per:
        assert r["signs"] == n_signs[r["image"]]
        if r["image"] in fails:
            assert (r["outcome"], r["failures"], r["input_sha256"] is None) == ("failed", 1, r["image"] == "folder.jpg")
            assert r["error"] == f"load: {fails[r['image']]['error']}"
        else:
            assert r["outcome"] == ("signs" if r["signs"] else "no_sign") and r["error"] is None
            assert len(r["input_sha256"]) == 64


def test_report_counts_the_boards_cut_by_an_occluder(clean_run):
    """Sample 000000's board is hidden on the right by a pillar: its sign carries board_cut, and
    the run report counts such signs."""
    signs = pq.read_table(clean_run / "signs.parquet").to_pylist()
    cut = [s for s in signs if "board_cut" in json.loads(s["basis_detail"])]
    assert any(s["image"] == "synth-2024-000000.jpg" for s in cut)
    assert json.loads((clean_run / "report.json").read_text())["signs_board_cut"] == len(cut) < len(signs)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sigkill_then_resume_equals_clean_run(seed, clean_run, images, prefect_api_url, tmp_path):
    out = tmp_path / "killed"
    env = _env(prefect_api_url)
    proc = subprocess.Popen(SIGNSCALE + ["build", str(images), "--out", str(out), "--batch-size", "2"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rng = random.Random(seed)
    deadline = time.time() + 300
    # wait for the first committed batch, then kill at a random moment after it
    while time.time() < deadline and proc.poll() is None and not list((out / ".batches").glob("*.done.json")):
        time.sleep(0.05)
    time.sleep(rng.uniform(0.0, 1.5))
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    r = subprocess.run(SIGNSCALE + ["build", str(images), "--out", str(out), "--batch-size", "2"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("signs", "parts", "failures"):
        assert _rows(out, name) == _rows(clean_run, name), name
    ids = [s["sign_id"] for s in pq.read_table(out / "signs.parquet").to_pylist()]
    assert len(ids) == len(set(ids))
    assert sorted(p.name for p in (out / "assets").iterdir()) == sorted(p.name for p in (clean_run / "assets").iterdir())
    assert not [p for p in out.rglob("*.tmp")], "temporary files left behind"



def test_dask_cluster_gives_the_local_result(clean_run, images, prefect_api_url, tmp_path, free_port):
    port = free_port()
    env = _env(prefect_api_url)
    env["DASK_TEMPORARY_DIRECTORY"] = str(tmp_path / "dask")
    bindir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", "127.0.0.1:0"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    addr = f"tcp://127.0.0.1:{port}"
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", addr, "--nthreads", "1",
                                           "--no-dashboard", "--host", "127.0.0.1"], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        out = tmp_path / "dask-out"
        r = subprocess.run(SIGNSCALE + ["build", str(images), "--out", str(out), "--batch-size", "2",
                                        "--dask", addr], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        assert json.loads((out / "report.json").read_text())["executor"] == "dask"
        for name in ("signs", "parts", "failures"):
            assert _rows(out, name) == _rows(clean_run, name), name
        # the workers that ran the build's tasks pinned OpenCV to one thread (the cluster started
        # them with its pool of one thread per core)
        def worker_threads() -> tuple[bool, int]:  # nested: sent by value, the workers cannot import tests
            import cv2

            from signscale.build import pipeline

            return pipeline._DASK_PINNED.is_set(), cv2.getNumThreads()

        with Client(addr, timeout=60) as c:
            states = c.run(worker_threads)
        assert any(pinned for pinned, _ in states.values()), states
        assert all(n == 1 for pinned, n in states.values() if pinned), states
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_fsspec_urls_for_images_and_output(clean_run, images, prefect_harness, tmp_path):
    """memory:// needs no network: the images are read and the outputs written through fsspec."""
    import fsspec

    from flows.build_assets import build

    fs = fsspec.filesystem("memory")
    for p in sorted(images.glob("*")):
        if p.is_file():
            fs.pipe_file(f"/in/{p.name}", p.read_bytes())
    # uploads of a killed earlier run, stopped before their move into place
    fs.pipe_file("/out/.signs.parquet.upload", b"partial")
    fs.pipe_file("/out/.batches/.b-0123.done.json.upload", b"{")
    fs.pipe_file("/out/.batches/b-0123.signs.parquet", b"PAR1")  # a part file whose record never came
    report = build("memory://in", "memory://out", workers=1, batch_size=2)
    assert report["images"] == len([p for p in images.glob("*") if p.is_file()])
    local = tmp_path / "fetched"
    local.mkdir()
    for name in ("signs.parquet", "parts.parquet", "failures.parquet", "report.json"):
        fs.get_file(f"/out/{name}", str(local / name))
    drop = ("image",)
    assert _rows(local, "signs", drop) == _rows(clean_run, "signs", drop)
    assets = fs.find("/out/assets")
    assert len(assets) == len([s for s in pq.read_table(clean_run / "signs.parquet").to_pylist() if s["asset"]])
    assert not [p for p in fs.find("/out") if p.endswith(".upload")]
    assert not fs.exists("/out/.batches/b-0123.signs.parquet")


def test_fsspec_rerun_with_other_settings_retires_the_batches_on_the_url(images, prefect_harness):
    """The retired batches leave the bucket too: a later run must not pull them back beside
    the batches that replaced them (their GLBs were overwritten)."""
    import fsspec

    from flows.build_assets import build

    fs = fsspec.filesystem("memory")
    for p in sorted(images.glob("synth*.jpg"))[:2]:
        fs.pipe_file(f"/in-settings/{p.name}", p.read_bytes())

    def work_keys():
        return {w for p in fs.find("/out-settings/.batches") if p.endswith(".done.json")
                for w in json.loads(fs.cat_file(p))["work"]}

    kw = dict(workers=1, batch_size=1)
    assert build("memory://in-settings", "memory://out-settings", **kw)["processed"] == 2
    first = work_keys()
    r = build("memory://in-settings", "memory://out-settings", texture=True, **kw)
    assert r["processed"] == 2 and r["changed_settings"] == 2
    assert work_keys() and not (first & work_keys())
    r = build("memory://in-settings", "memory://out-settings", **kw)  # the first settings again: redone
    assert r["processed"] == 2 and work_keys() == first


def _url_is_consistent(fs, base: str) -> set[str]:
    """The URL's signs.parquet refers to GLBs that are all there, and to no other; returns them."""
    import io

    signs = pq.read_table(io.BytesIO(fs.cat_file(f"{base}/signs.parquet"))).to_pylist()
    referenced = {s["asset"] for s in signs if s["asset"]}
    on_url = {"assets/" + p.rsplit("/", 1)[-1] for p in fs.find(f"{base}/assets")}
    assert referenced == on_url, (referenced ^ on_url)
    return referenced


def test_fsspec_output_from_two_machines(images, prefect_harness, monkeypatch, tmp_path):
    """Two machines (two staging folders) taking turns on one URL: a resume on a new machine
    keeps the bucket's assets; a machine whose staging folder is out of date (another machine
    retired its batches for other settings) does not put its stale batches back."""
    import fsspec

    from flows.build_assets import build

    fs = fsspec.filesystem("memory")
    for p in sorted(images.glob("synth*.jpg"))[:3]:
        fs.pipe_file(f"/in-2m/{p.name}", p.read_bytes())
    kw = dict(workers=1, batch_size=1)

    def on(machine):
        monkeypatch.setenv("SIGNSCALE_HOME", str(tmp_path / machine))

    on("a")
    assert build("memory://in-2m", "memory://out-2m", **kw)["processed"] == 3
    assets = _url_is_consistent(fs, "/out-2m")
    assert assets
    on("b")  # a new machine, same settings: nothing to do, and the bucket keeps its GLBs
    assert build("memory://in-2m", "memory://out-2m", **kw)["processed"] == 0
    assert _url_is_consistent(fs, "/out-2m") == assets
    assert build("memory://in-2m", "memory://out-2m", texture=True, **kw)["processed"] == 3  # b: other settings
    _url_is_consistent(fs, "/out-2m")
    on("a")  # a's staging folder still holds its first batches, retired on the URL by b
    r = build("memory://in-2m", "memory://out-2m", **kw)
    assert r["processed"] == 3 and r["changed_settings"] == 3
    assert _url_is_consistent(fs, "/out-2m") == assets


def test_fsspec_output_batch_committed_but_not_uploaded_is_uploaded_by_the_next_run(images, prefect_harness,
                                                                                   monkeypatch):
    """A run killed between a batch's local commit and its upload: the next run uploads it."""
    import fsspec

    from flows.build_assets import build
    from signscale.build.remote import RemoteRun

    fs = fsspec.filesystem("memory")
    for p in sorted(images.glob("synth*.jpg"))[:3]:
        fs.pipe_file(f"/in-up/{p.name}", p.read_bytes())
    real = _kill_second_upload(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        build("memory://in-up", "memory://out-up", workers=1, batch_size=1)
    monkeypatch.setattr(RemoteRun, "push_batch", real)
    r = build("memory://in-up", "memory://out-up", workers=1, batch_size=1)
    assert r["processed"] == 1  # the third image; the second was committed locally
    done = [p for p in fs.find("/out-up/.batches") if p.endswith(".done.json")]
    assert len(done) == 3
    _url_is_consistent(fs, "/out-up")


def test_locked_output_folder_is_refused(images, prefect_api_url, tmp_path):
    from signscale.build.run import BuildLock
    from signscale.workspace import RunDir

    out = tmp_path / "locked"
    with BuildLock(RunDir(out)):
        r = subprocess.run(SIGNSCALE + ["build", str(images), "--out", str(out)], env=_env(prefect_api_url),
                           capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert "another build is writing" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_demo_output_loads_in_duckdb(prefect_api_url, tmp_path):
    import duckdb

    out = tmp_path / "demo-out"
    r = subprocess.run(SIGNSCALE + ["demo", "--out", str(out)], env=_env(prefect_api_url),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "assets:" in r.stdout
    n = duckdb.sql(f"SELECT count(*) FROM '{out / 'signs.parquet'}'").fetchall()[0][0]
    assert n >= 1
    assert n == len(list((out / "assets").glob("*.glb"))) + duckdb.sql(
        f"SELECT count(*) FROM '{out / 'signs.parquet'}' WHERE asset IS NULL").fetchall()[0][0]


def test_an_unedited_rebuild_gives_back_the_builds_assets_byte_for_byte(clean_run, tmp_path):
    # the signs row carries every sign-level value the asset was made from (arm values and the
    # intervals included): before, the rebuild took the arms from the first detected arm row
    # (a one-arm sign with two arm detections, lengths of 6.8 m for a 4.75 m arm) and refused
    # or changed assets no one had edited
    from flows.assets import rebuild_task

    copy = tmp_path / "copy"
    shutil.copytree(clean_run, copy)
    rep = rebuild_task.fn(str(copy), False, None, None)
    built = sorted(p.name for p in (clean_run / "assets").glob("*.glb"))
    assert built and rep["failures"] == [] and rep["conflicts"] == [] and rep["rebuilt"] == len(built)
    for name in built:
        assert (copy / "assets" / name).read_bytes() == (clean_run / "assets" / name).read_bytes(), name
    for table in ("signs", "signals"):
        assert _rows(copy, table) == _rows(clean_run, table)
    signs = pq.read_table(clean_run / "signs.parquet").to_pylist()
    with_arms = [s for s in signs if s["structure_type"] in ("cantilever_l", "cantilever_f", "gantry")]
    assert with_arms and all(s["arm_length_lo_m"] <= s["arm_length_m"] <= s["arm_length_hi_m"] for s in with_arms)
