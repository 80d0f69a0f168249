"""The dashboard end to end: inputs from folders, the site, headless Chromium, the flow."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from signscale import schema
from signscale.annotate.yolo import split_of
from signscale.report import demo, detections, inputs, site
from signscale.size.model import Observation, SignObservation
from signscale.workspace import DashboardDir, DatasetDir, RunDir

REPO = Path(__file__).resolve().parents[2]
CHECKER = REPO / "tests" / "report" / "check_site.mjs"
PAGES = ["annotations.html", "detectors.html", "index.html", "mistakes.html", "runs.html", "sizing.html"]


@pytest.fixture(scope="module")
def demo_dirs(tmp_path_factory):
    return demo.make_demo(tmp_path_factory.mktemp("demo"), n_images=16, seed=1, size=(320, 240), batch_size=5)


@pytest.fixture(scope="module")
def built(demo_dirs, tmp_path_factory):
    out = tmp_path_factory.mktemp("site") / "site"
    ds, rn, md = (inputs.load_dataset(demo_dirs["dataset"]), inputs.load_run(demo_dirs["run"]),
                  inputs.load_models(demo_dirs["models"]))
    summary = site.build_site(out, [ds], [rn], md, site.SiteOptions(max_thumbs=8))
    return out, summary, ds, rn, md


# ---------------------------------------------------------------- inputs
def test_load_dataset_tables_and_splits(demo_dirs):
    ds = inputs.load_dataset(demo_dirs["dataset"])
    assert ds.problems == []
    assert ds.annotations.num_rows and ds.truth is not None and ds.detections is not None and ds.invalid is not None
    for name, split in ds.splits.items():
        assert split == split_of(hashlib.sha256((ds.images_root / name).read_bytes()).hexdigest())
    assert set(ds.splits) == set(ds.annotations.column("image").to_pylist())


def test_load_dataset_reports_bad_tables(tmp_path, demo_dirs):
    root = tmp_path / "ds"
    shutil.copytree(demo_dirs["dataset"], root)
    DatasetDir(root).truth.write_bytes(b"not parquet")
    (DatasetDir(root).images / "cam0" / "img_00000.jpg").unlink()
    pq.write_table(schema.empty("failures"), DatasetDir(root).detections)  # wrong layout
    ds = inputs.load_dataset(root)
    assert ds.truth is None and ds.detections is None
    text = "\n".join(ds.problems)
    assert "'truth'" in text and "'detections'" in text and "img_00000.jpg" in text


@pytest.mark.parametrize("loader", [inputs.load_dataset, inputs.load_run, inputs.load_models],
                         ids=["dataset", "run", "models"])
def test_loaders_refuse_missing_folder(loader, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        loader(tmp_path / "nope")


def test_load_run_batches(demo_dirs):
    rn = inputs.load_run(demo_dirs["run"])
    assert len(rn.batches) == len(RunDir(demo_dirs["run"]).batch_manifests()) == 4
    assert [b["committed_at"] for b in rn.batches] == sorted(b["committed_at"] for b in rn.batches)
    assert len(rn.batch_failures) == rn.failures.num_rows


def test_load_models_finds_evaluations(demo_dirs):
    md = inputs.load_models(demo_dirs["models"])
    assert md.registry.num_rows == 8 and set(md.evaluation.column("model_id").to_pylist()) == {"scene-v4", "board-v4"}


# ---------------------------------------------------------------- site
def test_site_pages_and_summary_match_inputs(built):
    out, s, ds, rn, md = built
    site_dir = DashboardDir(out)
    assert sorted(p.name for p in out.glob("*.html")) == PAGES
    assert json.loads(site_dir.summary.read_text())["annotations"] == json.loads(json.dumps(s["annotations"]))
    a = s["annotations"][ds.name]
    assert a["images"] == len(set(ds.annotations.column("image").to_pylist()))
    assert a["parts"] == ds.annotations.num_rows and a["invalid"] == ds.invalid.num_rows
    r = s["runs"][rn.name]
    assert (r["signs"], r["failures"], r["images"]) == (rn.signs.num_rows, rn.failures.num_rows, 16)
    z = s["sizing"][rn.name]
    assert z["truth_dataset"] == ds.name and z["matched"] == rn.signs.num_rows
    assert z["fail_safe_rate"] == pytest.approx(rn.signs.column("status").to_pylist().count("fallback") / rn.signs.num_rows)
    assert s["detectors"]["models"]["scene"]["versions"] == 4
    assert s["mistakes"][ds.name]["total"] > 0
    # every referenced image exists, is under the site and is a non-empty PNG / JPEG
    for page in PAGES:
        html = (out / page).read_text()
        assert "http://" not in html and "https://" not in html
        for src in __import__("re").findall(r'<img src="([^"]+)"', html):
            f = out / src
            assert f.is_file() and f.stat().st_size > 100 and out.resolve() in f.resolve().parents
    md_text = site.summary_markdown(s)
    assert f"| {ds.name} | {a['images']} | {a['parts']} | {a['invalid']} |" in md_text


def test_site_without_inputs_says_what_to_pass(tmp_path):
    s = site.build_site(tmp_path / "empty")
    assert sorted(p.name for p in (tmp_path / "empty").glob("*.html")) == PAGES
    assert "--datasets" in (tmp_path / "empty" / "index.html").read_text()
    assert "--runs" in (tmp_path / "empty" / "sizing.html").read_text()
    assert "--registry" in (tmp_path / "empty" / "detectors.html").read_text()
    assert "Nothing to show" in site.summary_markdown(s)


def test_site_without_images_or_truth(demo_dirs, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(demo_dirs["dataset"], root)
    shutil.rmtree(DatasetDir(root).images)
    DatasetDir(root).truth.unlink()
    ds = inputs.load_dataset(root)
    s = site.build_site(tmp_path / "site", [ds], [inputs.load_run(demo_dirs["run"])], None)
    assert "(image not available)" in (tmp_path / "site" / "mistakes.html").read_text()
    assert "No ground truth" in (tmp_path / "site" / "sizing.html").read_text()
    assert "matched" not in s["sizing"]["run"]
    assert not (tmp_path / "site" / "thumbs").exists()


# ---------------------------------------------------------------- headless Chromium
def _check(site_dir: Path, *args: str) -> dict:
    if shutil.which("node") is None or not Path("/usr/bin/chromium").exists():
        pytest.skip("needs node and /usr/bin/chromium (apt-get install chromium nodejs)")
    if not (REPO / "node_modules" / "playwright-core").is_dir():
        pytest.skip("needs playwright-core (npm install at the repository root)")
    env = {**os.environ, "PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD": "1"}
    p = subprocess.run(["node", str(CHECKER), str(site_dir), *args], capture_output=True, text=True, timeout=240,
                       cwd=REPO, env=env)
    assert p.returncode in (0, 1), p.stderr
    report = json.loads(p.stdout)
    assert report["ok"] == (p.returncode == 0)
    return report


def test_chromium_every_page_loads_and_renders(built, tmp_path):
    out = built[0]
    report = _check(out, "--shots", str(tmp_path / "shots"))
    by_page = {p["page"]: p for p in report["pages"]}
    assert sorted(by_page) == PAGES
    for name, p in by_page.items():
        assert p["ok"], p
        assert p["errors"] == [] and p["external"] == [] and p["broken"] == [] and p["badLinks"] == []
        shot = Path(p["screenshot"])
        assert shot.stat().st_size > 5000, shot
    for name in ("annotations.html", "detectors.html", "mistakes.html", "sizing.html", "runs.html"):
        assert by_page[name]["images"] >= 3 and by_page[name]["minWidth"] > 0, by_page[name]


def _break_missing_image(d: Path) -> str:
    victim = sorted((d / "thumbs").glob("*.jpg"))[0]
    victim.unlink()
    page = next(p for p in PAGES if victim.name in (d / p).read_text())
    return page


def _inject(d: Path, page: str, snippet: str) -> str:
    f = d / page
    f.write_text(f.read_text().replace("</main>", snippet + "</main>"))
    return page


@pytest.mark.parametrize("breaker, field", [
    (_break_missing_image, "broken"),
    (lambda d: _inject(d, "index.html", "<script>noSuchFunction();</script>"), "errors"),
    (lambda d: _inject(d, "runs.html", '<img src="http://198.51.100.1/x.png">'), "external"),
    (lambda d: _inject(d, "sizing.html", '<a href="nowhere.html">x</a>'), "badLinks"),
    (lambda d: _inject(d, "annotations.html", '<img src="img/empty.png">') if
     (d / "img" / "empty.png").write_bytes(b"") is not None else "", "broken"),
], ids=["missing-thumbnail", "script-error", "external-url", "dead-link", "empty-image"])
def test_chromium_check_catches_breakage(built, tmp_path, breaker, field):
    d = tmp_path / "site"
    shutil.copytree(built[0], d)
    page = breaker(d)
    report = _check(d, "--only", page)
    p = report["pages"][0]
    assert not report["ok"] and not p["ok"]
    assert p[field], p


# ---------------------------------------------------------------- detections from a detector
def test_observation_rows_map_board_parts_to_image():
    board = Observation("board", np.array([[100, 50], [300, 50], [300, 150], [100, 150]], float), "image", 0.9,
                        "detected", "s-board", {"box": [100.0, 50.0, 300.0, 150.0]})
    arrow = Observation("arrow", np.array([[0.5, 0.5], [1, 0.5], [1, 1], [0.5, 1]], float), "board", 0.8, "detected",
                        "s-arrow-0", {})
    rows = detections.observation_rows("a.jpg", [SignObservation("s", board, [arrow], 400, 300)], "m1")
    t = schema.to_table(rows, "detections")
    r = {x["det_id"]: x for x in t.to_pylist()}
    assert r["s-board"]["stage"] == "scene" and r["s-arrow-0"]["stage"] == "board"
    assert [r["s-arrow-0"][k] for k in ("x1", "y1", "x2", "y2")] == pytest.approx([200, 100, 300, 150])
    assert {x["frame"] for x in r.values()} == {"image"}


def test_detect_images_skips_unreadable(tmp_path):
    import cv2

    (tmp_path / "ok.jpg").write_bytes(cv2.imencode(".jpg", np.zeros((20, 20, 3), np.uint8))[1].tobytes())
    board = Observation("board", np.array([[1, 1], [9, 1], [9, 9], [1, 9]], float), "image", 0.9, "detected", "b", {})
    t, problems = detections.detect_images(["ok.jpg", "missing.jpg", "../escape.jpg"], tmp_path,
                                           lambda img: [SignObservation("s", board, [], 20, 20)])
    assert t.column("image").to_pylist() == ["ok.jpg"]
    assert len(problems) == 2 and "missing.jpg" in problems[0] and "escape" in problems[1]


# ---------------------------------------------------------------- flow and CLI
def test_dashboard_flow_publishes_summary(prefect_harness, demo_dirs, tmp_path):
    from prefect.artifacts import Artifact

    from flows.dashboard import dashboard_flow

    s = dashboard_flow(out=str(tmp_path / "site"), runs=[str(demo_dirs["run"])], datasets=[str(demo_dirs["dataset"])],
                       registry=str(demo_dirs["models"]))
    assert (tmp_path / "site" / "index.html").is_file() and s["sizing"]["run"]["matched"] > 0
    art = Artifact.get("dashboard-summary")
    assert art is not None and "## Sizing" in art.data and str(s["annotations"]["dataset"]["parts"]) in art.data


@pytest.mark.parametrize("args, code, message", [
    (["--datasets", "{tmp}/nope"], 2, "no such folder"),
    (["--runs", "{tmp}/gone", "--datasets", "{tmp}/nope"], 2, "gone"),
    ([], 0, ""),
], ids=["missing-dataset", "missing-run-and-dataset", "nothing-given"])
def test_cli_dashboard(prefect_harness, tmp_path, capsys, args, code, message):
    from signscale.cli import main

    out = tmp_path / "site"
    rc = main(["dashboard", "--out", str(out), *[a.format(tmp=tmp_path) for a in args]])
    assert rc == code
    err = capsys.readouterr().err
    assert message in err
    assert (out / "index.html").is_file() == (code == 0)


def test_dashboard_caches_its_detections_in_its_own_folder_keyed_by_photos_and_models(
        prefect_harness, demo_dirs, shipped_models, tmp_path, monkeypatch):
    # before, the table was written into the dataset folder (outside --out) and read back
    # however the photos or models had changed since
    import shutil

    from flows.dashboard import dashboard_flow
    from signscale.report import detections as det_mod

    ds = tmp_path / "dataset"
    shutil.copytree(demo_dirs["dataset"], ds)
    DatasetDir(ds).detections.unlink()
    before = sorted(p.relative_to(ds) for p in ds.rglob("*"))
    site_dir = tmp_path / "site"
    dashboard_flow(out=str(site_dir), datasets=[str(ds)], registry=str(shipped_models))
    assert sorted(p.relative_to(ds) for p in ds.rglob("*")) == before  # nothing written into the dataset
    (cached,) = (site_dir / "cache").glob("detections-*.parquet")

    def no_detector(models_dir):
        raise RuntimeError("the detector ran")

    monkeypatch.setattr(det_mod, "onnx_predictor", no_detector)
    s = dashboard_flow(out=str(site_dir), datasets=[str(ds)], registry=str(shipped_models))
    assert not any("the detector ran" in p for p in s.get("problems", []) + _dataset_problems(s))
    photo = sorted(p for p in (ds / "images").rglob("*") if p.is_file())[0]
    photo.write_bytes(photo.read_bytes())  # rewritten: another stamp, so another key
    s = dashboard_flow(out=str(site_dir), datasets=[str(ds)], registry=str(shipped_models))
    assert any("the detector ran" in p for p in s.get("problems", []) + _dataset_problems(s))


def _dataset_problems(summary: dict) -> list[str]:
    found = []

    def walk(v):
        if isinstance(v, dict):
            for k, x in v.items():
                if k == "problems" and isinstance(x, list):
                    found.extend(map(str, x))
                else:
                    walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(summary)
    return found
