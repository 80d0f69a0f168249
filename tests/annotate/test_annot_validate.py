"""Validation: every check with its specific error, table-driven; images checked on disk."""

from __future__ import annotations

import math
import os

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from signscale.annotate.model import AnnotatedPart as P
from signscale.annotate.model import AnnotationSet, ImageAnnotation
from signscale.annotate.validate import validate_set

BOARD = [[100.0, 40.0], [220.0, 50.0], [218.0, 120.0], [98.0, 112.0]]
UV = [[0.1, 0.2], [0.4, 0.2], [0.4, 0.8], [0.1, 0.8]]


def _board(**kw):
    return P("b", "board", BOARD, **kw)


PART_CASES = [
    # (id, parts, expected {part_id: error} )
    ("ok-image-frame", [_board(), P("a", "arrow", [[120, 60], [140, 60], [140, 100], [120, 100]])], {}),
    ("ok-board-frame", [_board(), P("a", "arrow", UV, frame="board", board_id="b")], {}),
    ("ok-ccw-order", [P("b", "board", BOARD[::-1])], {}),
    ("ok-within-tolerance", [P("c", "column", [[-1.0, 0], [10, 0], [10, 241.0], [-1.0, 241.0]])], {}),
    ("unknown-class", [P("x", "wheel", BOARD)], {"x": "unknown_class"}),
    ("bad-frame-name", [P("x", "board", BOARD, frame="photo")], {"x": "bad_frame"}),
    ("scene-part-in-board-frame", [_board(), P("x", "column", UV, frame="board", board_id="b")], {"x": "bad_frame"}),
    ("vertex-count-3", [P("x", "board", BOARD[:3])], {"x": "vertex_count"}),
    ("vertex-count-5", [P("x", "board", BOARD + [[150, 130]])], {"x": "vertex_count"}),
    ("nan", [P("x", "board", [[math.nan, 40]] + BOARD[1:])], {"x": "non_finite"}),
    ("inf", [P("x", "board", [[math.inf, 40]] + BOARD[1:])], {"x": "non_finite"}),
    ("self-intersecting", [P("x", "board", [BOARD[0], BOARD[2], BOARD[1], BOARD[3]])], {"x": "self_intersecting"}),
    ("zero-area-point", [P("x", "board", [[5, 5]] * 4)], {"x": "zero_area"}),
    ("zero-area-line", [P("x", "board", [[0, 0], [10, 0], [20, 0], [5, 0]])], {"x": "zero_area"}),
    ("non-convex", [P("x", "board", [[100, 40], [220, 50], [150, 60], [98, 112]])], {"x": "non_convex"}),
    ("out-of-bounds-x", [P("x", "board", [[100, 40], [400, 50], [400, 120], [98, 112]])], {"x": "out_of_bounds"}),
    ("out-of-bounds-negative", [P("x", "board", [[-20, -20], [50, -20], [50, 30], [-20, 30]])], {"x": "out_of_bounds"}),
    ("board-frame-outside-unit", [_board(), P("a", "arrow", [[0.5, 0.5], [1.3, 0.5], [1.3, 0.9], [0.5, 0.9]],
                                              frame="board", board_id="b")], {"a": "out_of_bounds"}),
    ("duplicate-id", [_board(), P("b", "column", [[150, 120], [160, 120], [160, 230], [150, 230]])],
     {"b": "duplicate_id"}),
    ("board-frame-no-board-id", [P("a", "arrow", UV, frame="board")], {"a": "board_missing"}),
    ("board-frame-unknown-board", [_board(), P("a", "arrow", UV, frame="board", board_id="zz")],
     {"a": "board_missing"}),
    ("board-frame-board-not-a-board", [P("c", "column", BOARD), P("a", "arrow", UV, frame="board", board_id="c")],
     {"a": "board_missing"}),
    ("board-frame-invalid-board", [P("b", "board", BOARD[:3]), P("a", "arrow", UV, frame="board", board_id="b")],
     {"b": "vertex_count", "a": "board_missing"}),
    ("image-frame-outside-boards", [_board(), P("a", "arrow", [[10, 150], [30, 150], [30, 170], [10, 170]])],
     {"a": "board_missing"}),
    ("bad-aspect", [_board(attributes={"aspect": "wide"})], {"b": "bad_attribute"}),
    ("negative-aspect", [_board(attributes={"aspect": -2})], {"b": "bad_attribute"}),
]


@pytest.mark.parametrize("parts,expected", [c[1:] for c in PART_CASES], ids=[c[0] for c in PART_CASES])
def test_part_checks(parts, expected):
    aset = AnnotationSet([ImageAnnotation("a.jpg", 320, 240, parts)])
    res = validate_set(aset, None, file="f.json")
    got = {i.part_id: i.error for i in res.issues}
    assert got == expected, [i.to_dict() for i in res.issues]
    assert all(i.file == "f.json" and i.image == "a.jpg" and i.message for i in res.issues)
    kept = [p.part_id for p in res.valid.images[0].parts]
    n_dups = sum(1 for e in expected.values() if e == "duplicate_id")
    assert len(kept) == len(parts) - len(expected)
    assert len(set(kept)) == len(kept) and n_dups <= 1


def test_valid_parts_canonical_order_and_input_untouched():
    raw = BOARD[::-1]  # counter-clockwise, starting at BL
    p = P("b", "board", raw)
    res = validate_set(AnnotationSet([ImageAnnotation("a.jpg", 320, 240, [p])]))
    np.testing.assert_array_equal(res.valid.images[0].parts[0].quad, BOARD)
    np.testing.assert_array_equal(p.quad, raw)


def _jpeg(path, w=64, h=48, exif_orientation=None):
    img = Image.fromarray(np.full((h, w, 3), 120, np.uint8))
    kw = {}
    if exif_orientation:
        ex = Image.Exif()
        ex[0x0112] = exif_orientation
        kw["exif"] = ex.tobytes()
    img.save(path, "JPEG", **kw)
    return path


def _img_case(tmp_path, kind):
    """Make the image for ``kind``; return (annotated name, annotated w, h)."""
    name = "img.jpg"
    if kind == "ok":
        _jpeg(tmp_path / name)
    elif kind == "ok-size-from-file":
        _jpeg(tmp_path / name)
        return name, 0, 0
    elif kind == "ok-16bit-png":
        name = "img.png"
        cv2.imwrite(str(tmp_path / name), np.full((48, 64), 40000, np.uint16))
    elif kind == "ok-exif-rotated":
        _jpeg(tmp_path / name, 48, 64, exif_orientation=6)  # stored 48×64, shown 64×48
    elif kind == "ok-in-images-subfolder":
        (tmp_path / "images").mkdir()
        _jpeg(tmp_path / "images" / name)
    elif kind == "missing":
        pass
    elif kind == "directory":
        (tmp_path / name).mkdir()
    elif kind == "symlink-loop":
        os.symlink(tmp_path / "loop2.jpg", tmp_path / "loop1.jpg")
        os.symlink(tmp_path / "loop1.jpg", tmp_path / "loop2.jpg")
        name = "loop1.jpg"
    elif kind == "symlink-outside":
        outside = _jpeg(tmp_path.parent / f"{tmp_path.name}-outside.jpg")
        os.symlink(outside, tmp_path / name)
    elif kind == "zero-bytes":
        (tmp_path / name).write_bytes(b"")
    elif kind == "truncated-jpeg":
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (200, 200, 3), np.uint8)).save(tmp_path / "full.jpg")
        data = (tmp_path / "full.jpg").read_bytes()
        (tmp_path / name).write_bytes(data[: len(data) // 2])
    elif kind == "not-an-image":
        (tmp_path / name).write_text("hello")
    elif kind == "tiny":
        _jpeg(tmp_path / name, 1, 1)
        return name, 1, 1
    elif kind == "gif":
        name = "img.gif"
        Image.fromarray(np.zeros((48, 64), np.uint8)).save(tmp_path / name)
    elif kind == "size-mismatch":
        _jpeg(tmp_path / name, 100, 48)
    elif kind == "absolute":
        _jpeg(tmp_path / name)
        name = str(tmp_path / name)
    elif kind == "dotdot":
        name = "../img.jpg"
    elif kind == "windows-drive":
        name = "C:\\data\\img.jpg"
    return name, 64, 48


IMG_CASES = [
    ("ok", None), ("ok-size-from-file", None), ("ok-16bit-png", None), ("ok-exif-rotated", None),
    ("ok-in-images-subfolder", None),
    ("missing", "image_missing"), ("directory", "image_missing"), ("symlink-loop", "image_missing"),
    ("symlink-outside", "unsafe_path"), ("zero-bytes", "image_unreadable"), ("truncated-jpeg", "image_unreadable"),
    ("not-an-image", "image_unreadable"), ("tiny", "image_unreadable"), ("gif", "image_unreadable"),
    ("size-mismatch", "image_size_mismatch"), ("absolute", "unsafe_path"), ("dotdot", "unsafe_path"),
    ("windows-drive", "unsafe_path"),
]


@pytest.mark.parametrize("kind,error", IMG_CASES, ids=[c[0] for c in IMG_CASES])
def test_image_checks(kind, error, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    name, w, h = _img_case(root, kind)
    part = P("c", "column", [[10, 10], [20, 10], [20, 40], [10, 40]])
    res = validate_set(AnnotationSet([ImageAnnotation(name, w, h, [part])]), root)
    if error is None:
        assert res.issues == []
        (im,) = res.valid.images
        assert (im.width, im.height) == (64, 48) and len(im.parts) == 1
        info = res.images[im.image]
        assert info.path.is_file() and len(info.sha256) == 64 and (info.width, info.height) == (64, 48)
    else:
        assert [(i.error, i.part_id) for i in res.issues] == [(error, None)], [i.to_dict() for i in res.issues]
        assert res.valid.images == [] and res.images == {}


def test_duplicate_image_entry(tmp_path):
    _jpeg(tmp_path / "a.jpg")
    part = P("c", "column", [[10, 10], [20, 10], [20, 40], [10, 40]])
    aset = AnnotationSet([ImageAnnotation("a.jpg", 64, 48, [part]), ImageAnnotation("a.jpg", 64, 48, [part])])
    res = validate_set(aset, tmp_path)
    assert [i.error for i in res.issues] == ["duplicate_image"] and len(res.valid.images) == 1


def test_jpeg_without_end_marker_is_flagged_for_reencoding(tmp_path):
    data = _jpeg(tmp_path / "a.jpg").read_bytes()
    (tmp_path / "a.jpg").write_bytes(data + b"trailing camera data")
    res = validate_set(AnnotationSet([ImageAnnotation("a.jpg", 64, 48, [])]), tmp_path)
    assert res.issues == [] and res.images["a.jpg"].jpeg_trailing


coord = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.floats(-20, 340))


@settings(max_examples=300, deadline=None)
@given(pts=st.lists(st.tuples(coord, coord), min_size=0, max_size=6))
def test_random_quads_never_crash(pts):
    """Any vertex list gives a specific issue or a canonical, simple, convex in-bounds quad."""
    from signscale.geometry.quad import is_simple_quad

    parts = [P("b", "board", pts if pts else np.zeros((0, 2))), P("a", "arrow", pts if pts else np.zeros((0, 2)))]
    res = validate_set(AnnotationSet([ImageAnnotation("a.jpg", 320, 240, parts)]))
    for i in res.issues:
        assert i.error in {"vertex_count", "non_finite", "self_intersecting", "zero_area", "non_convex",
                           "out_of_bounds", "board_missing"} and i.message
    for p in res.valid.images[0].parts:
        assert p.quad.shape == (4, 2) and np.all(np.isfinite(p.quad)) and is_simple_quad(p.quad)
        assert np.argmin(p.quad.sum(axis=1)) == 0


def test_other_names_of_one_file_are_duplicates_and_names_are_normalised(tmp_path):
    # before, only an exact repeat of the name was caught: ./a.jpg, images/a.jpg (the lookup
    # also tries root/images) and sub//../a.jpg put one photo into the dataset three times
    (tmp_path / "images" / "sub").mkdir(parents=True)
    _jpeg(tmp_path / "images" / "a.jpg")
    _jpeg(tmp_path / "images" / "b.jpg")
    part = P("c", "column", [[10, 10], [20, 10], [20, 40], [10, 40]])
    names = ["./a.jpg", "a.jpg", "images/a.jpg", "sub//../a.jpg", "sub/..//b.jpg", "sub/../../a.jpg"]
    res = validate_set(AnnotationSet([ImageAnnotation(n, 64, 48, [part]) for n in names]), tmp_path)
    assert [im.image for im in res.valid.images] == ["a.jpg", "b.jpg"]
    assert [(i.image, i.error) for i in res.issues] == [
        ("a.jpg", "duplicate_image"), ("images/a.jpg", "duplicate_image"), ("sub//../a.jpg", "duplicate_image"),
        ("sub/../../a.jpg", "unsafe_path")]
    assert "is the file of image 'a.jpg'" in res.issues[1].message


def test_one_file_annotated_in_two_files_under_two_names_is_kept_once(tmp_path):
    from signscale.annotate.validate import merge_results

    (tmp_path / "images").mkdir()
    _jpeg(tmp_path / "images" / "a.jpg")
    part = P("c", "column", [[10, 10], [20, 10], [20, 40], [10, 40]])
    r1 = validate_set(AnnotationSet([ImageAnnotation("a.jpg", 64, 48, [part])]), tmp_path, file="one.json")
    r2 = validate_set(AnnotationSet([ImageAnnotation("images/a.jpg", 64, 48, [part])]), tmp_path, file="two.json")
    merged = merge_results([r1, r2])
    assert [im.image for im in merged.valid.images] == ["a.jpg"] and list(merged.images) == ["a.jpg"]
    assert [(i.file, i.error) for i in merged.issues] == [("two.json", "duplicate_image")]
