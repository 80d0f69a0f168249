"""The convert flow / CLI end to end, whole-run errors, label maps."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

import annot_fixtures as fx
from signscale import schema
from signscale.annotate import convert as cv
from signscale.annotate import native
from signscale.annotate.labels import LabelMap, LabelMapError, normalise
from signscale.workspace import DatasetDir


def _cvat_folder(tmp_path):
    spec = fx.good_spec()
    spec[0]["shapes"].append(fx.shape("x", "guide post", [[20, 100], [30, 100], [30, 230], [20, 230]]))
    spec[0]["shapes"].append(fx.shape("t", "tree", [[0, 0], [9, 0], [9, 9], [0, 9]]))
    spec[0]["shapes"].append(fx.shape("bad", "arrow", [[120, 60], [140, 60], [130, 70]]))
    root = tmp_path / "src"
    fx.paint_all(root / "imgs", spec)
    fx.write_format("cvat", spec, root)
    (root / "zz_broken.xml").write_text("<annotations><image", encoding="utf-8")
    lm = tmp_path / "labels.json"
    lm.write_text(json.dumps({"guide post": "column", "tree": None}))
    return root, lm


def test_convert_flow_end_to_end(prefect_harness, tmp_path):
    from prefect.artifacts import Artifact

    from flows.convert_annotations import convert_flow

    src, lm = _cvat_folder(tmp_path)
    out = tmp_path / "out"
    report = convert_flow(src=str(src), fmt="cvat", out=str(out), images=str(src / "imgs"), label_map=str(lm))
    assert report["valid_parts"] == 5 and report["per_class"]["column"] == 2
    assert sorted((i["error"], i["part_id"]) for i in report["invalid"]) == [("malformed_file", None),
                                                                              ("vertex_count", "p6")]
    assert set(report["invalid"][0]) == {"file", "image", "part_id", "error", "message"}
    assert report["ignored_labels"] == {"tree": 1}
    ds = DatasetDir(out)
    assert json.loads(ds.report.read_text()) == json.loads(json.dumps(report))
    back = native.load(ds.annotations)
    assert back.n_parts() == 5 and (ds.images / "scene_a.jpg").is_file()
    assert schema.read_table(ds.annotations_table, "annotations").num_rows == 5
    assert schema.read_table(ds.invalid, "invalid").num_rows == 2
    for d in (ds.yolo_scene, ds.yolo_scene_pose, ds.yolo_board):
        assert (d / "data.yaml").is_file()
    art = Artifact.get("convert-report")
    assert art is not None and "vertex_count" in art.data and "malformed_file" in art.data


def test_cli_convert_native_dataset_folder(prefect_harness, tmp_path, capsys):
    from signscale.cli import main

    src, _ = _cvat_folder(tmp_path)
    first = cv.convert(src, "cvat", tmp_path / "ds", images=src / "imgs", label_map={"guide post": "column"})
    # the written dataset folder is itself a native source; images default to that folder
    rc = main(["convert", str(tmp_path / "ds"), "--from", "native", "--out", str(tmp_path / "again")])
    assert rc == 0, capsys.readouterr().err
    again = json.loads(DatasetDir(tmp_path / "again").report.read_text())
    assert again["valid_parts"] == first["valid_parts"] == 5 and again["invalid"] == []
    assert capsys.readouterr().out.strip() == (f"{again['images']} image(s), 5 valid part(s), 0 invalid item(s); "
                                               f"report: {tmp_path / 'again' / 'convert_report.json'}")
    rc = main(["convert", str(tmp_path / "nothing"), "--from", "coco", "--out", str(tmp_path / "x")])
    assert rc != 0 and "does not exist" in capsys.readouterr().err


def test_cli_convert_says_why_it_fails(prefect_harness, tmp_path, capsys):
    from signscale.cli import main

    src = tmp_path / "allbad"
    src.mkdir()
    (src / "annotations.json").write_text(json.dumps({"format": "signscale-native", "version": 1,
                                                      "images": [{"image": "missing.jpg", "parts": []}]}))
    assert main(["convert", str(src), "--from", "native", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("signscale convert: nothing valid to convert: 0 image(s), 0 valid part(s), "
                              "1 invalid item(s) (image_missing 1)")
    (tmp_path / "afile").write_text("x")  # a file as --out: refused before anything is read
    assert main(["convert", str(tmp_path / "nowhere"), "--from", "native", "--out", str(tmp_path / "afile")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("signscale convert: NotADirectoryError: --out ") and "is a file" in err


def test_convert_native_in_place(tmp_path):
    src, _ = _cvat_folder(tmp_path)
    cv.convert(src, "cvat", tmp_path / "ds", images=src / "imgs")
    before = (tmp_path / "ds" / "images" / "scene_a.jpg").stat().st_ino
    rep = cv.convert(tmp_path / "ds", "native", tmp_path / "ds")
    assert rep["invalid"] == [] and rep["valid_parts"] == 4
    assert (tmp_path / "ds" / "images" / "scene_a.jpg").stat().st_ino == before



def test_converting_in_place_never_replaces_the_source_annotations(tmp_path):
    # before, the in-place conversion rewrote annotations.json with the valid parts only: the
    # invalid ones, the annotator's to fix, were gone for good
    src, _ = _cvat_folder(tmp_path)
    cv.convert(src, "cvat", tmp_path / "ds", images=src / "imgs")
    ann = tmp_path / "ds" / "annotations.json"
    doc = json.loads(ann.read_text())
    part = doc["images"][0]["parts"][0]
    doc["images"][0]["parts"].append({**part, "id": "broken", "quad": part["quad"][:3]})  # 3 points
    ann.write_text(json.dumps(doc))
    before = ann.read_bytes()
    rep = cv.convert(tmp_path / "ds", "native", tmp_path / "ds")
    assert ann.read_bytes() == before and rep["outputs"]["annotations_kept"] is True
    assert [i["part_id"] for i in rep["invalid"]] == ["broken"] and rep["valid_parts"] == 4
    assert any("kept as it is" in n for n in rep["notes"])
    assert len(pq.read_table(tmp_path / "ds" / "annotations.parquet")) == 4
    other = cv.convert(tmp_path / "ds", "native", tmp_path / "copy")  # elsewhere: the valid set is written
    assert other["outputs"]["annotations_kept"] is False
    assert "broken" not in (tmp_path / "copy" / "annotations.json").read_text()


@pytest.mark.parametrize("kwargs,match", [
    ({"fmt": "yolo"}, "unknown format"),
    ({"src": "missing"}, "does not exist"),
    ({"src": "empty"}, "no cvat annotation files"),
    ({"images": "missing-images"}, "is not a folder"),
    ({"label_map": {"sign": "signboard"}}, "not a part class"),
    ({"label_map": "bad-map"}, "malformed JSON"),
    ({"label_map": "deep-map"}, "nested too deep"),
], ids=["unknown-format", "missing-src", "no-files", "missing-images", "bad-class-in-map", "bad-map-json",
        "deep-map"])
def test_whole_run_errors(kwargs, match, tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad-map").write_text("{oops")
    (tmp_path / "deep-map").write_text('{"a": ' + "[" * 100000 + "]" * 100000 + "}")  # a RecursionError before
    args = {"src": str(tmp_path / "empty"), "fmt": "cvat", "out": str(tmp_path / "out")}
    for k, v in kwargs.items():
        args[k] = str(tmp_path / v) if k in ("src", "images") or (k == "label_map" and isinstance(v, str)) else v
    with pytest.raises(cv.ConvertError, match=match):
        cv.convert(**args)


@pytest.mark.parametrize("label,expected", [
    ("Sign Board", "board"), ("sign_board", "board"), ("SIGN-BOARD", "board"), ("support column", "column"),
    ("Pole", "column"), ("arrow", "arrow"), ("Route Number", "route_shield"), ("text", "text_line"),
    ("text_line", "text_line"), ("sub panel", "sub_panel"), ("beam", "arm"), ("zebra", "zebra"),
], ids=lambda v: str(v).replace(" ", "_"))
def test_default_label_map(label, expected):
    assert LabelMap().resolve(label) == expected


def test_label_map_overrides_and_ignore(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"Pole": "arm", "Car": None}))
    lm = LabelMap.from_file(p)
    assert lm.resolve("pole") == "arm" and lm.resolve("car") is None and lm.ignored("CAR")
    assert lm.resolve("sign board") == "board" and normalise("  A__b -c ") == "a b c"
    with pytest.raises(LabelMapError, match="'x' maps to 'y'"):
        LabelMap({"x": "y"})


def test_a_rerun_removes_what_a_killed_conversion_left_half_written(tmp_path):
    """A conversion killed between a temporary's creation and its rename leaves the temporary;
    the rerun removes it (deterministic counterpart of the SIGKILL test in tests/reliability)."""
    import subprocess
    import sys

    src, _ = _cvat_folder(tmp_path)
    out = tmp_path / "ds"
    cv.convert(src, "cvat", out, images=src / "imgs")
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    left = [out / f".invalid.parquet.{proc.pid}.ab12_c.tmp", out / f".convert_report.json.{proc.pid}.x.tmp",
            out / "images" / f".scene_a.jpg.{proc.pid}.y.tmp"]
    for p in left:
        p.write_bytes(b"half a file")
    cv.convert(src, "cvat", out, images=src / "imgs")
    assert [p for p in left if p.exists()] == []
    assert not [p for p in out.rglob(".*") if ".tmp" in p.name]


def _labelme_beside_images(proj):
    """LabelMe's usual layout: ``proj/annotations/a.json`` naming ``../images/a.jpg``; returns
    ``(proj, spec, the JSON document)``."""
    spec = fx.good_spec("a.jpg")
    fx.paint_all(proj / "images", spec)
    (proj / "annotations").mkdir()
    doc = json.loads(fx.labelme_doc(spec[0]))
    (proj / "annotations" / "a.json").write_text(json.dumps({**doc, "imagePath": "../images/a.jpg"}))
    return proj, spec, doc


def test_labelme_image_paths_are_relative_to_their_json_also_under_images(tmp_path):
    # LabelMe's separate annotations/ and images/ folders (imagePath ../images/a.jpg) were refused
    # as escaping src; with --images, a JSON in sub/ named the top-level photo of the same name
    # (so suggest → convert put sub/x.jpg's predictions on x.jpg)
    src, spec, doc = _labelme_beside_images(tmp_path / "lm")
    rep = cv.convert(src, "labelme", tmp_path / "o1")
    (first,) = json.loads((tmp_path / "o1" / "annotations.json").read_text())["images"]
    assert rep["invalid"] == [] and first["image"] == "images/a.jpg" and len(first["parts"]) > 1
    tree, imgs = tmp_path / "sugg", tmp_path / "imgs"
    fx.paint_all(imgs, spec)
    fx.paint_all(imgs / "sub", fx.good_spec("a.jpg"))
    (tree / "sub").mkdir(parents=True)
    (tree / "a.json").write_text(json.dumps({**doc, "imagePath": "a.jpg"}))
    (tree / "sub" / "a.json").write_text(json.dumps({**doc, "imagePath": "a.jpg", "shapes": doc["shapes"][:1]}))
    rep = cv.convert(tree, "labelme", tmp_path / "o2", images=imgs)
    assert rep["invalid"] == []
    got = {im["image"]: len(im["parts"]) for im in json.loads((tmp_path / "o2" / "annotations.json").read_text())["images"]}
    assert got == {"a.jpg": len(first["parts"]), "sub/a.jpg": 1}


def test_an_annotation_file_linked_from_outside_src_is_not_read(tmp_path):
    src, _ = _cvat_folder(tmp_path)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (src / "export.xml").rename(outside / "secret.xml")
    (src / "export.xml").symlink_to(outside / "secret.xml")
    rep = cv.convert(src, "cvat", tmp_path / "ds", images=src / "imgs")
    assert rep["valid_parts"] == 0
    refused = [i for i in rep["invalid"] if i["file"].endswith("export.xml")]
    assert [i["error"] for i in refused] == ["malformed_file"] and "outside" in refused[0]["message"]


def test_a_native_images_root_leaving_its_folder_is_named(tmp_path):
    ann = tmp_path / "ann"
    ann.mkdir()
    (ann / "annotations.json").write_text(json.dumps({"format": "signscale-native", "version": 1,
                                                      "meta": {"images_root": "../pics"},
                                                      "images": [{"image": "a.jpg", "parts": []}]}))
    rep = cv.convert(ann, "native", tmp_path / "ds")
    assert rep["invalid"][0]["error"] == "unsafe_path" and "meta.images_root '../pics'" in rep["invalid"][0]["message"]
    assert rep["invalid"][1]["error"] == "image_missing"


def test_images_without_parts_are_counted_and_noted(tmp_path):
    src, _ = _cvat_folder(tmp_path)
    cv.convert(src, "cvat", tmp_path / "ds", images=src / "imgs")
    ann = tmp_path / "ds" / "annotations.json"
    doc = json.loads(ann.read_text())
    doc["images"][0]["parts"] = []  # a photo whose shapes were never drawn
    ann.write_text(json.dumps(doc))
    rep = cv.convert(tmp_path / "ds", "native", tmp_path / "again")
    assert rep["images_without_parts"] == 1 == rep["images"]
    assert any(n.startswith("1 image(s) have no parts and train as photos without signs") for n in rep["notes"])


def test_a_name_that_goes_out_and_comes_back_into_the_image_folder_is_read(tmp_path):
    # convert proj/annotations --images proj/images, imagePath ../images/a.jpg: refused for a
    # while in session 28 by a lexical check; the file decides, the image is kept as a.jpg
    proj, _, doc = _labelme_beside_images(tmp_path / "proj")
    rep = cv.convert(proj / "annotations", "labelme", tmp_path / "o", images=proj / "images")
    assert rep["invalid"] == [] and rep["images"] == 1
    assert [im["image"] for im in json.loads((tmp_path / "o" / "annotations.json").read_text())["images"]] == ["a.jpg"]
    # through a link inside the folder: lnk -> deep/er, lnk/../../a.jpg is a.jpg (the writer stopped on it)
    (proj / "images" / "deep" / "er").mkdir(parents=True)
    (proj / "images" / "lnk").symlink_to(proj / "images" / "deep" / "er")
    (proj / "annotations" / "a.json").write_text(json.dumps({**doc, "imagePath": "../images/lnk/../../a.jpg"}))
    rep = cv.convert(proj / "annotations", "labelme", tmp_path / "o2", images=proj / "images")
    assert rep["invalid"] == [] and (tmp_path / "o2" / "images" / "a.jpg").is_file()
