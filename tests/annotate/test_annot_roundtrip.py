"""Round trips: tool → native → tool keeps every vertex; native → YOLO pose → native; frames."""

from __future__ import annotations

import numpy as np
import pytest

import annot_fixtures as fx
from signscale.annotate import coco, cvat, frames, labelme, labelstudio, native, yolo
from signscale.annotate.model import AnnotatedPart, AnnotationSet, ImageAnnotation
from signscale.annotate.validate import validate_set
from signscale.geometry.quad import order_corners

TOOLS = {"cvat": cvat, "labelstudio": labelstudio, "labelme": labelme, "coco": coco}


def _spec():
    spec = fx.good_spec()
    # a perspective board with non-round coordinates and a second sign with its own group
    spec[0]["shapes"] += [
        fx.shape("b2", "board", [[231.37, 30.11], [311.9, 20.5], [309.25, 101.77], [233.001, 95.3]], group=7),
        fx.shape("r2", "route number", [[250.5, 40.25], [270.75, 39.5], [271.0, 60.125], [250.25, 61.0]], group=7),
        fx.shape("m2", "beam", [[200.0, 70.0], [233.0, 68.0], [233.0, 74.5], [200.0, 76.0]]),
    ]
    spec.append({"name": "sub/scene_b.png", "w": 200, "h": 100, "shapes": [
        fx.shape("b3", "sign", [[20.2, 10.7], [180.3, 12.9], [178.8, 90.1], [21.4, 88.0]])]})
    return spec


def _read_tool(fmt, spec, tmp_path):
    folder = tmp_path / fmt
    src = fx.write_format(fmt, spec, folder, upload_prefix=False)  # no image root here to strip it
    mod = TOOLS[fmt]
    if fmt == "labelme":
        sets = [mod.read(p) for p in sorted(folder.glob("*.json"))]
        aset = AnnotationSet([im for r in sets for im in r.annotations.images], source_format="labelme")
        assert all(not r.issues for r in sets)
    else:
        r = mod.read(src)
        assert not r.issues
        aset = r.annotations
    res = validate_set(aset)  # sizes come from the files; no image checks
    assert not res.issues, [i.to_dict() for i in res.issues]
    return res.valid


def _write_read(fmt, aset, tmp_path):
    mod = TOOLS[fmt]
    out = tmp_path / f"{fmt}-out"
    if fmt == "labelme":
        paths = mod.save(aset, out)
        ims = []
        for p in paths:
            im = mod.read(p).annotations.images[0]
            im.image = p.relative_to(out).with_name(im.image).as_posix()  # imagePath is relative to the JSON
            ims.append(im)
        again = AnnotationSet(ims)
    else:
        again = mod.read(mod.save(aset, out / ("a.xml" if fmt == "cvat" else "a.json"))).annotations
    return validate_set(again)


def _structure(im):
    """Per part: (sign group in first-appearance order, index of its board) — independent of ids."""
    order: dict = {}
    index = {p.part_id: k for k, p in enumerate(im.parts)}
    return [(order.setdefault(p.sign_id, len(order)) if p.sign_id else None,
             index.get(p.board_id) if p.board_id else None) for p in im.parts]


@pytest.mark.parametrize("fmt", sorted(TOOLS))
def test_tool_native_tool_keeps_every_vertex(fmt, tmp_path):
    spec = _spec()
    first = _read_tool(fmt, spec, tmp_path)
    via_native = native.loads(native.dumps(first))  # the native file in between
    res = _write_read(fmt, via_native, tmp_path)
    assert not res.issues, [i.to_dict() for i in res.issues]
    again = res.valid
    assert [im.image for im in again.images] == [im.image for im in first.images] == [im["name"] for im in spec]
    for im0, im1, sim in zip(first.images, again.images, spec):
        assert (im1.width, im1.height) == (im0.width, im0.height)
        assert len(im1.parts) == len(im0.parts) == len(sim["shapes"])
        for p0, p1, s in zip(im0.parts, im1.parts, sim["shapes"]):
            assert p1.part == p0.part
            np.testing.assert_allclose(p1.quad, p0.quad, rtol=0, atol=1e-9)
            # the original vertices, as a set, are all there
            np.testing.assert_allclose(np.sort(p1.quad, axis=0), np.sort(np.asarray(s["pts"]), axis=0), atol=1e-9)
            assert p1.occluded == p0.occluded == s["occluded"]
            assert {k: str(v) for k, v in p1.attributes.items()} == {k: str(v) for k, v in p0.attributes.items()}
        # sign groups and board membership survive (ids may be renumbered by the tool format)
        assert _structure(im1) == _structure(im0)
        if sim is spec[0]:
            assert sum(b is not None for _, b in _structure(im0)) == 3  # arrow, text, route number


def test_board_frame_parts_written_as_pixels(tmp_path):
    board = [[100.0, 40.0], [220.0, 50.0], [218.0, 120.0], [98.0, 112.0]]
    uv = [[0.1, 0.2], [0.4, 0.2], [0.4, 0.8], [0.1, 0.8]]
    aset = AnnotationSet([ImageAnnotation("a.jpg", 320, 240, [
        AnnotatedPart("b", "board", board, sign_id="s0"),
        AnnotatedPart("ar", "arrow", uv, frame="board", board_id="b", sign_id="s0")])])
    expect = frames.board_to_image(uv, board)
    for fmt, mod in TOOLS.items():
        if fmt == "labelme":
            back = mod.read(mod.save(aset, tmp_path / fmt)[0]).annotations
        else:
            back = mod.read(mod.save(aset, tmp_path / f"{fmt}.out")).annotations
        res = validate_set(back)
        arrow = next(p for p in res.valid.images[0].parts if p.part == "arrow")
        assert arrow.frame == "image"
        np.testing.assert_allclose(arrow.quad, expect, atol=1e-9, err_msg=fmt)
        # and back to the board frame
        np.testing.assert_allclose(frames.image_to_board(arrow.quad, board), uv, atol=1e-9)


@pytest.mark.parametrize("board", [
    [[0, 0], [100, 0], [100, 50], [0, 50]],
    [[100.0, 40.0], [220.0, 50.0], [218.0, 120.0], [98.0, 112.0]],
    [[10.5, 3.25], [400.0, 60.0], [390.0, 200.0], [12.0, 300.0]],
], ids=["rect", "mild-perspective", "strong-perspective"])
def test_board_homography_maps_corners_and_inverts(board):
    h = frames.board_homography(board)
    np.testing.assert_allclose(frames.apply_h(h, frames.UNIT_SQUARE), board, atol=1e-9)
    pts = np.random.default_rng(0).uniform(0, 1, size=(20, 2))
    np.testing.assert_allclose(frames.image_to_board(frames.board_to_image(pts, board), board), pts, atol=1e-9)


def _scene_set(tmp_path, n=4):
    rng = np.random.default_rng(1)
    ims, spec = [], []
    for k in range(n):
        x0, y0 = rng.uniform(20, 80), rng.uniform(10, 40)
        board = np.array([[x0, y0], [x0 + 150 + k, y0 + 7], [x0 + 148, y0 + 80], [x0 - 2, y0 + 75]]) \
            + rng.normal(0, 0.3, (4, 2))
        col = np.array([[x0 + 60, y0 + 80], [x0 + 70.5, y0 + 80], [x0 + 71, 239.2], [x0 + 59.5, 239.5]])
        arm = np.array([[x0 + 148, y0 + 20], [318.9, y0 + 18], [319.4, y0 + 26], [x0 + 148, y0 + 27]])
        parts = [AnnotatedPart("b", "board", board), AnnotatedPart("c", "column", col, occluded=k % 2 == 0),
                 AnnotatedPart("m", "arm", arm)]
        im = ImageAnnotation(f"img_{k}.jpg", fx.W, fx.H, parts)
        fx.paint_image(tmp_path / "imgs" / im.image, {"w": fx.W, "h": fx.H, "shapes": []}, seed=k)
        ims.append(im)
    return AnnotationSet(ims), spec


def test_native_pose_native_keeps_vertices(tmp_path):
    aset, _ = _scene_set(tmp_path)
    res = validate_set(aset, tmp_path / "imgs")
    assert not res.issues
    yolo.write_scene_datasets(res.valid, res.images, tmp_path / "det", tmp_path / "pose")
    back = {im.image: im for im in yolo.read_pose_dataset(tmp_path / "pose")}
    assert sorted(back) == sorted(im.image for im in aset.images)
    for im in res.valid.images:
        b = back[im.image]
        assert [p.part for p in b.parts] == [p.part for p in im.parts]
        for p0, p1 in zip(im.parts, b.parts):
            np.testing.assert_allclose(p1.quad, p0.quad, atol=1e-4)
            assert p1.occluded == p0.occluded
    det = {im.image: im for im in yolo.read_detect_dataset(tmp_path / "det")}
    for im in res.valid.images:
        for p0, p1 in zip(im.parts, det[im.image].parts):
            q = np.clip(p0.quad, 0, [fx.W, fx.H])
            np.testing.assert_allclose(p1.quad[0], q.min(axis=0), atol=1e-4)
            np.testing.assert_allclose(p1.quad[2], q.max(axis=0), atol=1e-4)


def test_native_table_round_trip(tmp_path):
    spec = _spec()
    first = _read_tool("cvat", spec, tmp_path)
    back = native.from_table(native.to_table(first))
    assert [im.image for im in back.images] == [im.image for im in first.images]
    for a, b in zip(first.images, back.images):
        for p, q in zip(a.parts, b.parts):
            assert (p.part_id, p.part, p.sign_id, p.board_id, p.occluded, p.attributes) == \
                   (q.part_id, q.part, q.sign_id, q.board_id, q.occluded, q.attributes)
            np.testing.assert_array_equal(p.quad, q.quad)
    assert order_corners(first.images[0].parts[0].quad).shape == (4, 2)


def test_labelme_writer_keeps_two_images_of_one_stem():
    import json

    docs = labelme.dumps(AnnotationSet([ImageAnnotation("a.jpg", 64, 48), ImageAnnotation("a.png", 64, 48),
                                        ImageAnnotation("sub/a.jpg", 64, 48)]))
    assert sorted(docs) == ["a.json", "a.png.json", "sub/a.json"]
    assert json.loads(docs["a.png.json"])["imagePath"] == "a.png"
    docs = labelme.dumps(AnnotationSet([ImageAnnotation(n, 64, 48) for n in ("a.png.jpg", "a.jpg", "a.png")]))
    assert sorted(json.loads(d)["imagePath"] for d in docs.values()) == ["a.jpg", "a.png", "a.png.jpg"]
