"""Fixture builders for the annotation tests: tiny images (cv2) and files in each tool's export shape.

A *spec* is a list of images ``{"name", "w", "h", "shapes": [shape...]}``; a shape is
``{"id", "label", "pts" (pixel (N, 2) list), "kind": "polygon" | "box", "group", "occluded",
"attrs"}``. The writers below serialise a spec the way each tool documents its export
(written here independently of signscale's own writers, so the readers are tested against the
documented shapes, not against themselves).
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import cv2
import numpy as np

W, H = 320, 240
BOARD = [[100.0, 40.0], [220.0, 50.0], [218.0, 120.0], [98.0, 112.0]]


def shape(id, label, pts, kind="polygon", group=None, occluded=False, attrs=None):
    return {"id": id, "label": label, "pts": [list(map(float, p)) for p in pts], "kind": kind,
            "group": group, "occluded": occluded, "attrs": dict(attrs or {})}


def good_shapes():
    """A board (group 1, aspect attribute), an occluded column box, an arrow box and a text polygon."""
    return [
        shape("b1", "Sign Board", BOARD, group=1, attrs={"aspect": "2.0"}),
        shape("c1", "support column", [[150, 120], [160, 120], [160, 238], [150, 238]], kind="box", group=1,
              occluded=True),
        shape("a1", "Arrow", [[120, 60], [140, 60], [140, 100], [120, 100]], kind="box"),
        shape("t1", "text", [[150, 60], [200, 62], [200, 80], [150, 78]]),
    ]


def good_spec(name="scene_a.jpg"):
    return [{"name": name, "w": W, "h": H, "shapes": good_shapes()}]


def paint_image(path: Path, spec_image: dict, seed: int = 0) -> Path:
    """An image whose boards are painted blue on a grey, slightly noisy background."""
    rng = np.random.default_rng(seed)
    img = rng.integers(60, 90, size=(spec_image["h"], spec_image["w"], 3), dtype=np.uint8)
    for s in spec_image["shapes"]:
        pts = np.asarray(s["pts"], dtype=float)
        if len(pts) >= 3 and np.all(np.isfinite(pts)) and s["label"].lower() in ("sign board", "board"):
            cv2.fillPoly(img, [np.round(pts).astype(np.int32)], (200, 90, 10))
    path.parent.mkdir(parents=True, exist_ok=True)
    ok = cv2.imwrite(str(path), img)
    assert ok
    return path


def paint_all(root: Path, spec) -> None:
    for k, im in enumerate(spec):
        if im.get("paint", True):
            paint_image(root / im["name"], im, seed=k)


# ---------------------------------------------------------------- CVAT for images 1.1
def cvat_xml(spec) -> str:
    out = ['<?xml version="1.0" encoding="utf-8"?>', "<annotations>", "  <version>1.1</version>",
           "  <meta><task><name>t</name><labels><label><name>Sign Board</name></label></labels></task></meta>"]
    for i, im in enumerate(spec):
        out.append(f'  <image id="{i}" name="{im["name"]}" width="{im["w"]}" height="{im["h"]}">')
        for s in im["shapes"]:
            common = f'label="{s["label"]}" occluded="{int(s["occluded"])}" source="manual" z_order="0"'
            if s["group"] is not None:
                common += f' group_id="{s["group"]}"'
            attrs = "".join(f'<attribute name="{k}">{v}</attribute>' for k, v in s["attrs"].items())
            if s["kind"] == "box":
                p = np.asarray(s["pts"])
                x1, y1 = p.min(axis=0)
                x2, y2 = p.max(axis=0)
                out.append(f'    <box {common} xtl="{x1}" ytl="{y1}" xbr="{x2}" ybr="{y2}" rotation="0.0">{attrs}</box>')
            else:
                pts = ";".join(f"{x},{y}" for x, y in s["pts"])
                out.append(f'    <polygon {common} points="{pts}">{attrs}</polygon>')
        out.append("  </image>")
    out.append("</annotations>")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- Label Studio JSON
def labelstudio_json(spec, upload_prefix: bool = True) -> str:
    tasks = []
    for i, im in enumerate(spec):
        w, h = im["w"], im["h"]
        result = []
        for s in im["shapes"]:
            base = {"id": s["id"], "from_name": "label", "to_name": "image", "original_width": w,
                    "original_height": h, "image_rotation": 0}
            p = np.asarray(s["pts"], dtype=float)
            if s["kind"] == "box":
                x1, y1 = p.min(axis=0)
                x2, y2 = p.max(axis=0)
                result.append({**base, "type": "rectanglelabels",
                               "value": {"x": x1 / w * 100, "y": y1 / h * 100, "width": (x2 - x1) / w * 100,
                                         "height": (y2 - y1) / h * 100, "rotation": 0,
                                         "rectanglelabels": [s["label"]]}})
            else:
                pts = [[x / w * 100, y / h * 100] for x, y in s["pts"]]
                result.append({**base, "type": "polygonlabels",
                               "value": {"points": pts, "closed": True, "polygonlabels": [s["label"]]}})
            if s["occluded"]:
                result.append({"id": s["id"], "type": "choices", "from_name": "occluded", "to_name": "image",
                               "value": {"choices": ["yes"]}})
            for k, v in s["attrs"].items():
                result.append({"id": s["id"], "type": "textarea", "from_name": k, "to_name": "image",
                               "value": {"text": [v]}})
        ref = f"/data/upload/3/{i:08x}-{im['name']}" if upload_prefix and "/" not in im["name"] else im["name"]
        tasks.append({"id": i + 1, "data": {"image": ref},
                      "annotations": [{"id": 100 + i, "was_cancelled": False, "result": result,
                                       "created_at": "2024-01-01T00:00:00Z"}],
                      "predictions": []})
    return json.dumps(tasks, indent=1)


# ---------------------------------------------------------------- LabelMe
def labelme_doc(im) -> str:
    shapes = []
    for s in im["shapes"]:
        p = np.asarray(s["pts"], dtype=float)
        if s["kind"] == "box":
            pts = [p.min(axis=0).tolist(), p.max(axis=0).tolist()]
            stype = "rectangle"
        else:
            pts, stype = s["pts"], "polygon"
        shapes.append({"label": s["label"], "points": pts, "group_id": s["group"], "description": "",
                       "shape_type": stype, "flags": {"occluded": s["occluded"]},
                       "attributes": s["attrs"]})
    return json.dumps({"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": im["name"],
                       "imageData": None, "imageHeight": im["h"], "imageWidth": im["w"]}, indent=1)


# ---------------------------------------------------------------- COCO
def coco_ann_id(image_index: int, shape_index: int) -> int:
    return 100 * image_index + shape_index + 1


def coco_json(spec) -> str:
    labels = sorted({s["label"] for im in spec for s in im["shapes"]})
    cat = {lab: i + 1 for i, lab in enumerate(labels)}
    images, anns = [], []
    for i, im in enumerate(spec):
        images.append({"id": i + 1, "file_name": im["name"], "width": im["w"], "height": im["h"]})
        for k, s in enumerate(im["shapes"]):
            p = np.asarray(s["pts"], dtype=float)
            x1, y1 = p.min(axis=0)
            x2, y2 = p.max(axis=0)
            ann = {"id": s.get("coco_id", coco_ann_id(i, k)), "image_id": i + 1, "category_id": cat[s["label"]],
                   "iscrowd": 0, "bbox": [x1, y1, x2 - x1, y2 - y1], "area": float((x2 - x1) * (y2 - y1)),
                   "attributes": {"occluded": s["occluded"], **s["attrs"]}}
            ann["segmentation"] = [] if s["kind"] == "box" else [p.reshape(-1).tolist()]
            anns.append(ann)
    return json.dumps({"images": images, "annotations": anns,
                       "categories": [{"id": v, "name": k, "supercategory": ""} for k, v in cat.items()]})


# ---------------------------------------------------------------- native
NATIVE_CLASS = {"sign board": "board", "support column": "column", "pole": "column", "arrow": "arrow", "text": "text_line"}


def native_json(spec) -> str:
    images = []
    for im in spec:
        parts = []
        for s in im["shapes"]:
            parts.append({"id": s["id"], "class": NATIVE_CLASS.get(s["label"].lower(), s["label"]), "frame": "image",
                          "quad": s["pts"], "occluded": s["occluded"], "attributes": s["attrs"],
                          **({"sign": f"g{s['group']}"} if s["group"] is not None else {})})
        images.append({"image": im["name"], "width": im["w"], "height": im["h"], "parts": parts})
    return json.dumps({"format": "signscale-native", "version": 1, "images": images}, indent=1)


def write_format(fmt: str, spec, folder: Path, name: str = "export", upload_prefix: bool = True) -> Path:
    """Write ``spec`` in format ``fmt`` into ``folder``; returns the file (LabelMe: the folder)."""
    folder.mkdir(parents=True, exist_ok=True)
    if fmt == "cvat":
        p = folder / f"{name}.xml"
        p.write_text(cvat_xml(spec), encoding="utf-8")
        return p
    if fmt == "labelme":
        for k, im in enumerate(spec):
            (folder / f"{name}_{k}.json").write_text(labelme_doc(im), encoding="utf-8")
        return folder
    if fmt == "labelstudio":
        text = labelstudio_json(spec, upload_prefix)
    else:
        text = {"coco": coco_json, "native": native_json}[fmt](spec)
    p = folder / f"{name}.json"
    p.write_text(text, encoding="utf-8")
    return p


def expected_pid(fmt: str, image_index: int, shape_index: int, spec_id: str) -> str:
    """The part id the reader gives a shape."""
    if fmt in ("cvat", "labelme"):
        return f"p{shape_index}"
    if fmt == "coco":
        return str(coco_ann_id(image_index, shape_index))
    return spec_id


def deep(spec):
    return copy.deepcopy(spec)


def rotated(pts, deg, pivot):
    t = math.radians(deg)
    r = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    p = np.asarray(pts, dtype=float)
    return (p - pivot) @ r.T + pivot
