"""Property-based tests (Hypothesis): random and garbled annotation documents never make a reader
raise anything but its documented AnnotationFileError; random quads never crash rectification,
homographies or sizing (results are finite, or a clear error / ``failed`` status)."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from signscale.annotate import coco, cvat, labelme, labelstudio, native
from signscale.annotate.common import AnnotationFileError
from signscale.annotate.validate import validate_set

READERS = {
    "native": lambda text: native.loads_result(text, "doc"),
    "cvat": lambda text: cvat.loads(text, "doc"),
    "labelstudio": lambda text: labelstudio.loads(text, "doc"),
    "labelme": lambda text: labelme.loads(text, "doc"),
    "coco": lambda text: coco.loads(text, "doc"),
}
ISSUE_KINDS = {"vertex_count", "self_intersecting", "zero_area", "out_of_bounds", "non_finite", "unknown_class",
               "duplicate_id", "duplicate_image", "image_missing", "unsafe_path", "board_missing", "bad_frame",
               "non_convex", "bad_attribute", "unsupported_shape", "bad_points", "missing_size", "unknown_image",
               "image_size_mismatch"}
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# keys the five formats use, so random documents reach deep into the readers
KEYS = ["format", "version", "images", "image", "width", "height", "parts", "id", "class", "frame", "quad", "sign",
        "board", "occluded", "attributes", "meta", "images_root", "source_format", "data", "annotations", "result",
        "type", "value", "points", "polygonlabels", "rectanglelabels", "labels", "x", "y", "rotation",
        "original_width", "original_height", "image_rotation", "from_name", "to_name", "choices", "text",
        "was_cancelled", "completions", "shapes", "label", "shape_type", "imagePath", "imageWidth", "imageHeight",
        "group_id", "flags", "description", "file_name", "image_id", "category_id", "segmentation", "bbox",
        "iscrowd", "categories", "name"]
leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
                 st.floats(allow_nan=True, allow_infinity=True), st.floats(-50, 400),
                 st.sampled_from(["board", "column", "arrow", "polygonlabels", "rectanglelabels", "polygon",
                                  "rectangle", "signscale-native", "../x.jpg", "/etc/passwd", "a.jpg", "", "1"]),
                 st.text(max_size=6))
json_value = st.recursive(leaf, lambda ch: st.lists(ch, max_size=5) | st.dictionaries(
    st.sampled_from(KEYS) | st.text(max_size=4), ch, max_size=6), max_leaves=40)


def _obj(**fields):
    """A dict with the given keys present (values from the strategies), plus random extra keys."""
    return st.fixed_dictionaries(fields, optional={k: json_value for k in KEYS[:8] if k not in fields})


point = st.lists(st.one_of(st.floats(-50, 400), leaf), min_size=0, max_size=3)
points = st.one_of(st.lists(point, max_size=6), st.lists(st.floats(allow_nan=True), max_size=10), json_value)
SHAPED = {
    "native": _obj(format=st.just("signscale-native"), version=st.just(1), images=st.lists(_obj(
        image=st.one_of(st.just("a.jpg"), leaf), width=leaf, height=leaf,
        parts=st.one_of(st.lists(_obj(id=leaf, quad=points, frame=leaf, attributes=json_value, board=leaf)), leaf)),
        max_size=3), meta=json_value),
    "labelstudio": st.lists(_obj(data=st.one_of(_obj(image=leaf), leaf), annotations=st.lists(_obj(
        was_cancelled=leaf, result=st.lists(_obj(type=leaf, id=leaf, original_width=leaf, original_height=leaf,
                                                  value=st.one_of(_obj(points=points, polygonlabels=json_value,
                                                                       x=leaf, y=leaf, width=leaf, height=leaf,
                                                                       rectanglelabels=json_value), leaf)),
                                            max_size=4)), max_size=2)), max_size=3),
    "labelme": _obj(shapes=st.lists(_obj(label=leaf, points=points, shape_type=leaf, flags=json_value,
                                         group_id=leaf), max_size=4),
                    imagePath=leaf, imageWidth=leaf, imageHeight=leaf),
    "coco": _obj(images=st.lists(_obj(id=leaf, file_name=leaf, width=leaf, height=leaf), max_size=3),
                 annotations=st.lists(_obj(id=leaf, image_id=leaf, category_id=leaf, segmentation=points,
                                           bbox=points, iscrowd=leaf, attributes=json_value), max_size=4),
                 categories=st.lists(_obj(id=leaf, name=leaf), max_size=3)),
}


def _check(fmt: str, text: str) -> None:
    try:
        res = READERS[fmt](text)
    except AnnotationFileError as exc:
        assert str(exc)
        return
    for i in res.issues:
        assert i.error in ISSUE_KINDS | {"malformed_file"} and i.message
    try:
        checked = validate_set(res.annotations)  # no image root: geometry and sizes only
    except Exception as exc:  # pragma: no cover - reported with the document
        raise AssertionError(f"validate_set raised {type(exc).__name__}: {exc}") from exc
    assert all(i.error in ISSUE_KINDS for i in checked.issues)


def _dumps(doc) -> str:
    return json.dumps(doc, allow_nan=True, default=str)


@pytest.mark.parametrize("fmt", ["native", "labelstudio", "labelme", "coco"])
@SETTINGS
@given(data=st.data())
def test_json_readers_raise_only_their_documented_error(fmt, data):
    doc = data.draw(st.one_of(SHAPED[fmt], json_value), label="document")
    _check(fmt, _dumps(doc))


def _good_text(fmt: str) -> str:
    from make_corpus import _WRITERS, BOARD, COLUMN, _Img

    return _WRITERS[fmt]([_Img("a.jpg", 320, 240, [("1", "board", BOARD), ("2", "column", COLUMN)])])


@pytest.mark.parametrize("fmt", ["native", "cvat", "labelstudio", "labelme", "coco"])
@SETTINGS
@given(data=st.data())
def test_garbled_documents_raise_only_the_documented_error(fmt, data):
    text = _good_text(fmt)
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        op = data.draw(st.sampled_from(["cut", "flip", "insert", "delete"]))
        i = data.draw(st.integers(0, max(0, len(text) - 1)))
        if op == "cut":
            text = text[:i]
        elif op == "flip":
            text = text[:i] + data.draw(st.characters()) + text[i + 1:]
        elif op == "insert":
            text = text[:i] + data.draw(st.sampled_from(['"', "[", "]", "{", "}", ",", "<", ">", "NaN", "-1e309",
                                                         "null", ";", "&amp;", "'"])) + text[i:]
        else:
            text = text[:i] + text[i + 3:]
    _check(fmt, text)


xml_attr = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10**6, 10**6).map(str),
                     st.text(max_size=6), st.sampled_from(["1,2;3,4;5,6;7,8", "nan,1;2,3", "a,b", ";;", "0"]))
xml_shape = st.builds(lambda tag, attrs, kids: (tag, attrs, kids),
                      st.sampled_from(["polygon", "box", "polyline", "tag", "points", "attribute", "mask"]),
                      st.dictionaries(st.sampled_from(["label", "points", "xtl", "ytl", "xbr", "ybr", "rotation",
                                                       "occluded", "group_id", "name"]), xml_attr, max_size=8),
                      st.lists(st.tuples(st.sampled_from(["attribute"]), st.dictionaries(st.just("name"), xml_attr)),
                               max_size=2))


@SETTINGS
@given(images=st.lists(st.tuples(st.dictionaries(st.sampled_from(["name", "width", "height", "id"]), xml_attr),
                                 st.lists(xml_shape, max_size=5)), max_size=3))
def test_cvat_reader_raises_only_its_documented_error(images):
    root = ET.Element("annotations")
    for attrs, shapes in images:
        el = ET.SubElement(root, "image", attrs)
        for tag, sattrs, kids in shapes:
            sh = ET.SubElement(el, tag, sattrs)
            for ktag, kattrs in kids:
                ET.SubElement(sh, ktag, kattrs).text = "x"
    _check("cvat", ET.tostring(root, encoding="unicode"))


# ------------------------------------------------------------------ geometry and sizing
coord = st.one_of(st.floats(-2000, 4000), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e-9, 1e300]))
quad = st.lists(st.tuples(coord, coord), min_size=4, max_size=4).map(lambda q: np.array(q, dtype=float))


def _finite(*vals) -> bool:
    return all(v is not None and math.isfinite(float(v)) for v in vals)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow on 1e300 corners is expected; results are checked
@settings(max_examples=150, deadline=None)
@given(q=quad, with_camera=st.booleans())
def test_random_quads_never_crash_rectification(q, with_camera):
    from signscale.geometry.camera import Camera
    from signscale.geometry.homography import HomographyError, board_homography
    from signscale.geometry.quad import QuadError
    from signscale.geometry.rectify import BoardGeometryError, rectify_board

    try:
        h = board_homography(q)
        assert np.all(np.isfinite(h))
    except (QuadError, HomographyError) as exc:
        assert str(exc)
    cam = Camera.from_fov(1280, 720) if with_camera else None
    try:
        plane = rectify_board(q, cam, (1280, 720), n_perturb=8)
    except BoardGeometryError as exc:
        assert exc.reason in ("invalid_board_quad", "board_too_small", "board_edge_on")
        return
    assert _finite(plane.aspect, plane.aspect_sigma) and plane.aspect > 0 and plane.aspect_sigma >= 0
    assert np.all(np.isfinite(plane.H)) and np.all(np.isfinite(plane.quad_px))


@pytest.fixture(scope="module")
def catalogs():
    from signscale.catalogs import load_design_catalog, load_parts_catalog

    return load_parts_catalog(), load_design_catalog()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(board=quad, arrow=quad, with_camera=st.booleans())
def test_random_quads_never_crash_sizing(catalogs, board, arrow, with_camera):
    from signscale.geometry.camera import Camera
    from signscale.size import estimate_sign
    from signscale.size.model import Observation, SignObservation

    parts_cat, design_cat = catalogs
    obs = SignObservation("s0", Observation("board", board), [Observation("arrow", arrow / 1000.0, frame="board")],
                          1280, 720)
    cam = Camera(1000.0, 1000.0, 640.0, 360.0, 1280, 720, "file") if with_camera else None
    est = estimate_sign(obs, cam, parts_cat, design_cat, None)
    assert est.status in ("ok", "fallback", "failed")
    for iv in (est.board_width, est.board_height, est.distance, est.clearance, est.column_height):
        if iv is not None:
            assert _finite(iv.value, iv.lo, iv.hi), (est.status, iv)
            assert iv.lo <= iv.value <= iv.hi
    if est.status != "failed":
        assert est.board_width is not None and est.board_width.value > 0
