"""COCO object-detection JSON: reader and writer.

Shape of the file::

    {"images": [{"id": 1, "file_name": "scene_0001.jpg", "width": 1280, "height": 720}],
     "annotations": [{"id": 10, "image_id": 1, "category_id": 1, "iscrowd": 0,
                      "segmentation": [[412.0, 80.5, 690.2, 95.1, 688.0, 300.3, 410.7, 290.0]],
                      "bbox": [410.7, 80.5, 279.5, 219.8], "area": 56000.0,
                      "attributes": {"occluded": false, "aspect": 2.5}}],
     "categories": [{"id": 1, "name": "sign board", "supercategory": ""}]}

Coordinates are absolute pixels. An annotation's quad is its polygon ``segmentation`` (a
single polygon of 4 points) when present, else its ``bbox`` ``[x, y, w, h]`` as a box.
Several polygons in one annotation are ``vertex_count`` errors; RLE segmentations (crowd
regions) are ``unsupported_shape``. ``attributes`` (as written by CVAT's COCO export): key
``occluded`` sets the flag, key ``sign`` the sign group, the rest become attributes. Part ids
are the annotation ids (as strings). Category names go through the label map.

Write: categories = :data:`signscale.vocab.PART_CLASSES` (ids from 1), one polygon
annotation per part with bbox and area, attributes (with ``occluded`` and ``sign``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .. import schema, vocab
from .common import AnnotationFileError, Issue, ReadResult, as_float, box_corners, parse_json, read_text, to_points, truthy
from .frames import to_image_frame
from .labels import LabelMap, as_label_map
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation


def loads(text: str, name: str = "<coco>", label_map: LabelMap | dict | str | None = None) -> ReadResult:
    """Parse a COCO JSON document.

    Raises:
        AnnotationFileError: malformed JSON or missing ``images`` / ``annotations`` lists.
    """
    lm = as_label_map(label_map)
    doc = parse_json(text, name)
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list) or \
            not isinstance(doc.get("annotations"), list):
        raise AnnotationFileError(f"{name}: not a COCO file (needs \"images\" and \"annotations\" lists)")
    res = ReadResult(AnnotationSet(source_format="coco"))
    cats: dict[Any, str] = {}
    twice: dict[Any, list[str]] = {}  # a category id given with two names: which is meant is not known
    for c in doc.get("categories") or []:
        if isinstance(c, dict) and "id" in c:
            cname = str(c.get("name", ""))
            try:
                if c["id"] in cats and cats[c["id"]] != cname:
                    twice.setdefault(c["id"], [cats[c["id"]]]).append(cname)
                cats.setdefault(c["id"], cname)
            except TypeError:  # an unhashable id names no category
                continue
    by_id: dict[Any, ImageAnnotation] = {}
    for k, img in enumerate(doc["images"]):
        if not isinstance(img, dict) or "id" not in img:
            res.issues.append(Issue(name, "", None, "image_missing", f"images[{k}] has no id"))
            continue
        fname = str(img.get("file_name") or "")
        if img["id"] in by_id:
            res.issues.append(Issue(name, fname, None, "duplicate_id", f"image id {img['id']!r} is used twice "
                                                                       f"({by_id[img['id']].image!r} and {fname!r})"))
            continue
        im = ImageAnnotation(fname, int(as_float(img.get("width")) or 0), int(as_float(img.get("height")) or 0))
        by_id[img["id"]] = im
        res.annotations.images.append(im)
    seen: set[Any] = set()
    for k, ann in enumerate(doc["annotations"]):
        if not isinstance(ann, dict):
            res.issues.append(Issue(name, "", None, "bad_points", f"annotations[{k}] is not an object"))
            continue
        pid = str(ann.get("id", f"a{k}"))
        im = by_id.get(ann.get("image_id"))
        img_name = im.image if im else ""
        issue = lambda err, msg: res.issues.append(Issue(name, img_name, pid, err, msg))  # noqa: B023,E731
        if im is None:
            issue("unknown_image", f"annotation {pid} refers to image_id {ann.get('image_id')!r}, not in \"images\"")
            continue
        if "id" in ann:  # an annotation without an id gets a made-up one (a<k>): no duplicate
            try:
                dup = ann["id"] in seen
                seen.add(ann["id"])
            except TypeError:
                dup = False
            if dup:
                issue("duplicate_id", f"annotation id {pid} is used more than once")
                continue
        if ann.get("category_id") in twice:
            names = ", ".join(repr(n) for n in twice[ann["category_id"]])
            issue("unknown_class", f"annotation {pid}: category_id {ann['category_id']!r} names two categories "
                                   f"({names}) in \"categories\": which one is meant is not known")
            continue
        if ann.get("category_id") not in cats:
            issue("unknown_class", f"annotation {pid}: category_id {ann.get('category_id')!r} is not in \"categories\"")
            continue
        label = cats[ann["category_id"]]
        if lm.ignored(label):
            res.ignore(label)
            continue
        seg = ann.get("segmentation")
        try:
            if isinstance(seg, dict) or (ann.get("iscrowd") and seg):
                issue("unsupported_shape", f"annotation {pid}: RLE / crowd segmentation is not supported")
                continue
            if isinstance(seg, list) and seg:
                polys = seg if all(isinstance(s, list) for s in seg) else [seg]
                if len(polys) != 1:
                    issue("vertex_count", f"annotation {pid}: {len(polys)} polygons; a part needs one 4-point polygon")
                    continue
                pts: Any = to_points(polys[0])
            elif isinstance(ann.get("bbox"), list) and len(ann["bbox"]) == 4:
                x, y, w, h = (float(v) for v in ann["bbox"])
                if not (w > 0 and h > 0):
                    issue("bad_points", f"annotation {pid}: bbox {ann['bbox']} has a width or height that is not "
                                        "positive (COCO's bbox is [x, y, width, height])")
                    continue
                pts = box_corners(x, y, x + w, y + h)
            else:
                issue("bad_points", f"annotation {pid}: neither a polygon segmentation nor a bbox [x, y, w, h]")
                continue
        except (TypeError, ValueError) as exc:
            issue("bad_points", f"annotation {pid}: cannot read coordinates: {exc}")
            continue
        attrs = dict(ann["attributes"]) if isinstance(ann.get("attributes"), dict) else {}
        occluded = truthy(attrs.pop("occluded")) if "occluded" in attrs else False
        sign = attrs.pop("sign", None)
        im.parts.append(AnnotatedPart(pid, lm.resolve(label) or label, pts, "image",
                                      sign_id=None if sign in (None, "") else str(sign),
                                      occluded=occluded, attributes=attrs))
    return res


def read(path: str | Path, label_map: LabelMap | dict | str | None = None) -> ReadResult:
    return loads(read_text(path), str(path), label_map)


def to_document(aset: AnnotationSet) -> dict[str, Any]:
    """The COCO document of ``aset`` (see module docstring)."""
    aset = to_image_frame(aset)
    cat_id = {c: i + 1 for i, c in enumerate(vocab.PART_CLASSES)}
    images, anns = [], []
    for i, im in enumerate(aset.images):
        images.append({"id": i + 1, "file_name": im.image, "width": int(im.width), "height": int(im.height)})
        for p in im.parts:
            q = np.asarray(p.quad, dtype=float)
            x1, y1 = q.min(axis=0)
            x2, y2 = q.max(axis=0)
            x, y = q[:, 0], q[:, 1]
            area = abs(0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
            attrs = dict(p.attributes)
            attrs["occluded"] = bool(p.occluded)
            if p.sign_id is not None:
                attrs["sign"] = p.sign_id
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": cat_id.get(p.part, 0),
                         "segmentation": [q.reshape(-1).tolist()], "area": area, "iscrowd": 0,
                         "bbox": [float(x1), float(y1), float(x2 - x1), float(y2 - y1)], "attributes": attrs})
    return {"info": {"description": "signscale annotations"}, "images": images, "annotations": anns,
            "categories": [{"id": i, "name": c, "supercategory": ""} for c, i in cat_id.items()]}


def dumps(aset: AnnotationSet) -> str:
    return json.dumps(to_document(aset), indent=1, ensure_ascii=False) + "\n"


def save(aset: AnnotationSet, path: str | Path) -> Path:
    return schema.atomic_write_text(path, dumps(aset))
