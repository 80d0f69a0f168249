"""The native annotation format: one JSON document per set, the editable source of truth.

Example (``annotations/<set>/annotations.json``)::

    {
      "format": "signscale-native",
      "version": 1,
      "images": [
        {
          "image": "scene_0001.jpg", "width": 1280, "height": 720,
          "parts": [
            {"id": "s0-board", "class": "board", "frame": "image", "sign": "s0",
             "quad": [[412.0, 80.5], [690.2, 95.1], [688.0, 300.3], [410.7, 290.0]]},
            {"id": "s0-arrow-0", "class": "arrow", "frame": "board", "board": "s0-board",
             "sign": "s0", "quad": [[0.1, 0.4], [0.2, 0.4], [0.2, 0.9], [0.1, 0.9]],
             "occluded": false, "attributes": {"kind": "straight"}}
          ]
        }
      ]
    }

Fields of an image: ``image`` (path relative to the image root, POSIX separators; never
absolute, never ``..``), ``width`` and ``height`` (pixels, after EXIF orientation; 0 = take them
from the file), ``parts``.

Fields of a part: ``id`` (unique in the image), ``class`` (see
:data:`signscale.vocab.PART_CLASSES`), ``frame`` (``image`` | ``board``), ``quad`` (4 corners
TL, TR, BR, BL; pixels for ``image``, normalised board u, v for ``board``), ``board`` (the id
of the board part whose quad defines the board frame; required for ``frame: board``; on an
image-frame arrow/route_shield/text_line/sub_panel it names the board the part lies on),
``sign`` (group id of the sign the part belongs to; optional), ``occluded`` (bool, default
false), ``attributes`` (free JSON object, default ``{}``; on a board, ``aspect`` = board
width / height is used to rectify it).

Frames: ``image`` = pixels, x right, y down, origin at the top-left corner of the top-left
pixel. ``board`` = (u, v) ∈ [0, 1]² of the fronto-parallel board: (0, 0) = the board quad's TL
corner, (1, 0) TR, (1, 1) BR, (0, 1) BL; a board point maps to pixels through the homography
that sends the unit square onto the board quad (:mod:`signscale.annotate.frames`).

Optional top-level ``meta`` (object): ``images_root`` (folder of the images, relative to the
JSON file; ``signscale convert`` writes ``"images"``) and ``source_format`` (the tool the set
came from). Without ``images_root`` the images are looked up next to the JSON file, then in
its ``images/`` folder.

:func:`load`/:func:`loads` are strict (any malformed item fails the file);
:func:`read`/:func:`loads_result` are the lenient readers used by ``signscale convert`` (a
malformed part becomes an issue; geometry is checked by
:mod:`signscale.annotate.validate`).

The table form (schema ``annotations``) has one row per part; :func:`to_table` and
:func:`from_table` convert both ways without loss.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from .. import schema
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

if TYPE_CHECKING:
    from .common import ReadResult

FORMAT = "signscale-native"
VERSION = 1


class NativeFormatError(ValueError):
    """The document is not a valid native annotation file (names the item and problem);
    ``kind`` is the issue's error kind when a part is refused for it."""

    def __init__(self, message: str, kind: str = "bad_points"):
        super().__init__(message)
        self.kind = kind


def _part_to_json(p: AnnotatedPart) -> dict[str, Any]:
    d: dict[str, Any] = {"id": p.part_id, "class": p.part, "frame": p.frame,
                         "quad": [[float(x), float(y)] for x, y in np.asarray(p.quad).reshape(-1, 2)]}
    if p.sign_id is not None:
        d["sign"] = p.sign_id
    if p.board_id is not None:
        d["board"] = p.board_id
    if p.occluded:
        d["occluded"] = True
    if p.attributes:
        d["attributes"] = p.attributes
    return d


def dumps(aset: AnnotationSet) -> str:
    doc = {"format": FORMAT, "version": VERSION,
           "images": [{"image": im.image, "width": int(im.width), "height": int(im.height),
                       "parts": [_part_to_json(p) for p in im.parts]} for im in aset.images]}
    if aset.meta:
        doc["meta"] = aset.meta
    return json.dumps(doc, indent=1, ensure_ascii=False) + "\n"


def save(aset: AnnotationSet, path: str | Path) -> Path:
    """Write ``aset`` as a native JSON file, atomically."""
    return schema.atomic_write_text(path, dumps(aset))


def _parse_part(raw: Any, where: str) -> AnnotatedPart:
    if not isinstance(raw, dict):
        raise NativeFormatError(f"{where}: a part must be an object, got {type(raw).__name__}")
    for key in ("id", "class", "quad"):
        if key not in raw:
            raise NativeFormatError(f"{where}: part is missing {key!r}")
    if not isinstance(raw["id"], (str, int)) or isinstance(raw["id"], bool) or str(raw["id"]).strip() == "":
        raise NativeFormatError(f"{where}: part id {raw['id']!r} must be a non-empty string or an integer",
                                "bad_attribute")
    occluded = raw.get("occluded", False)
    if occluded is None or occluded in (0, 1):  # null: not given; 0 / 1 as true / false
        occluded = bool(occluded)
    if not isinstance(occluded, bool):  # the string "false" is truthy: it would mark the part occluded
        raise NativeFormatError(f"{where}: occluded must be true or false, got {occluded!r}", "bad_attribute")
    quad = raw["quad"]
    try:
        arr = np.asarray(quad, dtype=float)
    except (TypeError, ValueError):
        raise NativeFormatError(f"{where}: quad is not a list of numbers") from None
    if arr.ndim == 1 and arr.size % 2 == 0:
        arr = arr.reshape(-1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise NativeFormatError(f"{where}: quad must be a list of [x, y] points")
    attrs = raw.get("attributes") or {}
    if not isinstance(attrs, dict):
        raise NativeFormatError(f"{where}: attributes must be an object")
    return AnnotatedPart(part_id=str(raw["id"]), part=str(raw["class"]), quad=arr,
                         frame=str(raw.get("frame", "image")),
                         sign_id=None if raw.get("sign") is None else str(raw["sign"]),
                         board_id=None if raw.get("board") is None else str(raw["board"]),
                         occluded=occluded, attributes=attrs)


def loads(text: str, name: str = "<native>") -> AnnotationSet:
    """Parse a native document. Vertex counts and geometry are checked later by validation."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise NativeFormatError(f"{name}: malformed JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise NativeFormatError(f"{name}: not a {FORMAT} document (missing \"format\": \"{FORMAT}\")")
    if doc.get("version") != VERSION:
        raise NativeFormatError(f"{name}: unsupported version {doc.get('version')!r} (expected {VERSION})")
    images = doc.get("images")
    if not isinstance(images, list):
        raise NativeFormatError(f"{name}: \"images\" must be a list")
    out = AnnotationSet(source_format="native", meta=doc.get("meta") or {})
    for i, im in enumerate(images):
        where = f"{name}: images[{i}]"
        if not isinstance(im, dict) or "image" not in im:
            raise NativeFormatError(f"{where}: needs an \"image\" field")
        try:
            w, h = int(im.get("width", 0)), int(im.get("height", 0))
        except (TypeError, ValueError, OverflowError):  # OverflowError: an infinite size (JSON Infinity)
            raise NativeFormatError(f"{where}: width/height must be integers") from None
        parts_raw = im.get("parts", [])
        if not isinstance(parts_raw, list):
            raise NativeFormatError(f"{where}: \"parts\" must be a list")
        parts = [_parse_part(p, f"{where}.parts[{j}]") for j, p in enumerate(parts_raw)]
        out.images.append(ImageAnnotation(image=str(im["image"]), width=w, height=h, parts=parts))
    return out


def load(path: str | Path) -> AnnotationSet:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise NativeFormatError(f"{path}: not UTF-8 text") from None
    return loads(text, str(path))


def to_table(aset: AnnotationSet) -> pa.Table:
    rows = []
    for im in aset.images:
        for p in im.parts:
            rows.append({"image": im.image, "width": int(im.width), "height": int(im.height),
                         "part_id": p.part_id, "sign_id": p.sign_id, "part": p.part, "frame": p.frame,
                         "board_id": p.board_id, "quad": [float(v) for v in np.asarray(p.quad).reshape(-1)],
                         "occluded": bool(p.occluded),
                         "attributes": json.dumps(p.attributes, ensure_ascii=False) if p.attributes else None,
                         "source_format": aset.source_format})
    return schema.to_table(rows, "annotations")


def from_table(table: pa.Table) -> AnnotationSet:
    table = schema.validate(table, "annotations")
    by_image: dict[str, ImageAnnotation] = {}
    fmt = "native"
    for r in table.to_pylist():
        fmt = r["source_format"]
        im = by_image.get(r["image"])
        if im is None:
            im = by_image[r["image"]] = ImageAnnotation(r["image"], r["width"], r["height"])
        im.parts.append(AnnotatedPart(r["part_id"], r["part"], np.asarray(r["quad"]).reshape(4, 2), r["frame"],
                                      r["sign_id"], r["board_id"], r["occluded"],
                                      json.loads(r["attributes"]) if r["attributes"] else {}))
    return AnnotationSet(list(by_image.values()), source_format=fmt)


def loads_result(text: str, name: str = "<native>") -> "ReadResult":
    """Lenient parse for conversion: a malformed part or image entry becomes an issue, not an error.

    Raises:
        AnnotationFileError: bad JSON, not a native document, wrong version, no image list.
    """
    from .common import AnnotationFileError, Issue, ReadResult, parse_json

    doc = parse_json(text, name)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise AnnotationFileError(f"{name}: not a {FORMAT} document (missing \"format\": \"{FORMAT}\")")
    if doc.get("version") != VERSION:
        raise AnnotationFileError(f"{name}: unsupported version {doc.get('version')!r} (expected {VERSION})")
    images = doc.get("images")
    if not isinstance(images, list):
        raise AnnotationFileError(f"{name}: \"images\" must be a list")
    meta = doc.get("meta") if isinstance(doc.get("meta"), dict) else {}
    res = ReadResult(AnnotationSet(source_format=str(meta.get("source_format", "native")), meta=meta))
    for i, im in enumerate(images):
        where = f"images[{i}]"
        if not isinstance(im, dict) or not isinstance(im.get("image"), str):
            res.issues.append(Issue(name, "", None, "image_missing", f"{where} needs an \"image\" file name"))
            continue
        img = im["image"]
        try:
            w, h = int(im.get("width") or 0), int(im.get("height") or 0)
        except (TypeError, ValueError, OverflowError):  # OverflowError: an infinite size (JSON Infinity)
            res.issues.append(Issue(name, img, None, "missing_size", f"{where}: width/height must be integers"))
            continue
        parts_raw = im.get("parts", [])
        if not isinstance(parts_raw, list):
            res.issues.append(Issue(name, img, None, "bad_points", f"{where}: \"parts\" must be a list"))
            continue
        out = ImageAnnotation(img, w, h)
        for j, raw in enumerate(parts_raw):
            try:
                out.parts.append(_parse_part(raw, f"{where}.parts[{j}]"))
            except NativeFormatError as exc:
                pid = str(raw.get("id")) if isinstance(raw, dict) and raw.get("id") is not None else None
                res.issues.append(Issue(name, img, pid, exc.kind, str(exc)))
        res.annotations.images.append(out)
    return res


def read(path: str | Path) -> "ReadResult":
    """:func:`loads_result` of a file (size-capped, UTF-8)."""
    from .common import read_text

    return loads_result(read_text(path), str(path))
