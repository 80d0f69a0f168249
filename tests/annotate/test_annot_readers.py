"""Readers per format, table-driven: a good scene plus one bad item per case, in each tool's shape."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import annot_fixtures as fx
from signscale.annotate import convert as cv
from signscale.annotate import cvat, labelstudio
from signscale.annotate.common import AnnotationFileError

FORMATS = ("cvat", "labelstudio", "labelme", "coco", "native")
INSIDE = [[160, 90], [170, 90], [170, 100], [160, 100]]  # inside the board


def _add_shape(spec, s):
    spec[0]["shapes"].append(s)
    return spec


def _add_image(spec, name, paint=False, data=None):
    spec.append({"name": name, "w": fx.W, "h": fx.H, "paint": paint, "data": data,
                 "shapes": [fx.shape("x1", "arrow", INSIDE)]})
    return spec


# case id → (spec mutation, expected error, level: "part" | "image"), formats it applies to
CASES = {
    "vertex_count_3": (lambda s: _add_shape(s, fx.shape("bad", "arrow", INSIDE[:3])), "vertex_count", "part"),
    "vertex_count_5": (lambda s: _add_shape(s, fx.shape("bad", "arrow", INSIDE + [[165, 101]])), "vertex_count",
                       "part"),
    "self_intersecting": (lambda s: _add_shape(s, fx.shape("bad", "arrow", [INSIDE[0], INSIDE[2], INSIDE[1],
                                                                             INSIDE[3]])), "self_intersecting", "part"),
    "zero_area": (lambda s: _add_shape(s, fx.shape("bad", "arrow", [[160, 90], [165, 95], [170, 100], [162, 92]])),
                  "zero_area", "part"),
    "out_of_bounds": (lambda s: _add_shape(s, fx.shape("bad", "pole", [[300, 100], [360, 100], [360, 200],
                                                                        [300, 200]])), "out_of_bounds", "part"),
    "non_finite": (lambda s: _add_shape(s, fx.shape("bad", "arrow", [[math.nan, 90]] + INSIDE[1:])), "non_finite",
                   "part"),
    "unknown_class": (lambda s: _add_shape(s, fx.shape("bad", "car wheel", INSIDE)), "unknown_class", "part"),
    "board_missing": (lambda s: _add_shape(s, fx.shape("bad", "arrow", [[10, 150], [30, 150], [30, 170],
                                                                         [10, 170]])), "board_missing", "part"),
    "duplicate_id": (lambda s: _add_shape(s, fx.shape("a1", "text", INSIDE)), "duplicate_id", "part"),
    "image_missing": (lambda s: _add_image(s, "not_there.jpg"), "image_missing", "image"),
    "unsafe_path": (lambda s: _add_image(s, "../escape.jpg"), "unsafe_path", "image"),
    "image_unreadable": (lambda s: _add_image(s, "broken.jpg", data=b"\xff\xd8\xff\xe0 not really a jpeg"),
                         "image_unreadable", "image"),
    "image_size_mismatch": (lambda s: _add_image(s, "small.jpg", paint=True) or s, "image_size_mismatch", "image"),
}
# ids exist only where the format carries them; CVAT and LabelMe number shapes themselves
NOT_FOR = {"duplicate_id": {"cvat", "labelme"}}
MATRIX = [(f, c) for c in CASES for f in FORMATS if f not in NOT_FOR.get(c, set())]


def _materialise(fmt, case, tmp_path):
    mutate, error, level = CASES[case]
    spec = mutate(fx.deep(fx.good_spec()))
    root = tmp_path / "src"
    fx.paint_all(root, [im for im in spec if ".." not in im["name"]])
    for im in spec:
        if im.get("data") is not None:
            (root / im["name"]).write_bytes(im["data"])
    if case == "image_size_mismatch":  # annotated 320×240, file is 64×48
        fx.paint_image(root / "small.jpg", {"w": 64, "h": 48, "shapes": []})
    if case == "duplicate_id" and fmt == "coco":
        spec[0]["shapes"][-1]["coco_id"] = fx.coco_ann_id(0, 2)
    src = fx.write_format(fmt, spec, root)
    return spec, src, error, level


def _run(fmt, src):
    sources = cv.plan(src, fmt)
    results = [cv.load_and_validate(s, fmt) for s in sources]
    from signscale.annotate.validate import merge_results

    return merge_results([r for r, _ in results])


@pytest.mark.parametrize("fmt,case", MATRIX, ids=[f"{f}-{c}" for f, c in MATRIX])
def test_bad_item_reported_good_items_kept(fmt, case, tmp_path):
    spec, src, error, level = _materialise(fmt, case, tmp_path)
    merged = _run(fmt, src)
    assert [i.error for i in merged.issues] == [error], [i.to_dict() for i in merged.issues]
    issue = merged.issues[0]
    if level == "part":
        k = len(spec[0]["shapes"]) - 1 if case != "duplicate_id" else 2
        assert issue.part_id == fx.expected_pid(fmt, 0, k, "bad" if case != "duplicate_id" else "a1")
        assert issue.image == "scene_a.jpg"
    else:  # Label Studio names uploads <8 hex>-<file>
        assert issue.part_id is None and issue.image.endswith(spec[1]["name"].lstrip("./"))
    assert issue.message and issue.file
    # every good part of the good scene goes through
    good = merged.valid.images[0]
    assert good.image == "scene_a.jpg"
    assert sorted(p.part for p in good.parts) == ["arrow", "board", "column", "text_line"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_good_scene_fields(fmt, tmp_path):
    spec = fx.good_spec()
    root = tmp_path / "src"
    fx.paint_all(root, spec)
    src = fx.write_format(fmt, spec, root)
    merged = _run(fmt, src)
    assert merged.issues == []
    im = merged.valid.images[0]
    assert (im.width, im.height) == (fx.W, fx.H)
    by = {p.part: p for p in im.parts}
    np.testing.assert_allclose(by["board"].quad, fx.BOARD, atol=1e-9)  # canonical order TL, TR, BR, BL
    np.testing.assert_allclose(by["column"].quad, [[150, 120], [160, 120], [160, 238], [150, 238]], atol=1e-9)
    assert by["column"].occluded and not by["board"].occluded
    assert float(by["board"].attributes["aspect"]) == 2.0
    # grouping: arrow/text inside the board get its id and sign; the column its sign
    assert by["arrow"].board_id == by["board"].part_id == by["text_line"].board_id
    assert by["arrow"].sign_id == by["board"].sign_id == by["column"].sign_id == by["text_line"].sign_id
    if fmt in ("cvat", "labelme", "native"):
        assert by["board"].sign_id == "g1"  # the tool's group id


@pytest.mark.parametrize("fmt,text", [
    ("cvat", "<annotations><image id='0' name='a.jpg'>"),
    ("cvat", "<?xml version='1.0'?><!DOCTYPE a [<!ENTITY x 'y'>]><annotations>&x;</annotations>"),
    ("cvat", "<root/>"),
    ("labelstudio", "[{\"data\": "),
    ("labelstudio", "{\"not\": \"tasks\"}"),
    ("labelme", "{\"shapes\": 3}"),
    ("coco", "{\"images\": []}"),
    ("native", "{\"format\": \"other\"}"),
    ("native", "\xff\xfe garbage"),
    ("labelstudio", "[{\"data\": {\"image\": \"a.jpg\"}, \"annotations\": 5}]"),
    ("coco", "{\"images\": 1, \"annotations\": []}"),
    ("labelstudio", "[{\"data\": {\"image\": \"a.jpg\"}, \"annotations\": true}]"),
    ("labelstudio", "[{\"data\": {\"image\": \"a.jpg\"}, \"annotations\": [{\"result\": 7}]}]"),
], ids=["cvat-truncated", "cvat-entity", "cvat-wrong-root", "ls-truncated", "ls-not-list", "labelme-no-shapes",
        "coco-no-annotations", "native-wrong-format", "native-garbage", "ls-annotations-not-list",
        "coco-images-not-list", "ls-annotations-true", "ls-result-not-list"])
def test_malformed_file_one_error_others_continue(fmt, text, tmp_path):
    spec = fx.good_spec()
    root = tmp_path / "src"
    fx.paint_all(root, spec)
    fx.write_format(fmt, spec, root, name="good")
    ext = ".xml" if fmt == "cvat" else ".json"
    bad = root / f"zz_bad{ext}"
    bad.write_text(text, encoding="utf-8")
    if fmt == "native":  # a native folder means annotations.json; give the files explicitly
        merged = merge_two(fmt, [root / "good.json", bad])
    else:
        merged = _run(fmt, root)
    assert [(i.error, i.file) for i in merged.issues] == [("malformed_file", str(bad))]
    assert str(bad) in merged.issues[0].message
    assert len(merged.valid.images) == 1 and len(merged.valid.images[0].parts) == 4


def merge_two(fmt, files):
    from signscale.annotate.validate import merge_results

    results = []
    for f in files:
        results += [cv.load_and_validate(s, fmt)[0] for s in cv.plan(f, fmt)]
    return merge_results(results)


@pytest.mark.parametrize("fmt", ["cvat", "labelme", "coco"])
def test_duplicate_image_across_entries(fmt, tmp_path):
    spec = fx.good_spec() + fx.good_spec()
    root = tmp_path / "src"
    fx.paint_all(root, spec[:1])
    fx.write_format(fmt, spec, root)
    merged = _run(fmt, root)
    assert [i.error for i in merged.issues] == ["duplicate_image"]
    assert len(merged.valid.images) == 1


@pytest.mark.parametrize("fmt,shapes,expect", [
    ("cvat", '<box label="board" xtl="100" ytl="50" xbr="200" ybr="100" rotation="90"/>',
     [[125, 25], [175, 25], [175, 125], [125, 125]]),
    ("cvat", '<box label="board" xtl="100" ytl="50" xbr="200" ybr="100" rotation="30"/>',
     fx.rotated([[100, 50], [200, 50], [200, 100], [100, 100]], 30, np.array([150, 75]))),
], ids=["cvat-box-rot90", "cvat-box-rot30"])
def test_cvat_rotated_box(fmt, shapes, expect):
    xml = f'<annotations><image id="0" name="a.jpg" width="320" height="240">{shapes}</image></annotations>'
    rr = cvat.loads(xml)
    from signscale.geometry.quad import order_corners

    np.testing.assert_allclose(order_corners(rr.annotations.images[0].parts[0].quad), order_corners(expect),
                               atol=1e-9)


@pytest.mark.parametrize("rotation", [0, 20], ids=["ls-rect", "ls-rect-rot20"])
def test_labelstudio_rectangle_percent_and_rotation(rotation):
    task = [{"data": {"image": "http://host/data/local-files/?d=imgs%2Fa.jpg"}, "annotations": [{"result": [
        {"id": "r", "type": "rectanglelabels", "original_width": 400, "original_height": 200, "image_rotation": 0,
         "value": {"x": 25, "y": 10, "width": 50, "height": 40, "rotation": rotation, "rectanglelabels": ["board"]}}]}]}]
    import json

    rr = labelstudio.loads(json.dumps(task))
    im = rr.annotations.images[0]
    assert im.image == "a.jpg" and (im.width, im.height) == (400, 200)
    expect = fx.rotated([[100, 20], [300, 20], [300, 100], [100, 100]], rotation, np.array([100, 20]))
    np.testing.assert_allclose(im.parts[0].quad, expect, atol=1e-9)


def test_ignored_labels_are_counted_not_invalid(tmp_path):
    spec = fx.good_spec()
    spec[0]["shapes"].append(fx.shape("car", "car", [[0, 0], [10, 0], [10, 10], [0, 10]]))
    root = tmp_path / "src"
    fx.paint_all(root, spec)
    src = fx.write_format("cvat", spec, root)
    from signscale.annotate.labels import LabelMap

    (s,) = cv.plan(src, "cvat")
    res, ignored = cv.load_and_validate(s, "cvat", LabelMap({"car": None}))
    assert res.issues == [] and ignored == {"car": 1}


def test_reader_rejects_huge_file(tmp_path, monkeypatch):
    from signscale.annotate import common

    p = tmp_path / "big.xml"
    p.write_text("<annotations>" + " " * 2000 + "</annotations>")
    monkeypatch.setattr(common, "MAX_FILE_BYTES", 1000)
    with pytest.raises(AnnotationFileError, match="larger than the limit"):
        cvat.read(p)


@pytest.mark.parametrize("text", ['[{"annotations": true}]', '[{"annotations": [{"result": 7}]}]',
                                  '[{"completions": {"id": 1}}]'])
def test_labelstudio_reader_raises_its_documented_error_on_a_bad_task_structure(text):
    """Found by the reliability property test: these raised TypeError from the reader itself."""
    with pytest.raises(AnnotationFileError, match="not a list"):
        labelstudio.loads(text, "doc")


@pytest.mark.parametrize("size", ["Infinity", "-Infinity", "NaN", "\"wide\""])
def test_native_image_size_that_is_no_integer_is_a_documented_error(size):
    """JSON Infinity as a width (found by the property test): an issue in the lenient reader,
    NativeFormatError in the strict one, never an OverflowError."""
    from signscale.annotate import native

    text = ('{"format": "signscale-native", "version": 1, "images": [{"image": "a.jpg", "width": %s, '
            '"height": 240, "parts": []}, {"image": "b.jpg", "width": 320, "height": 240, "parts": []}]}' % size)
    res = native.loads_result(text)
    assert [i.error for i in res.issues] == ["missing_size"] and [im.image for im in res.annotations.images] == ["b.jpg"]
    with pytest.raises(native.NativeFormatError, match="width/height must be integers"):
        native.loads(text)


def test_coco_category_given_twice_negative_bbox_and_missing_ids():
    # before: the last of two names of category 1 won (boards became columns), a negative bbox
    # was read as a flipped box, and a second annotation without an id was a "duplicate_id"
    doc = {"images": [{"id": 1, "file_name": "a.jpg", "width": 640, "height": 480}],
           "categories": [{"id": 1, "name": "sign board"}, {"id": 2, "name": "arrow"}, {"id": 1, "name": "column"},
                          {"id": 2, "name": "arrow"}],
           "annotations": [{"id": 5, "image_id": 1, "category_id": 1, "bbox": [10, 10, 100, 50]},
                           {"id": 6, "image_id": 1, "category_id": 2, "bbox": [300, 300, -20, -16]},
                           {"image_id": 1, "category_id": 2, "bbox": [20, 20, 10, 10]},
                           {"image_id": 1, "category_id": 2, "bbox": [40, 20, 10, 10]}]}
    from signscale.annotate import coco

    res = coco.loads(json.dumps(doc), "c.json")
    got = [(i.part_id, i.error) for i in res.issues]
    assert got == [("5", "unknown_class"), ("6", "bad_points")], [i.message for i in res.issues]
    assert "names two categories ('sign board', 'column')" in res.issues[0].message
    assert [p.part for p in res.annotations.images[0].parts] == ["arrow", "arrow"]


def test_cvat_video_tracks_flipped_boxes_and_unknown_elements_are_reported():
    # before, a video export converted to an empty dataset with no word, an unknown element was
    # dropped silently and a flipped box was read as a box
    xml = ('<annotations><version>1.1</version>'
           '<image id="0" name="a.jpg" width="640" height="480">'
           '<box label="sign board" xtl="10" ytl="10" xbr="100" ybr="60"/>'
           '<box label="arrow" xtl="210" ytl="10" xbr="205" ybr="60"/>'
           '<weird label="column" points="1,1;2,2;3,3;4,4"/></image>'
           '<track id="0" label="sign board"><box frame="0" xtl="1" ytl="1" xbr="9" ybr="9"/></track></annotations>')
    res = cvat.loads(xml, "v.xml")
    got = [(i.part_id, i.error) for i in res.issues]
    assert got == [(None, "unsupported_shape"), ("p1", "bad_points"), ("p2", "unsupported_shape")]
    assert "CVAT for video export" in res.issues[0].message and "<weird" in res.issues[2].message
    assert [p.part for p in res.annotations.images[0].parts] == ["board"]


def test_label_studio_tasks_never_annotated_are_left_out_not_read_as_negatives():
    tasks = [{"id": 1, "data": {"image": "/data/upload/1/a.jpg"}, "annotations": [{"was_cancelled": True, "result": []}]},
             {"id": 2, "data": {"image": "/data/upload/1/b.jpg"}, "annotations": []},
             {"id": 3, "data": {"image": "/data/upload/1/c.jpg"}, "annotations": [{"result": []}]}]
    res = labelstudio.loads(json.dumps(tasks), "t.json")
    assert [(i.image, i.error) for i in res.issues] == [("a.jpg", "not_annotated"), ("b.jpg", "not_annotated")]
    assert "cancelled" in res.issues[0].message and "has no annotation" in res.issues[1].message
    assert [im.image for im in res.annotations.images] == ["c.jpg"]  # annotated as holding no sign


@pytest.mark.parametrize("change, message", [
    ({"occluded": "false"}, "occluded must be true or false, got 'false'"),
    ({"id": None}, "part id None must be a non-empty string or an integer"),
    ({"id": ""}, "part id '' must be"),
])
def test_native_part_fields_are_read_strictly(change, message):
    # before, "occluded": "false" marked the part occluded and "id": null became the id "None"
    from signscale.annotate import native

    part = {"id": "c", "class": "column", "quad": [[10, 10], [20, 10], [20, 40], [10, 40]]}
    doc = {"format": "signscale-native", "version": 1,
           "images": [{"image": "a.jpg", "width": 64, "height": 48, "parts": [part, {**part, "id": "d", **change}]}]}
    res = native.loads_result(json.dumps(doc), "n.json")
    assert [(i.error, message in i.message) for i in res.issues] == [("bad_attribute", True)], res.issues
    assert [p.part_id for p in res.annotations.images[0].parts] == ["c"]  # the other part is kept


def test_native_occluded_takes_booleans_0_1_and_null():
    from signscale.annotate import native

    part = {"id": "c", "class": "column", "quad": [[10, 10], [20, 10], [20, 40], [10, 40]]}
    parts = [{**part, "id": str(k), "occluded": v} for k, v in enumerate([True, False, 0, 1, None])]
    doc = {"format": "signscale-native", "version": 1, "images": [{"image": "a.jpg", "width": 64, "height": 48,
                                                                  "parts": parts}]}
    res = native.loads_result(json.dumps(doc), "n.json")
    assert res.issues == [] and [p.occluded for p in res.annotations.images[0].parts] == [True, False, False, True, False]
