"""`signscale serve` against a real Prefect server: a near-term schedule produces a completed build."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]



def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.mark.timeout(420)
def test_serve_runs_the_scheduled_build(sample_images, shipped_models, tmp_path, free_port):
    import httpx

    port = free_port()
    api = f"http://127.0.0.1:{port}/api"
    env = dict(os.environ)
    env.update({"PREFECT_HOME": str(tmp_path / "prefect"), "PREFECT_API_URL": api,
                "PREFECT_SERVER_SERVICES_SCHEDULER_LOOP_SECONDS": "2",
                "PREFECT_RUNNER_POLL_FREQUENCY": "2",
                "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO)])})
    bindir = Path(sys.executable).parent
    server = subprocess.Popen([str(bindir / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    serve = None
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if httpx.get(f"{api}/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        else:
            pytest.fail("Prefect server did not become healthy in 120 s")
        out = tmp_path / "scheduled-out"
        serve = subprocess.Popen([sys.executable, "-m", "signscale.cli", "serve", "--images", str(sample_images),
                                  "--out", str(out), "--interval", "3"], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        completed = []
        deadline = time.time() + 240
        while time.time() < deadline and not completed:
            assert serve.poll() is None, serve.stderr.read().decode()[-2000:]
            r = httpx.post(f"{api}/flow_runs/filter", json={"flow_runs": {"state": {"type": {"any_": ["COMPLETED"]}}}},
                           timeout=10)
            completed = [fr for fr in r.json() if fr.get("deployment_id")]
            time.sleep(1)
        assert completed, "no scheduled run completed within 240 s"
        report = json.loads((out / "report.json").read_text())
        assert report["images"] == len(list(sample_images.glob("*.jpg")))
        assert (out / "dashboard" / "index.html").is_file()
    finally:
        if serve is not None:
            _stop(serve)
        _stop(server)


def test_scheduled_deployments_run_one_at_a_time(tmp_path):
    from flows.serve import deployments

    deps = deployments(str(tmp_path / "imgs"), str(tmp_path / "out"), annotations=str(tmp_path / "ann"),
                       interval_s=3)
    assert [d.name for d in deps] == ["scheduled-build", "retrain-on-annotations"]
    for d in deps:
        assert d.concurrency_limit == 1, d.name
        assert d.concurrency_options.collision_strategy.value == "CANCEL_NEW", d.name


def test_serve_takes_urls_as_they_are_and_a_url_run_gets_its_dashboard(sample_images, shipped_models, prefect_harness,
                                                                        tmp_path, monkeypatch):
    """``--images`` / ``--out`` may be fsspec URLs (they were parsed as paths: ``s3://b/x`` became
    ``s3:/b/x``); the scheduled build of a URL run folder writes its dashboard from the local
    staging folder; retraining, whose registry lives under ``--out``, refuses a URL."""
    import fsspec
    import pytest

    from flows.serve import deployments, scheduled_build_flow
    from signscale.build.remote import RemoteRun
    from signscale.cli import build_parser

    a = build_parser().parse_args(["serve", "--images", "s3://bucket/photos", "--out", "memory://assets"])
    assert (a.images, a.out) == ("s3://bucket/photos", "memory://assets")
    with pytest.raises(ValueError, match="local --out"):
        deployments("memory://in", "memory://assets", annotations=str(tmp_path / "ann"), interval_s=3)

    monkeypatch.setenv("SIGNSCALE_HOME", str(tmp_path / "home"))
    fs = fsspec.filesystem("memory")
    sample = sorted(sample_images.glob("*.jpg"))[0]
    fs.pipe_file(f"/serve-in-{tmp_path.name}/{sample.name}", sample.read_bytes())
    out = f"memory://serve-out-{tmp_path.name}"
    report = scheduled_build_flow(images=f"memory://serve-in-{tmp_path.name}", out=out, model=str(shipped_models),
                                  workers=1)
    assert report["processed"] == 1
    assert fs.exists(f"/serve-out-{tmp_path.name}/signs.parquet")
    assert (RemoteRun(out).local.root / "dashboard" / "index.html").is_file()
