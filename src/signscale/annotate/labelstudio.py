"""Label Studio JSON export: reader and writer.

Shape of the export (a list of tasks; a single task object is accepted too)::

    [{"id": 1,
      "data": {"image": "/data/upload/1/3f2a9c1d-scene_0001.jpg"},
      "annotations": [{"id": 7, "was_cancelled": false, "result": [
          {"id": "r1", "type": "polygonlabels", "from_name": "label", "to_name": "image",
           "original_width": 1280, "original_height": 720, "image_rotation": 0,
           "value": {"points": [[32.2, 11.2], [53.9, 13.2], [53.7, 41.7], [32.1, 40.3]],
                     "closed": true, "polygonlabels": ["Sign board"]}},
          {"id": "r2", "type": "rectanglelabels", "original_width": 1280, "original_height": 720,
           "value": {"x": 40.1, "y": 20.0, "width": 5.0, "height": 8.0, "rotation": 0,
                     "rectanglelabels": ["route number"]}},
          {"id": "r1", "type": "choices", "from_name": "occluded", "to_name": "image",
           "value": {"choices": ["yes"]}}
      ]}]}]

**Coordinates are percentages (0–100)** of ``original_width`` / ``original_height``;
rectangles rotate (degrees, clockwise) about their top-left corner. Per-region attribute
results (``choices``, ``textarea``, ``number``, ``rating``) share the region's ``id`` and become
attributes named by ``from_name``; an attribute named ``occluded`` sets the occluded flag.
The first non-cancelled annotation of a task is used (``predictions`` are ignored); a task
without one (never annotated, or every annotation cancelled) is left out as ``not_annotated``,
not read as a photo without signs. An annotation with an empty ``result`` means that.

Image name: ``data.image`` (or the key named by ``to_name``); a URL or ``/data/...`` path is
reduced to its file name (Label Studio's ``<8 hex>-`` upload prefix is tried with and without,
see :func:`signscale.annotate.validate.resolve_image`); a plain relative path is kept.

Write: one task per image, ``polygonlabels`` regions with percentages, region id = part id,
attributes as ``textarea`` results; the sign group is written as attribute ``sign``.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import parse_qs, unquote, urlparse

import numpy as np

from .. import schema
from .common import AnnotationFileError, Issue, ReadResult, as_float, box_corners, parse_json, read_text, to_points, truthy
from .frames import to_image_frame
from .labels import LabelMap, as_label_map
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

_REGION_TYPES = {"polygonlabels": "polygonlabels", "rectanglelabels": "rectanglelabels", "polygon": "polygonlabels",
                 "rectangle": "rectanglelabels"}
_ATTR_TYPES = ("choices", "textarea", "number", "rating", "taxonomy")


def image_name(ref: Any) -> str:
    """The image name of a task's ``data.image`` reference (see module docstring)."""
    if not isinstance(ref, str) or not ref:
        return ""
    u = urlparse(ref)
    if u.scheme in ("http", "https", "s3", "gs", "azure-blob") or ref.startswith("/data/"):
        q = parse_qs(u.query).get("d")
        path = unquote(q[0]) if q else unquote(u.path)
        return PurePosixPath(path).name
    return ref


def _attr_value(item: dict) -> Any:
    v = item.get("value") or {}
    for key in ("choices", "text", "number", "rating", "taxonomy"):
        if key in v:
            val = v[key]
            if isinstance(val, list) and len(val) == 1:
                val = val[0]
            return val
    return None


def loads(text: str, name: str = "<labelstudio>", label_map: LabelMap | dict | str | None = None) -> ReadResult:
    """Parse a Label Studio JSON export.

    Raises:
        AnnotationFileError: malformed JSON, not a list of tasks, or a task whose
            ``annotations`` or first annotation's ``result`` is not a list.
    """
    lm = as_label_map(label_map)
    doc = parse_json(text, name)
    if isinstance(doc, dict) and "data" in doc:
        doc = [doc]
    if not isinstance(doc, list) or not all(isinstance(t, dict) for t in doc):
        raise AnnotationFileError(f"{name}: not a Label Studio JSON export (expected a list of task objects "
                                  f"with \"data\" and \"annotations\")")
    res = ReadResult(AnnotationSet(source_format="labelstudio"))
    for ti, task in enumerate(doc):
        data = task.get("data") or {}
        listed = task.get("annotations") or task.get("completions") or []
        anns = [a for a in listed if isinstance(a, dict) and not a.get("was_cancelled")] \
            if isinstance(listed, list) else None
        results = (anns[0].get("result") or [] if anns else []) if anns is not None else None
        if not isinstance(results, list):  # the export's structure, like a task that is not an object
            what = "annotations" if anns is None else "result"
            raise AnnotationFileError(f"{name}: not a Label Studio JSON export (task #{ti}: \"{what}\" is a "
                                      f"{type(listed if anns is None else results).__name__}, not a list)")
        to_name = next((r.get("to_name") for r in results if isinstance(r, dict) and r.get("to_name")), "image")
        ref = data.get(to_name) if isinstance(data, dict) else None
        if ref is None and isinstance(data, dict):
            ref = data.get("image")
        img = image_name(ref)
        if not img:
            res.issues.append(Issue(name, "", None, "image_missing", f"task #{ti} (id {task.get('id')}) has no image "
                                                                     f"reference in data.{to_name}"))
            continue
        if not anns:  # never annotated, or every annotation cancelled: not a photo without signs
            why = "every annotation of it was cancelled" if listed else "it has no annotation"
            res.issues.append(Issue(name, img, None, "not_annotated",
                                    f"task #{ti} (id {task.get('id')}): {why}; left out, not taken as a photo "
                                    "without signs (annotate it, or give it an empty annotation to mean that)"))
            continue
        im = ImageAnnotation(img, 0, 0)
        res.annotations.images.append(im)
        attrs: dict[str, dict[str, Any]] = {}
        for r in results:
            if isinstance(r, dict) and r.get("type") in _ATTR_TYPES and r.get("id") is not None:
                attrs.setdefault(str(r["id"]), {})[str(r.get("from_name", r["type"]))] = _attr_value(r)
        for k, r in enumerate(results):
            if not isinstance(r, dict):
                res.issues.append(Issue(name, img, None, "bad_points", f"result #{k} is not an object"))
                continue
            rtype = _REGION_TYPES.get(str(r.get("type", "")))
            if r.get("type") in _ATTR_TYPES or r.get("type") in ("relation", "labels", None):
                continue
            pid = str(r.get("id", f"r{k}"))
            value = r.get("value") if isinstance(r.get("value"), dict) else {}
            labels = value.get(rtype or "", None) or value.get("labels") or []
            label = labels[0] if isinstance(labels, list) and labels else None
            issue = lambda err, msg: res.issues.append(Issue(name, img, pid, err, msg))  # noqa: B023,E731
            if label is not None and lm.ignored(str(label)):
                res.ignore(str(label))
                continue
            if rtype is None:
                issue("unsupported_shape", f"region type {r.get('type')!r} is not supported "
                                           f"(use polygonlabels or rectanglelabels)")
                continue
            if label is None:
                issue("unknown_class", f"region {pid!r} has no label")
                continue
            w, h = as_float(r.get("original_width")), as_float(r.get("original_height"))
            if not w or not h or w <= 0 or h <= 0:
                issue("missing_size", f"region {pid!r} has no positive original_width/original_height")
                continue
            if as_float(r.get("image_rotation") or 0) not in (0.0, None):
                issue("unsupported_shape", f"region {pid!r}: image_rotation={r.get('image_rotation')} is not supported")
                continue
            if im.width and (im.width, im.height) != (int(round(w)), int(round(h))):
                issue("image_size_mismatch", f"region {pid!r}: original size {w}×{h} differs from "
                                             f"{im.width}×{im.height} of other regions")
                continue
            im.width, im.height = int(round(w)), int(round(h))
            try:
                if rtype == "polygonlabels":
                    pts = to_points(value.get("points")) * np.array([w / 100.0, h / 100.0])
                else:
                    x, y = float(value["x"]) * w / 100, float(value["y"]) * h / 100
                    bw, bh = float(value["width"]) * w / 100, float(value["height"]) * h / 100
                    pts = box_corners(x, y, x + bw, y + bh, float(value.get("rotation") or 0), pivot="topleft")
            except (KeyError, TypeError, ValueError) as exc:
                issue("bad_points", f"region {pid!r}: cannot read coordinates: {exc}")
                continue
            a = dict(attrs.get(pid, {}))
            occluded = truthy(a.pop("occluded")) if "occluded" in a else False
            sign = a.pop("sign", None)
            im.parts.append(AnnotatedPart(pid, lm.resolve(str(label)) or str(label), pts, "image",
                                          sign_id=None if sign in (None, "") else str(sign),
                                          occluded=occluded, attributes=a))
    return res


def read(path: str | Path, label_map: LabelMap | dict | str | None = None) -> ReadResult:
    return loads(read_text(path), str(path), label_map)


def to_tasks(aset: AnnotationSet) -> list[dict[str, Any]]:
    """Label Studio tasks (the JSON export shape) for ``aset``."""
    aset = to_image_frame(aset)
    tasks = []
    for i, im in enumerate(aset.images):
        w, h = float(im.width), float(im.height)
        result = []
        for p in im.parts:
            pts = (np.asarray(p.quad) * np.array([100.0 / w, 100.0 / h])).tolist()
            result.append({"id": p.part_id, "type": "polygonlabels", "from_name": "label", "to_name": "image",
                           "original_width": int(im.width), "original_height": int(im.height), "image_rotation": 0,
                           "value": {"points": pts, "closed": True, "polygonlabels": [p.part]}})
            extra = dict(p.attributes)
            if p.occluded:
                extra["occluded"] = "true"
            if p.sign_id is not None:
                extra["sign"] = p.sign_id
            for k, v in extra.items():
                result.append({"id": p.part_id, "type": "textarea", "from_name": str(k), "to_name": "image",
                               "value": {"text": [v if isinstance(v, str) else json.dumps(v)]}})
        tasks.append({"id": i + 1, "data": {"image": im.image},
                      "annotations": [{"id": i + 1, "was_cancelled": False, "result": result}], "predictions": []})
    return tasks


def dumps(aset: AnnotationSet) -> str:
    return json.dumps(to_tasks(aset), indent=1, ensure_ascii=False) + "\n"


def save(aset: AnnotationSet, path: str | Path) -> Path:
    return schema.atomic_write_text(path, dumps(aset))
