"""LabelMe JSON (one file per image): reader and writer.

Shape of a file::

    {"version": "5.4.1", "flags": {},
     "shapes": [{"label": "sign board", "points": [[412.0, 80.5], [690.2, 95.1], [688.0, 300.3], [410.7, 290.0]],
                 "group_id": 1, "description": "", "shape_type": "polygon", "flags": {"occluded": false},
                 "attributes": {"aspect": 2.5}}],
     "imagePath": "scene_0001.jpg", "imageData": null, "imageHeight": 720, "imageWidth": 1280}

Points are absolute pixels. ``shape_type`` ``polygon`` (4 points) and ``rectangle`` (2 opposite
corners) are read; other types (circle, line, linestrip, point, mask) are
``unsupported_shape``. ``group_id`` → ``sign_id = "g<id>"``. Shape ``flags`` (booleans): the flag
``occluded`` sets the occluded flag, the others become attributes; an ``attributes`` object
(kept by LabelMe as extra shape data) and a non-empty ``description`` also become attributes.
Part ids are ``p<k>`` (shape index). ``imagePath`` is relative to the JSON file's folder (or to
``--images``); ``../`` and absolute paths are refused by validation. ``imageData`` is not used.

Write: one JSON per image named after the image (``<image path without suffix>.json``, or
``<image path>.json`` for a second image of one stem: ``a.jpg`` and ``a.png``), every
part as a polygon, ``group_id`` numbered per sign, attributes in ``attributes``.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from .. import schema
from .common import AnnotationFileError, Issue, ReadResult, as_float, box_corners, parse_json, read_text, to_points, truthy
from .frames import to_image_frame
from .labels import LabelMap, as_label_map
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

VERSION = "5.4.1"


def loads(text: str, name: str = "<labelme>", label_map: LabelMap | dict | str | None = None) -> ReadResult:
    """Parse one LabelMe JSON document.

    Raises:
        AnnotationFileError: malformed JSON, or no ``shapes`` list / ``imagePath``.
    """
    lm = as_label_map(label_map)
    doc = parse_json(text, name)
    if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list) or "imagePath" not in doc:
        raise AnnotationFileError(f"{name}: not a LabelMe file (needs \"shapes\" list and \"imagePath\")")
    img = str(doc.get("imagePath") or "").replace("\\", "/")
    w, h = as_float(doc.get("imageWidth")), as_float(doc.get("imageHeight"))
    im = ImageAnnotation(img, int(w or 0), int(h or 0))
    res = ReadResult(AnnotationSet(source_format="labelme", images=[im]))
    for k, sh in enumerate(doc["shapes"]):
        pid = f"p{k}"
        issue = lambda err, msg: res.issues.append(Issue(name, img, pid, err, msg))  # noqa: B023,E731
        if not isinstance(sh, dict):
            issue("bad_points", f"shape #{k} is not an object")
            continue
        label = sh.get("label")
        if not isinstance(label, str) or not label.strip():
            issue("unknown_class", f"shape #{k} has no label")
            continue
        if lm.ignored(label):
            res.ignore(label)
            continue
        stype = sh.get("shape_type") or "polygon"
        try:
            if stype == "polygon":
                pts: Any = to_points(sh.get("points"))
            elif stype == "rectangle":
                p = to_points(sh.get("points"))
                if len(p) != 2:
                    raise ValueError(f"a rectangle needs 2 points, got {len(p)}")
                (x1, y1), (x2, y2) = p.min(axis=0), p.max(axis=0)
                pts = box_corners(x1, y1, x2, y2)
            else:
                issue("unsupported_shape", f"shape_type {stype!r} of {label!r} is not supported "
                                           f"(use polygon or rectangle)")
                continue
        except ValueError as exc:
            issue("bad_points", f"shape #{k} ({label!r}): {exc}")
            continue
        flags = sh.get("flags") if isinstance(sh.get("flags"), dict) else {}
        attrs: dict[str, Any] = {}
        if isinstance(sh.get("attributes"), dict):
            attrs.update(sh["attributes"])
        attrs.update({k2: v for k2, v in flags.items() if k2 != "occluded"})
        if isinstance(sh.get("description"), str) and sh["description"].strip():
            attrs["description"] = sh["description"]
        gid = sh.get("group_id")
        im.parts.append(AnnotatedPart(pid, lm.resolve(label) or label, pts, "image",
                                      sign_id=None if gid in (None, "") else f"g{gid}",
                                      occluded=truthy(flags.get("occluded", False)), attributes=attrs))
    return res


def read(path: str | Path, label_map: LabelMap | dict | str | None = None) -> ReadResult:
    return loads(read_text(path), str(path), label_map)


def to_document(im: ImageAnnotation, image_path: str | None = None) -> dict[str, Any]:
    """The LabelMe document of one image (image-frame parts)."""
    groups: dict[str, int] = {}
    shapes = []
    for p in im.parts:
        shapes.append({"label": p.part, "points": np.asarray(p.quad, dtype=float).tolist(),
                       "group_id": None if p.sign_id is None else groups.setdefault(p.sign_id, len(groups) + 1),
                       "description": "", "shape_type": "polygon", "flags": {"occluded": bool(p.occluded)},
                       "attributes": dict(p.attributes)})
    return {"version": VERSION, "flags": {}, "shapes": shapes, "imagePath": image_path or im.image,
            "imageData": None, "imageHeight": int(im.height), "imageWidth": int(im.width)}


def json_name(image: str) -> str:
    """The file name the writer uses for an image's document."""
    return str(PurePosixPath(image).with_suffix(".json"))


def dumps(aset: AnnotationSet) -> dict[str, str]:
    """``{json file name: document text}`` for every image of ``aset`` (``<image without
    suffix>.json``; ``<image>.json`` for a second image of the same stem).

    ``imagePath`` is written relative to the JSON file (the file sits where its image would, so
    it is the image's file name).
    """
    aset = to_image_frame(aset)
    out: dict[str, str] = {}
    for im in aset.images:
        name, k = json_name(im.image), 1
        if name in out:  # a.jpg and a.png: the second keeps its suffix (a.png.json), none is lost
            name = f"{im.image}.json"
        while name in out:  # that name taken too (an image a.png.jpg before a.png)
            k += 1
            name = f"{im.image}.{k}.json"
        out[name] = json.dumps(to_document(im, PurePosixPath(im.image).name), indent=1, ensure_ascii=False) + "\n"
    return out


def save(aset: AnnotationSet, folder: str | Path) -> list[Path]:
    """Write one LabelMe JSON per image under ``folder`` (atomically); returns the paths."""
    folder = Path(folder)
    return [schema.atomic_write_text(folder / rel, text) for rel, text in dumps(aset).items()]
