"""Generate the bad-input corpus of the reliability tests (nothing here is a committed binary).

Usage::

    python tests/reliability/make_corpus.py OUT      # writes OUT/..., prints a summary
    from make_corpus import make_corpus              # (tests/reliability on sys.path)
    cases = make_corpus(OUT)                         # same, returns the manifest entries

Layout of ``OUT``::

    manifest.json                 every case (see :class:`Case`), also returned by make_corpus
    build/images/                 good scenes + bad / odd image files (``signscale build IMAGES``)
    build/cameras.csv             per-image camera rows, some bad (``--camera``)
    build/camera_files/*.csv      whole-run camera files (each must stop the run)
    build/models/<case>/          unusable model folders (each must stop the run)
    convert/<fmt>/                annotation files of one tool format + images/ (``signscale convert``)
    convert/secret.jpg            a real image OUTSIDE every format folder: ``../`` targets it
    catalogs/*.csv                broken catalogs (``signscale catalog validate``)
    manifests/registry_escape/    a model registry whose row path points outside its folder

Each case is one dict of the manifest (``Case`` fields):

* ``kind`` — unique case name, e.g. ``image/truncated_jpeg`` or ``convert/cvat/vertex_count_3``;
* ``category`` — ``image`` | ``camera`` | ``model`` | ``annotation`` | ``catalog`` | ``path``;
* ``flow`` — what consumes it: ``build``, ``build-camera`` (the run over ``build/images`` with
  ``--camera build/cameras.csv``), ``build-camera-file``, ``build-models``, ``convert:<fmt>``,
  ``catalog``, ``registry``;
* ``item`` — the input, relative to the flow's root: the image path relative to
  ``build/images``, the annotation file relative to ``convert/<fmt>``, the camera/catalog file
  relative to ``OUT``;
* ``expect`` — ``failure`` (a row in the failure table: ``failures.parquet`` for the build,
  ``invalid.parquet`` for conversion, a problem line for catalogs), ``run_error`` (the whole run
  stops with one clear reason: an exception in-process, non-zero exit with a one-line reason on
  the CLI), ``ignored`` (harmless, reported, no failure) or ``valid`` (odd but valid: must be
  processed like any good input);
* ``stage`` / ``error`` — for ``failure``: the failure row's stage and error kind (conversion:
  stage ``validate`` and the issue kind of ``invalid.parquet``); for ``run_error``: ``error`` is
  the exception class name;
* ``image`` / ``part_id`` — conversion: the image name and part id the issue must name
  (``part_id`` None for image- and file-level issues);
* ``reason`` — a substring the message must contain (case-insensitive), or None;
* ``line`` / ``column`` — catalogs: the line and column the problem must name.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import struct
import sys
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMATS = ("native", "cvat", "labelstudio", "labelme", "coco")
#: annotated image size of the conversion corpus
W, H = 320, 240
BOARD = [[60.0, 40.0], [200.0, 45.0], [198.0, 110.0], [62.0, 105.0]]
COLUMN = [[205.0, 40.0], [215.0, 40.0], [215.0, 200.0], [205.0, 200.0]]


@dataclass
class Case:
    kind: str
    category: str
    flow: str
    item: str
    expect: str
    stage: str | None = None
    error: str | None = None
    image: str | None = None
    part_id: str | None = None
    reason: str | None = None
    line: int | None = None
    column: str | None = None
    note: str = ""


@dataclass
class _Img:
    """One image entry of an annotation document (parts: (id, class, points))."""

    name: str
    width: int
    height: int
    parts: list[tuple[str, str, Any]] = field(default_factory=list)


# ------------------------------------------------------------------ image bytes
def _scene(seed: int, size: tuple[int, int]) -> np.ndarray:
    from signscale.detect.toy import toy_scene

    img, _, _ = toy_scene(np.random.default_rng(seed), size)
    return img


def _pil(bgr: np.ndarray):
    from PIL import Image

    return Image.fromarray(np.ascontiguousarray(bgr[:, :, ::-1]))


def _encode(im, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    im.save(buf, fmt, **kw)
    return buf.getvalue()


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def huge_png_header(width: int = 20000, height: int = 20000) -> bytes:
    """A PNG that declares width×height px but carries only a few rows (a few hundred bytes)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    rows = zlib.compress(b"\x00" * (width * 3 + 1) * 4)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", rows) + _png_chunk(b"IEND", b"")


def _scan_cut(jpg: bytes) -> bytes:
    """``jpg`` with the second half of its entropy-coded data gone and its end marker kept."""
    sos = jpg.index(b"\xff\xda")
    start, eoi = sos + 2 + int.from_bytes(jpg[sos + 2:sos + 4], "big"), jpg.rindex(b"\xff\xd9")
    return jpg[:(start + eoi) // 2] + jpg[eoi:]


def _zero_in_idat(png: bytes) -> bytes:
    """``png`` with 16 bytes of its first image-data chunk zeroed (its CRC left as it was)."""
    i = png.index(b"IDAT") + 4 + 16
    return png[:i] + bytes(16) + png[i + 16:]


def _image_cases(root: Path) -> list[Case]:
    """build/images: 4 good scenes, odd-but-valid images, bad files, bad folder entries."""
    from PIL import Image

    d = root / "build" / "images"
    d.mkdir(parents=True, exist_ok=True)
    cases: list[Case] = []
    for i in range(4):
        (d / f"good_{i:02d}.jpg").write_bytes(_encode(_pil(_scene(100 + i, (640, 480))), "JPEG", quality=90))
        cases.append(Case(f"image/good_{i:02d}", "image", "build", f"good_{i:02d}.jpg", "valid",
                          note="a plain good scene"))
    base = _pil(_scene(7, (320, 240)))
    jpg, png = _encode(base, "JPEG", quality=90), _encode(base, "PNG")
    ex = Image.Exif()
    ex[0x0112] = 6  # rotate 90° clockwise on display
    frames = [_pil(_scene(s, (160, 120))) for s in (1, 2, 3)]
    gif = io.BytesIO()
    frames[0].save(gif, "GIF", save_all=True, append_images=frames[1:], duration=100, loop=0)
    gray16 = (np.asarray(base.convert("L"), dtype=np.uint16) * 257)
    valid = {
        "grayscale.png": (_encode(base.convert("L"), "PNG"), "8-bit grayscale"),
        "rgba.png": (_encode(base.convert("RGBA"), "PNG"), "RGBA (alpha dropped)"),
        "sixteen_bit.png": (_encode(Image.fromarray(gray16), "PNG"), "16-bit grayscale PNG (scaled to 8 bit)"),
        "cmyk.jpg": (_encode(base.convert("CMYK"), "JPEG", quality=90), "CMYK JPEG (converted to RGB)"),
        "exif_rotated.jpg": (_encode(base, "JPEG", quality=90, exif=ex.tobytes()), "EXIF orientation 6 (applied)"),
        "animated.gif": (gif.getvalue(), "animated GIF (first frame used)"),
        "png_named.jpg": (png, "wrong extension: PNG bytes named .jpg (format told by content)"),
    }
    for name, (data, note) in valid.items():
        (d / name).write_bytes(data)
        cases.append(Case(f"image/{Path(name).stem}", "image", "build", name, "valid", note=note))
    bad = {
        "empty.jpg": (b"", "empty", "0 bytes", "0-byte file"),
        "truncated.jpg": (jpg[: len(jpg) // 2], "truncated", "truncated", "JPEG cut in half"),
        "truncated.png": (png[: len(png) // 2], "truncated", "truncated", "PNG cut in half"),
        "corrupt_scan.jpg": (_scan_cut(jpg), "corrupt", "corrupt JPEG data",
                             "half the image data missing, the file whole (a bad sector, a broken upload)"),
        "corrupt_crc.png": (_zero_in_idat(png), "corrupt", "fails its CRC check",
                            "zeroed bytes inside the compressed pixels"),
        "not_an_image.jpg": (b"this is a text file, not a JPEG\n" * 20, "not_an_image", "not a recognised", "text named .jpg"),
        "huge_20000.png": (huge_png_header(), "too_large", "exceeds", "declares 20000x20000 px; refused before decoding"),
        "tiny_1x1.png": (_encode(Image.new("RGB", (1, 1), (10, 20, 30)), "PNG"), "too_small", "minimum side", "1x1 px"),
    }
    for name, (data, err, reason, note) in bad.items():
        (d / name).write_bytes(data)
        cases.append(Case(f"image/{name.replace('.', '_')}", "image", "build", name, "failure", "load", err, reason=reason,
                          note=note))
    (d / "folder.jpg").mkdir(exist_ok=True)
    (d / "folder.jpg" / "inside.txt").write_text("a directory named like an image\n")
    cases.append(Case("image/directory_named_jpg", "image", "build", "folder.jpg", "failure", "load", "unreadable",
                      reason="directory", note="a directory named like an image"))
    for name, target, reason, note in (("loop.jpg", "loop.jpg", "cannot access", "symlink to itself (ELOOP)"),
                                       ("dangling.jpg", "no-such-file.jpg", "cannot access", "dangling symlink")):
        link = d / name
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(target, link)
        cases.append(Case(f"image/{Path(name).stem}_symlink", "image", "build", name, "failure", "load", "unreadable",
                          reason=reason, note=note))
    return cases


# ------------------------------------------------------------------ camera files and models
def _camera_cases(root: Path) -> list[Case]:
    d = root / "build"
    img = d / "images"
    good = _encode(_pil(_scene(11, (640, 480))), "JPEG", quality=90)
    cases = []
    rows = [("good_00.jpg", 600.0, 600.0, 320.0, 240.0)]
    for name, fx, reason, note in (("cam_zero_focal.jpg", 0.0, "positive focal", "fx = 0"),
                                   ("cam_negative_focal.jpg", -500.0, "positive focal", "fx < 0"),
                                   ("cam_nan_focal.jpg", float("nan"), "not finite", "fx = NaN")):
        (img / name).write_bytes(good)
        rows.append((name, fx, 600.0, 320.0, 240.0))
        cases.append(Case(f"camera/{Path(name).stem}", "camera", "build-camera", name, "failure", "camera",
                          "bad_camera", reason=reason, note=f"camera file row: {note}"))
    rows.append(("cam_not_a_number.jpg", "wide", 600.0, 320.0, 240.0))
    (img / "cam_not_a_number.jpg").write_bytes(good)
    cases.append(Case("camera/cam_not_a_number", "camera", "build-camera", "cam_not_a_number.jpg", "failure",
                      "camera", "bad_camera", reason="not a number", note="camera file row: fx = 'wide'"))
    for name, kind, note in (("gone.jpg", "camera/row_for_missing_image", "row names an image that is not there"),
                             ("../outside.jpg", "path/camera_row_traversal", "row names ../outside.jpg"),
                             ("/etc/passwd", "path/camera_row_absolute", "row names an absolute path")):
        rows.append((name, 600.0, 600.0, 320.0, 240.0))
        cases.append(Case(kind, "camera" if kind.startswith("camera") else "path", "build-camera", name, "ignored",
                          reason=name, note=f"{note}: never opened; listed in report.json camera_rows_unmatched"))
    with open(d / "cameras.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "fx", "fy", "cx", "cy"])
        w.writerows(rows)

    cf = d / "camera_files"
    cf.mkdir(parents=True, exist_ok=True)
    (cf / "missing_columns.csv").write_text("image,fx\ngood_00.jpg,600\n")
    (cf / "default_row_zero_focal.csv").write_text("image,fx,fy,cx,cy\n*,0,0,320,240\n")
    (cf / "binary_garbage.csv").write_bytes(bytes(np.random.default_rng(5).integers(0, 256, 4096, dtype=np.uint8)))
    for name, reason, note in (("missing_columns.csv", "missing column", "no fy, cx, cy columns"),
                               ("default_row_zero_focal.csv", "positive focal", "the '*' default row has fx = 0"),
                               ("binary_garbage.csv", "camera file", "random bytes"),
                               ("does_not_exist.csv", "not found", "the file is not there")):
        cases.append(Case(f"camera/file_{Path(name).stem}", "camera", "build-camera-file", f"build/camera_files/{name}",
                          "run_error", error="CameraFileError", reason=reason, note=note))

    md = d / "models"
    (md / "empty").mkdir(parents=True, exist_ok=True)
    (md / "garbage").mkdir(parents=True, exist_ok=True)
    (md / "garbage" / "scene.onnx").write_bytes(b"not an onnx model" * 64)
    cases += [Case("model/folder_without_scene_onnx", "model", "build-models", "build/models/empty", "run_error",
                   error="ModelError", reason="no scene.onnx", note="--model DIR without detectors"),
              Case("model/garbage_onnx", "model", "build-models", "build/models/garbage", "run_error",
                   error="ModelError", reason="not a loadable ONNX", note="scene.onnx is not ONNX")]
    return cases


# ------------------------------------------------------------------ annotation writers (one document per file)
def _native(images: list[_Img]) -> str:
    doc = {"format": "signscale-native", "version": 1,
           "images": [{"image": im.name, "width": im.width, "height": im.height,
                       "parts": [{"id": pid, "class": c, "frame": "image", "quad": pts} for pid, c, pts in im.parts]}
                      for im in images]}
    return json.dumps(doc)


def _cvat(images: list[_Img]) -> str:
    from xml.sax.saxutils import quoteattr

    out = ['<?xml version="1.0" encoding="utf-8"?>', "<annotations>", "<version>1.1</version>"]
    for i, im in enumerate(images):
        out.append(f'<image id="{i}" name={quoteattr(im.name)} width="{im.width}" height="{im.height}">')
        for _pid, c, pts in im.parts:
            p = ";".join(f"{x!r},{y!r}" for x, y in pts)
            out.append(f'<polygon label={quoteattr(c)} occluded="0" points="{p}" z_order="0"/>')
        out.append("</image>")
    out.append("</annotations>")
    return "\n".join(out) + "\n"


def _labelstudio(images: list[_Img]) -> str:
    tasks = []
    for i, im in enumerate(images):
        res = []
        for pid, c, pts in im.parts:
            pct = [[x / im.width * 100.0, y / im.height * 100.0] for x, y in pts]
            res.append({"id": pid, "type": "polygonlabels", "from_name": "label", "to_name": "image",
                        "original_width": im.width, "original_height": im.height, "image_rotation": 0,
                        "value": {"points": pct, "closed": True, "polygonlabels": [c]}})
        tasks.append({"id": i + 1, "data": {"image": im.name},
                      "annotations": [{"id": i + 1, "was_cancelled": False, "result": res}]})
    return json.dumps(tasks)


def _labelme(images: list[_Img]) -> str:
    assert len(images) == 1, "LabelMe holds one image per file"
    im = images[0]
    return json.dumps({"version": "5.4.1", "flags": {}, "imagePath": im.name, "imageData": None,
                       "imageWidth": im.width, "imageHeight": im.height,
                       "shapes": [{"label": c, "points": pts, "group_id": None, "shape_type": "polygon", "flags": {}}
                                  for _pid, c, pts in im.parts]})


def _coco(images: list[_Img]) -> str:
    """COCO document; annotation ids are 1000 × image index + part id (unique in the file)."""
    classes = sorted({c for im in images for _, c, _ in im.parts})
    cat = {c: i + 1 for i, c in enumerate(classes)}
    imgs, anns = [], []
    for i, im in enumerate(images):
        imgs.append({"id": i + 1, "file_name": im.name, "width": im.width, "height": im.height})
        for pid, c, pts in im.parts:
            flat = [float(v) for xy in pts for v in xy]
            anns.append({"id": 1000 * i + int(pid), "image_id": i + 1, "category_id": cat[c], "iscrowd": 0,
                         "segmentation": [flat]})
    return json.dumps({"images": imgs, "annotations": anns,
                       "categories": [{"id": i, "name": c} for c, i in cat.items()]})


_WRITERS = {"native": _native, "cvat": _cvat, "labelstudio": _labelstudio, "labelme": _labelme, "coco": _coco}
_EXT = {"native": ".json", "cvat": ".xml", "labelstudio": ".json", "labelme": ".json", "coco": ".json"}


def _pid(fmt: str, k: int, given: str) -> str:
    """The part id a reader assigns to the k-th part written with id ``given``."""
    if fmt in ("cvat", "labelme"):
        return f"p{k}"
    return given


#: per-part cases: kind → (class, points, expected issue kind, reason substring)
_PART_CASES = {
    "vertex_count_3": ("board", BOARD[:3], "vertex_count", "got 3"),
    "vertex_count_5": ("board", BOARD[:2] + [[199.0, 80.0]] + BOARD[2:], "vertex_count", "got 5"),
    "self_intersecting": ("board", [BOARD[0], BOARD[2], BOARD[1], BOARD[3]], "self_intersecting", "self-intersecting"),
    "nan_coordinate": ("board", [[float("nan"), 40.0]] + BOARD[1:], "non_finite", "nan"),
    "inf_coordinate": ("board", [BOARD[0], [float("inf"), 45.0]] + BOARD[2:], "non_finite", "infinite"),
    "far_outside": ("board", [[1e30, 40.0]] + BOARD[1:], "out_of_bounds", "outside"),
    "unknown_class": ("banana", BOARD, "unknown_class", "banana"),
}


def _annotation_cases(root: Path) -> list[Case]:
    from PIL import Image

    conv = root / "convert"
    conv.mkdir(parents=True, exist_ok=True)
    img_bytes = _encode(_pil(_scene(21, (W, H))), "JPEG", quality=90)
    (conv / "secret.jpg").write_bytes(img_bytes)  # outside every format folder: what ../ would reach
    ex = Image.Exif()
    ex[0x0112] = 6
    rotated = _encode(_pil(_scene(22, (H, W))), "JPEG", quality=90, exif=ex.tobytes())  # displays as W×H
    gray = _encode(_pil(_scene(23, (W, H))).convert("L"), "JPEG", quality=90)
    broken = img_bytes[: len(img_bytes) // 3]
    cases: list[Case] = []
    for fmt in FORMATS:
        d = conv / fmt
        (d / "images").mkdir(parents=True, exist_ok=True)
        ext = _EXT[fmt]
        flow = f"convert:{fmt}"

        def put(stem: str, images: list[_Img]) -> str:
            name = f"{stem}{ext}"
            (d / name).write_text(_WRITERS[fmt](images), encoding="utf-8")
            return name

        def image(name: str, data: bytes = img_bytes) -> str:
            (d / "images" / name).write_bytes(data)
            return name

        good = [_Img(image(f"good_{k}.jpg"), W, H, [("1", "board", BOARD), ("2", "column", COLUMN)]) for k in (1, 2)]
        if fmt == "labelme":
            for g in good:
                put(Path(g.name).stem, [g])
        else:
            put("good", good)
        for g in good:
            cases.append(Case(f"annotation/{fmt}/good_{g.name}", "annotation", flow, "good" + ext, "valid",
                              image=g.name, note="a clean image with a board and a column"))
        for stem, data, note in (("grayscale", gray, "grayscale JPEG"),
                                 ("exif_rotated", rotated, "EXIF orientation 6, annotated at its displayed size")):
            f = put(f"odd_{stem}", [_Img(image(f"{stem}.jpg", data), W, H, [("1", "board", BOARD)])])
            cases.append(Case(f"annotation/{fmt}/{stem}_image", "annotation", flow, f, "valid", image=f"{stem}.jpg",
                              note=note))

        for kind, (cls, pts, err, reason) in _PART_CASES.items():
            im = _Img(image(f"{kind}.jpg"), W, H, [("1", "column", COLUMN), ("2", cls, pts)])
            f = put(kind, [im])
            cases.append(Case(f"annotation/{fmt}/{kind}", "annotation", flow, f, "failure", "validate", err,
                              image=im.name, part_id=_pid(fmt, 1, "2"), reason=reason,
                              note="the file's other part (a column) stays valid"))
        if fmt in ("native", "labelstudio", "coco"):
            im = _Img(image("duplicate_id.jpg"), W, H, [("7", "board", BOARD), ("7", "column", COLUMN)])
            f = put("duplicate_id", [im])
            cases.append(Case(f"annotation/{fmt}/duplicate_id", "annotation", flow, f, "failure", "validate",
                              "duplicate_id", image=im.name, part_id="7", reason="7",
                              note="two parts with id 7: the first is kept"))
        dup = image("duplicate_image.jpg")
        if fmt == "labelme":
            put("duplicate_image_a", [_Img(dup, W, H, [("1", "board", BOARD)])])
            f = put("duplicate_image_b", [_Img(dup, W, H, [("1", "column", COLUMN)])])
        else:
            f = put("duplicate_image", [_Img(dup, W, H, [("1", "board", BOARD)]), _Img(dup, W, H, [("2", "column", COLUMN)])])
        cases.append(Case(f"annotation/{fmt}/duplicate_image", "annotation", flow, f, "failure", "validate",
                          "duplicate_image", image=dup, reason="more than once" if fmt != "labelme" else "also annotated",
                          note="the same image annotated twice: the first entry is kept"))
        for kind, name, err, reason, note in (
                ("missing_image", "absent.jpg", "image_missing", "not found", "the image file does not exist"),
                ("unreadable_image", image("broken.jpg", broken), "image_unreadable", "decode", "a truncated JPEG"),
                ("size_mismatch", image("size_mismatch.jpg"), "image_size_mismatch", "but the image is",
                 "annotated as 640x480, the file is 320x240")):
            size = (640, 480) if kind == "size_mismatch" else (W, H)
            f = put(kind, [_Img(name, *size, [("1", "board", BOARD)])])
            cases.append(Case(f"annotation/{fmt}/{kind}", "annotation", flow, f, "failure", "validate", err,
                              image=name, reason=reason, note=note))
        for kind, name, note in (("path_traversal", "../secret.jpg", "../ reaches a real image outside the folder"),
                                 ("absolute_path", str((conv / "secret.jpg").resolve()), "absolute path of a real image")):
            f = put(kind, [_Img(name, W, H, [("1", "board", BOARD)])])
            cases.append(Case(f"path/{fmt}/{kind}", "path", flow, f, "failure", "validate", "unsafe_path",
                              image=name, reason="refused", note=note))

        # whole-file problems: one malformed_file issue each, the other files go on
        files: dict[str, tuple[bytes, str, str]] = {
            "not_utf8": (b"\xff\xfe\x00\x81 not text \x80\x81", "not UTF-8", "binary bytes"),
        }
        if ext == ".json":
            files["malformed_json"] = (b'{"images": [{"image": "x.jpg", ', "malformed JSON", "JSON cut off")
            files["wrong_structure"] = (b"[1, 2, 3]" if fmt != "labelstudio" else b"42", "not a", "valid JSON, wrong shape")
            files["deep_nesting"] = (b"[" * 100_000 + b"]" * 100_000, "", "100000 nested lists")
        else:
            files["malformed_xml"] = (b"<annotations><image name='a.jpg'><polygon", "malformed XML", "XML cut off")
            files["wrong_structure"] = (b"<root><image/></root>", "not a CVAT", "XML, wrong root element")
            bomb = ('<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
                    + "".join(f'<!ENTITY lol{i} "{("&lol%s;" % (i - 1 if i > 1 else "")) * 10}">' for i in range(1, 9))
                    + ']><annotations>&lol8;</annotations>')
            files["xml_entity_bomb"] = (bomb.encode(), "DOCTYPE", "billion-laughs entity expansion")
        for stem, (data, reason, note) in files.items():
            (d / f"bad_{stem}{ext}").write_bytes(data)
            cases.append(Case(f"annotation/{fmt}/{stem}", "annotation", flow, f"bad_{stem}{ext}", "failure",
                              "validate", "malformed_file", image="", reason=reason or None, note=note))
        if fmt == "native":
            from signscale.annotate.common import MAX_FILE_BYTES

            with open(d / f"bad_enormous{ext}", "wb") as fh:  # sparse: no disk used
                fh.truncate(MAX_FILE_BYTES + 1)
            cases.append(Case(f"annotation/{fmt}/enormous_file", "annotation", flow, f"bad_enormous{ext}", "failure",
                              "validate", "malformed_file", image="", reason="larger than the limit",
                              note=f"a sparse file of {MAX_FILE_BYTES + 1} bytes: refused before reading"))
    return cases


# ------------------------------------------------------------------ catalogs
def _catalog_cases(root: Path) -> list[Case]:
    from signscale import workspace

    d = root / "catalogs"
    d.mkdir(parents=True, exist_ok=True)
    cases: list[Case] = []

    def load(path: Path) -> tuple[list[str], list[dict]]:
        with open(path, newline="", encoding="utf-8") as fh:
            r = csv.DictReader(fh)
            return list(r.fieldnames or []), list(r)

    def save(name: str, header: list[str], rows: list[dict]) -> str:
        with open(d / name, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        return f"catalogs/{name}"

    dh, drows = load(workspace.design_catalog_csv())
    ph, prows = load(workspace.parts_catalog_csv())

    def mutate(rows: list[dict], i: int, **changes) -> list[dict]:
        out = [dict(r) for r in rows]
        out[i].update(changes)
        return out

    # line numbers: header = line 1, rows[i] = line i + 2 (no multi-line cells in the bundled CSVs)
    f = save("design_missing_column.csv", [h for h in dh if h != "clearance_mm"], drows)
    cases.append(Case("catalog/design_missing_column", "catalog", "catalog", f, "failure", column="clearance_mm",
                      reason="clearance_mm", note="a required column is absent"))
    f = save("design_wrong_type.csv", dh, mutate(drows, 1, board_width_mm="wide"))
    cases.append(Case("catalog/design_wrong_type", "catalog", "catalog", f, "failure", line=3, column="board_width_mm",
                      reason="wide", note="a word in a millimetre column"))
    f = save("design_negative_size.csv", dh, mutate(drows, 2, board_height_mm="-500"))
    cases.append(Case("catalog/design_negative_size", "catalog", "catalog", f, "failure", line=4,
                      column="board_height_mm", reason="-500", note="negative board height"))
    f = save("design_duplicate_id.csv", dh, mutate(drows, 3, design_id=drows[0]["design_id"]))
    cases.append(Case("catalog/design_duplicate_id", "catalog", "catalog", f, "failure", line=5, column="design_id",
                      reason="duplicate", note="design_id of line 2 reused on line 5"))
    f = save("parts_negative_value.csv", ph, mutate(prows, 1, value_mm="-5"))
    cases.append(Case("catalog/parts_negative_value", "catalog", "catalog", f, "failure", line=3, column="value_mm",
                      reason="-5", note="negative standard value"))
    f = save("parts_duplicate_id.csv", ph, mutate(prows, 2, id=prows[0]["id"]))
    cases.append(Case("catalog/parts_duplicate_id", "catalog", "catalog", f, "failure", line=4, column="id",
                      reason="duplicate", note="id of line 2 reused on line 4"))
    (d / "empty.csv").write_bytes(b"")
    cases.append(Case("catalog/empty_file", "catalog", "catalog", "catalogs/empty.csv", "failure", reason="",
                      note="0-byte catalog: one file-level problem"))
    (d / "binary.csv").write_bytes(b"\x00\xff\xfe" + bytes(range(256)) * 8)
    cases.append(Case("catalog/binary_file", "catalog", "catalog", "catalogs/binary.csv", "failure", reason="",
                      note="random bytes: one file-level problem"))
    return cases


# ------------------------------------------------------------------ manifests with paths
def _manifest_cases(root: Path) -> list[Case]:
    from datetime import datetime, timezone

    from signscale import schema

    d = root / "manifests" / "registry_escape"
    d.mkdir(parents=True, exist_ok=True)
    row = {"model_id": "scene-evil", "stage": "scene", "path": "../../../../../../etc/hostname", "dataset_hash": "0",
           "params": "{}", "metrics": "{}", "files": "{}", "created_at": datetime(2025, 1, 1, tzinfo=timezone.utc),
           "parent_model": None, "promoted": False, "notes": None, "promoted_at": None, "imgsz": 64}
    abs_row = dict(row, model_id="scene-abs", path="/etc/hostname")
    schema.write_table([row, abs_row], d / "registry.parquet", "registry")
    return [Case("path/registry_row_traversal", "path", "registry", "manifests/registry_escape", "run_error",
                 error="RegistryError", image="scene-evil", reason="refused", note="row path ../../.. in registry.parquet"),
            Case("path/registry_row_absolute", "path", "registry", "manifests/registry_escape", "run_error",
                 error="RegistryError", image="scene-abs", reason="must be relative", note="row path /etc/hostname")]


def make_corpus(out: str | os.PathLike) -> list[dict[str, Any]]:
    """Write the whole corpus under ``out`` (see the module docstring) and return the manifest."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    cases = _image_cases(root) + _camera_cases(root) + _annotation_cases(root) + _catalog_cases(root) \
        + _manifest_cases(root)
    kinds = [c.kind for c in cases]
    dups = sorted({k for k in kinds if kinds.count(k) > 1})
    if dups:
        raise AssertionError(f"duplicate case kinds: {dups}")
    manifest = [asdict(c) for c in cases]
    text = json.dumps(manifest, indent=1, allow_nan=False, default=lambda o: None if isinstance(o, float) and
                      not math.isfinite(o) else str(o))
    (root / "manifest.json").write_text(text + "\n", encoding="utf-8")
    return manifest


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python tests/reliability/make_corpus.py OUT", file=sys.stderr)
        return 2
    manifest = make_corpus(argv[0])
    by = {}
    for c in manifest:
        by[(c["category"], c["expect"])] = by.get((c["category"], c["expect"]), 0) + 1
    print(f"{len(manifest)} cases in {argv[0]}")
    for (cat, exp), n in sorted(by.items()):
        print(f"  {cat:<11} {exp:<9} {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
