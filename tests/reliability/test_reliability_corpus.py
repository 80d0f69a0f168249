"""The whole bad-input corpus (make_corpus.py) through every flow, mixed with good inputs.

For each flow three things are checked: every bad item has its specific error (stage, item,
reason) in the failure table, or the run stops with one clear reason for whole-run inputs;
every good (or odd-but-valid) item of the same batch is still processed, with the result it
gets without bad neighbours; nothing written earlier is lost or corrupted.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from rel_helpers import SIGNSCALE, cli_env, snapshot

from signscale import schema

REQUIRED_KINDS = [
    "image/empty_jpg", "image/truncated_jpg", "image/truncated_png", "image/png_named", "image/not_an_image_jpg",
    "image/huge_20000_png", "image/tiny_1x1_png", "image/sixteen_bit", "image/grayscale", "image/rgba", "image/cmyk",
    "image/exif_rotated", "image/animated", "image/directory_named_jpg", "image/loop_symlink",
    "annotation/native/malformed_json", "annotation/cvat/malformed_xml", "annotation/cvat/xml_entity_bomb",
    "annotation/coco/vertex_count_3", "annotation/coco/vertex_count_5", "annotation/labelme/self_intersecting",
    "annotation/labelstudio/nan_coordinate", "annotation/native/inf_coordinate", "annotation/cvat/far_outside",
    "annotation/native/unknown_class", "annotation/native/duplicate_id", "annotation/labelme/missing_image",
    "annotation/native/enormous_file",
    "catalog/design_missing_column", "catalog/design_wrong_type", "catalog/design_negative_size",
    "catalog/design_duplicate_id",
    "camera/row_for_missing_image", "camera/cam_zero_focal", "camera/cam_negative_focal",
    "path/native/path_traversal", "path/cvat/absolute_path", "path/registry_row_traversal",
]


def _cases(manifest, flow=None, expect=None):
    return [c for c in manifest if (flow is None or c["flow"] == flow) and (expect is None or c["expect"] == expect)]


def _rows_by_image(path: Path, name: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in schema.read_table(path, name).to_pylist():
        out.setdefault(r["image"], []).append(r)
    return out


def _sign_rows(run: Path, images: set[str]) -> list[tuple]:
    drop = {"basis_detail"}  # JSON text: compared through the other columns
    rows = [r for r in pq.read_table(run / "signs.parquet").to_pylist() if r["image"] in images]
    return sorted(tuple(sorted((k, str(v)) for k, v in r.items() if k not in drop)) for r in rows)


def _processed_images(run: Path) -> set[str]:
    done = set()
    for m in (run / ".batches").glob("*.done.json"):
        done.update(json.loads(m.read_text())["images"])
    return done


def test_corpus_covers_the_required_kinds(corpus):
    root, manifest = corpus
    kinds = {c["kind"] for c in manifest}
    assert len(kinds) == len(manifest) >= 30
    assert not [k for k in REQUIRED_KINDS if k not in kinds]
    on_disk = json.loads((root / "manifest.json").read_text())
    assert [c["kind"] for c in on_disk] == [c["kind"] for c in manifest]
    for c in manifest:
        assert c["expect"] in ("failure", "run_error", "ignored", "valid"), c
        if c["expect"] == "failure" and c["flow"].startswith(("build", "convert")):
            assert c["stage"] and c["error"], c


# ------------------------------------------------------------------ build
@pytest.fixture(scope="module")
def build_runs(corpus, build_models, prefect_harness, tmp_path_factory):
    """Three builds: an earlier run over two good images, then the whole corpus folder (with the
    camera file) into the SAME output folder, and a reference run of the good and odd-but-valid
    images alone."""
    from flows.build_assets import build

    root, manifest = corpus
    images = root / "build" / "images"
    out = tmp_path_factory.mktemp("build") / "out"
    earlier_in = tmp_path_factory.mktemp("earlier")
    for name in ("good_00.jpg", "good_01.jpg"):
        shutil.copy2(images / name, earlier_in / name)
    # the same camera file as the corpus run: an image's camera row is part of its settings, and an
    # image done with another row would rightly be redone (tests/build/test_run.py)
    earlier_report = build(str(earlier_in), str(out), camera=str(root / "build" / "cameras.csv"),
                           model=str(build_models), workers=1, batch_size=4)
    earlier = {"snapshot": snapshot(out), "signs": _sign_rows(out, {"good_00.jpg", "good_01.jpg"}),
               "report": earlier_report}
    report = build(str(images), str(out), camera=str(root / "build" / "cameras.csv"), model=str(build_models),
                   workers=2, batch_size=4)
    ref_in = tmp_path_factory.mktemp("ref")
    valid = [c["item"] for c in _cases(manifest, "build", "valid")]
    for name in valid:
        shutil.copy2(images / name, ref_in / name)
    ref = tmp_path_factory.mktemp("refout") / "out"
    build(str(ref_in), str(ref), model=str(build_models), workers=1, batch_size=4)
    return {"out": out, "report": report, "earlier": earlier, "ref": ref, "valid": set(valid)}


def test_build_bad_images_and_camera_rows_are_specific_failure_rows(build_runs, corpus):
    _, manifest = corpus
    fails = _rows_by_image(build_runs["out"] / "failures.parquet", "failures")
    expected = _cases(manifest, "build", "failure") + _cases(manifest, "build-camera", "failure")
    assert len(expected) >= 12
    problems = []
    for c in expected:
        rows = fails.get(c["item"], [])
        if len(rows) != 1:
            problems.append(f"{c['kind']}: {len(rows)} failure rows, want 1")
            continue
        r = rows[0]
        if (r["stage"], r["error"]) != (c["stage"], c["error"]):
            problems.append(f"{c['kind']}: got {r['stage']}/{r['error']}, want {c['stage']}/{c['error']}")
        if c["item"] not in r["message"] or (c["reason"] and c["reason"].lower() not in r["message"].lower()):
            problems.append(f"{c['kind']}: message {r['message']!r} must name the item and say {c['reason']!r}")
        if len(r["message"].splitlines()) != 1:
            problems.append(f"{c['kind']}: message is not one line")
    unexpected = sorted(set(fails) - {c["item"] for c in expected})
    assert not problems, problems
    assert not unexpected, f"failure rows for inputs that should have been processed: {unexpected}"


def test_build_good_and_odd_images_are_processed_like_without_bad_neighbours(build_runs):
    out, ref, valid = build_runs["out"], build_runs["ref"], build_runs["valid"]
    assert len(valid) >= 10
    assert valid <= _processed_images(out) | {"good_00.jpg", "good_01.jpg"}  # those two: committed earlier
    assert valid <= _processed_images(ref)
    assert _sign_rows(out, valid) == _sign_rows(ref, valid)
    assert not schema.read_table(ref / "failures.parquet", "failures").num_rows


def test_build_keeps_what_an_earlier_run_wrote(build_runs):
    out, earlier = build_runs["out"], build_runs["earlier"]
    now = snapshot(out)
    kept = {k: v for k, v in earlier["snapshot"].items() if k.startswith((".batches/", "assets/"))}
    assert kept, "the earlier run committed nothing"
    changed = sorted(k for k, v in kept.items() if now.get(k) != v)
    assert not changed, f"earlier batches/assets changed or lost: {changed}"
    assert _sign_rows(out, {"good_00.jpg", "good_01.jpg"}) == earlier["signs"]
    for name in ("signs", "parts", "failures", "signals"):
        schema.read_table(out / f"{name}.parquet", name)  # readable and valid
    assert not [p for p in out.rglob("*.tmp")]
    assert build_runs["report"]["skipped"] == earlier["report"]["images"]


def test_build_reports_camera_rows_that_match_no_image(build_runs, corpus):
    _, manifest = corpus
    ignored = sorted(c["item"] for c in _cases(manifest, "build-camera", "ignored"))
    assert ignored and build_runs["report"]["camera_rows_unmatched"] == ignored


@pytest.mark.parametrize("flow", ["build-camera-file", "build-models"])
def test_build_whole_run_inputs_stop_the_run_before_any_write(flow, build_runs, corpus, build_models):
    from flows.build_assets import build

    root, manifest = corpus
    out = build_runs["out"]
    before = snapshot(out)
    cases = _cases(manifest, flow, "run_error")
    assert cases
    for c in cases:
        kw = {"camera": str(root / c["item"]), "model": str(build_models)} if flow == "build-camera-file" \
            else {"model": str(root / c["item"])}
        with pytest.raises(Exception) as ei:
            build(str(root / "build" / "images"), str(out), workers=1, **kw)
        assert type(ei.value).__name__ == c["error"], (c["kind"], ei.value)
        assert c["reason"].lower() in str(ei.value).lower(), (c["kind"], str(ei.value))
        assert snapshot(out) == before, f"{c['kind']}: the output folder changed"


def test_cli_whole_run_error_is_one_line_and_nonzero(corpus, build_models, prefect_api_url, tmp_path):
    root, _ = corpus
    out = tmp_path / "never-written"
    r = subprocess.run(SIGNSCALE + ["build", str(root / "build" / "images"), "--out", str(out), "--model",
                                    str(build_models), "--camera", str(root / "build/camera_files/missing_columns.csv")],
                       env=cli_env(prefect_api_url), capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "missing column" in lines[0] and "CameraFileError" in lines[0], r.stderr[-2000:]
    assert not out.exists()


# ------------------------------------------------------------------ conversion
@pytest.mark.parametrize("fmt", ["native", "cvat", "labelstudio", "labelme", "coco"])
def test_convert_corpus(fmt, corpus, prefect_harness, tmp_path):
    from flows.convert_annotations import convert_flow

    root, manifest = corpus
    flow = f"convert:{fmt}"
    out = tmp_path / "ds"
    report = convert_flow(src=str(root / "convert" / fmt), fmt=fmt, out=str(out))
    invalid = schema.read_table(out / "invalid.parquet", "invalid").to_pylist()
    assert invalid == report["invalid"]
    problems = []
    expected = _cases(manifest, flow, "failure")
    for c in expected:
        hits = [i for i in invalid if Path(i["file"]).name == c["item"] and i["error"] == c["error"]
                and i["image"] == c["image"] and i["part_id"] == c["part_id"]]
        if len(hits) != 1:
            mine = [(i["error"], i["image"], i["part_id"]) for i in invalid if Path(i["file"]).name == c["item"]]
            problems.append(f"{c['kind']}: want one {c['error']} for {c['image']!r}/{c['part_id']!r}, got {mine}")
        elif c["reason"] and c["reason"].lower() not in hits[0]["message"].lower():
            problems.append(f"{c['kind']}: message {hits[0]['message']!r} lacks {c['reason']!r}")
    files_expected = {c["item"] for c in expected}
    unexpected = [i for i in invalid if Path(i["file"]).name not in files_expected]
    assert not problems, problems
    assert not unexpected, unexpected
    # good parts of every file, bad files included, are converted: each valid image keeps its board/column
    parts = schema.read_table(out / "annotations.parquet", "annotations").to_pylist()
    by_image: dict[str, set[str]] = {}
    for p in parts:
        by_image.setdefault(p["image"], set()).add(p["part"])
    for c in _cases(manifest, flow, "valid"):
        assert "board" in by_image.get(c["image"], set()), c["kind"]
    for c in expected:
        if c["part_id"] is not None and c["error"] != "duplicate_id":  # the file's other part (a column) survives
            assert by_image.get(c["image"]) == {"column"}, (c["kind"], by_image.get(c["image"]))
    assert not any("secret" in im for im in by_image), "an image outside the folder was converted"
    assert not (out / "images" / "secret.jpg").exists()
    assert {p.name for p in (out / "images").iterdir()} == set(by_image)
    json.loads((out / "annotations.json").read_text())
    assert report["valid_parts"] == len(parts)


def test_convert_that_cannot_start_leaves_an_earlier_dataset_untouched(corpus, prefect_harness, tmp_path):
    from flows.convert_annotations import convert_flow
    from signscale.annotate.convert import ConvertError

    root, _ = corpus
    out = tmp_path / "ds"
    convert_flow(src=str(root / "convert" / "coco"), fmt="coco", out=str(out))
    before = snapshot(out)
    bad_map = tmp_path / "labels.json"
    bad_map.write_text("{not json")
    for kw in ({"label_map": str(bad_map)}, {"fmt": "yolo"}):
        args = {"src": str(root / "convert" / "coco"), "fmt": "coco", "out": str(out), **kw}
        with pytest.raises(ConvertError):
            convert_flow(**args)
    with pytest.raises(ConvertError, match="does not exist"):
        convert_flow(src=str(tmp_path / "nope"), fmt="coco", out=str(out))
    assert snapshot(out) == before


# ------------------------------------------------------------------ catalogs and registries
def test_catalog_corpus_names_line_column_and_reason(corpus):
    from flows.catalogs import catalog_validate
    from signscale.catalogs.validate import validate_catalog

    root, manifest = corpus
    cases = _cases(manifest, "catalog", "failure")
    assert len(cases) >= 6
    for c in cases:
        path = root / c["item"]
        probs = validate_catalog(path)
        assert probs, c["kind"]
        lines = catalog_validate(str(path))
        assert len(lines) == len(probs) and all(len(s.splitlines()) == 1 and path.name in s for s in lines)
        if c["line"] is not None:
            hit = [p for p in probs if p.line == c["line"] and (p.column == c["column"] or c["column"] in p.reason)]
            assert hit and c["reason"].lower() in str(hit[0]).lower(), (c["kind"], [str(p) for p in probs])
            # the other rows of the file are the bundled, valid ones: no problem is reported for them
            assert {p.line for p in probs} == {c["line"]}, (c["kind"], [str(p) for p in probs])
        elif c["column"] is not None:
            assert any(c["column"] in str(p) for p in probs), (c["kind"], [str(p) for p in probs])
        else:
            assert len(probs) == 1 and probs[0].line is None, (c["kind"], [str(p) for p in probs])


def test_registry_rows_cannot_name_files_outside(corpus):
    from signscale.detect.registry import Registry, RegistryError

    root, manifest = corpus
    cases = _cases(manifest, "registry", "run_error")
    reg = Registry(root / "manifests" / "registry_escape")
    before = snapshot(reg.root)["registry.parquet"]
    for c in cases:
        row = reg.get(c["image"])
        with pytest.raises(RegistryError, match=c["reason"]):
            reg.file(row)
        with pytest.raises(RegistryError):
            reg.promote(c["image"])
    assert snapshot(reg.root)["registry.parquet"] == before
    assert not (reg.root / "scene.onnx").exists()
