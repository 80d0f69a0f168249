"""CVAT for images 1.1 XML: reader and writer.

Shape of the export (``annotations.xml`` of a CVAT "CVAT for images 1.1" export)::

    <annotations>
      <version>1.1</version>
      <meta><task>... <labels><label><name>board</name>...</label></labels></task></meta>
      <image id="0" name="scene_0001.jpg" width="1280" height="720">
        <polygon label="sign board" occluded="0" source="manual" z_order="0" group_id="1"
                 points="412.0,80.5;690.2,95.1;688.0,300.3;410.7,290.0">
          <attribute name="aspect">2.5</attribute>
        </polygon>
        <box label="route number" occluded="1" xtl="10" ytl="20" xbr="40" ybr="50" rotation="0"/>
      </image>
    </annotations>

Read: ``<polygon>`` (4 points expected) and ``<box>`` (``rotation``: degrees clockwise about
the box centre) become image-frame parts; ``occluded`` → the occluded flag; child
``<attribute>`` elements → attributes (string values); ``group_id`` → ``sign_id = "g<id>"``.
Part ids are ``p<k>`` (k = shape index in the image; CVAT exports carry no shape ids). Other
shapes (polyline, points, ellipse, mask, cuboid, skeleton) are reported as
``unsupported_shape``, as is any other element in an ``<image>``; ``<tag>`` elements are ignored,
``<track>`` elements (a CVAT for video export) give one ``unsupported_shape`` issue for the file. Labels go through the
:class:`~signscale.annotate.labels.LabelMap`.

Write: every part as a ``<polygon>`` with its class name as label (board-frame parts mapped to
pixels), ``group_id`` numbered per sign, attributes as ``<attribute>`` children.

XML with a DOCTYPE or entity declarations is refused (no entity expansion from untrusted files).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from .. import schema, vocab
from .common import AnnotationFileError, Issue, ReadResult, as_float, box_corners, read_text, truthy
from .frames import to_image_frame
from .labels import LabelMap, as_label_map
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

_UNSUPPORTED = ("polyline", "points", "ellipse", "mask", "cuboid", "skeleton")


def _parse_points(text: str) -> list[list[float]]:
    pts = []
    for pair in (text or "").strip().split(";"):
        if not pair.strip():
            continue
        xy = pair.split(",")
        if len(xy) != 2:
            raise ValueError(f"point {pair!r} is not 'x,y'")
        pts.append([float(xy[0]), float(xy[1])])
    return pts


def loads(text: str, name: str = "<cvat>", label_map: LabelMap | dict | str | None = None) -> ReadResult:
    """Parse a CVAT for images 1.1 document.

    Raises:
        AnnotationFileError: malformed XML, a DOCTYPE/ENTITY declaration, or no <annotations> root.
    """
    lm = as_label_map(label_map)
    head = text[:4096].upper()
    if "<!DOCTYPE" in head or "<!ENTITY" in text.upper():
        raise AnnotationFileError(f"{name}: XML with DOCTYPE/ENTITY declarations is refused")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise AnnotationFileError(f"{name}: malformed XML: {exc}") from None
    if root.tag != "annotations":
        raise AnnotationFileError(f"{name}: not a CVAT for images export (root element <{root.tag}>, "
                                  f"expected <annotations>)")
    res = ReadResult(AnnotationSet(source_format="cvat", meta={}))
    tracks = root.findall("track")
    if tracks:  # a CVAT for video export: its shapes are per frame, not per image
        res.issues.append(Issue(name, "", None, "unsupported_shape",
                                f"{len(tracks)} <track> element(s) not read: a CVAT for video export; export the "
                                "task as \"CVAT for images 1.1\""))
    for k_img, el in enumerate(root.iter("image")):
        img_name = el.get("name") or ""
        w, h = as_float(el.get("width")), as_float(el.get("height"))
        im = ImageAnnotation(img_name, int(w or 0), int(h or 0))
        res.annotations.images.append(im)
        for k, shape in enumerate(list(el)):
            pid = f"p{k}"
            tag = shape.tag
            issue = lambda err, msg: res.issues.append(Issue(name, img_name, pid, err, msg))  # noqa: B023,E731
            if tag in ("tag",):
                continue
            label = shape.get("label")
            if label is None:
                issue("unknown_class", f"<{tag}> #{k} has no label")
                continue
            if lm.ignored(label):
                res.ignore(label)
                continue
            if tag in _UNSUPPORTED:
                issue("unsupported_shape", f"<{tag} label={label!r}> is not supported (use a polygon or box)")
                continue
            try:
                if tag == "polygon":
                    pts: Any = _parse_points(shape.get("points", ""))
                elif tag == "box":
                    vals = [float(shape.get(a, "nan")) for a in ("xtl", "ytl", "xbr", "ybr")]
                    if not (vals[2] > vals[0] and vals[3] > vals[1]):
                        issue("bad_points", f"<box label={label!r}>: xbr, ybr must lie right of and below "
                                            f"xtl, ytl (got {vals})")
                        continue
                    pts = box_corners(*vals, rotation_deg=float(shape.get("rotation") or 0.0), pivot="center")
                else:
                    issue("unsupported_shape", f"<{tag} label={label!r}> is not a CVAT shape (polygon or box read)")
                    continue
            except ValueError as exc:
                issue("bad_points", f"<{tag} label={label!r}>: cannot parse coordinates: {exc}")
                continue
            attrs = {a.get("name"): (a.text or "") for a in shape.findall("attribute") if a.get("name")}
            gid = shape.get("group_id")
            sign = f"g{gid}" if gid not in (None, "", "0") else None
            im.parts.append(AnnotatedPart(pid, lm.resolve(label) or label, pts, "image", sign_id=sign,
                                          occluded=truthy(shape.get("occluded", "0")), attributes=attrs))
    return res


def read(path: str | Path, label_map: LabelMap | dict | str | None = None) -> ReadResult:
    return loads(read_text(path), str(path), label_map)


def dumps(aset: AnnotationSet) -> str:
    """CVAT for images 1.1 XML of ``aset`` (see module docstring)."""
    aset = to_image_frame(aset)
    root = ET.Element("annotations")
    ET.SubElement(root, "version").text = "1.1"
    task = ET.SubElement(ET.SubElement(root, "meta"), "task")
    ET.SubElement(task, "name").text = "signscale"
    labels = ET.SubElement(task, "labels")
    for c in vocab.PART_CLASSES:
        lab = ET.SubElement(labels, "label")
        ET.SubElement(lab, "name").text = c
        ET.SubElement(lab, "type").text = "polygon"
        ET.SubElement(lab, "attributes")
    for i, im in enumerate(aset.images):
        el = ET.SubElement(root, "image", id=str(i), name=im.image, width=str(int(im.width)),
                           height=str(int(im.height)))
        groups: dict[str, int] = {}
        for p in im.parts:
            attrs = {"label": p.part, "source": "manual", "occluded": "1" if p.occluded else "0",
                     "points": ";".join(f"{float(x)!r},{float(y)!r}" for x, y in p.quad), "z_order": "0"}
            if p.sign_id is not None:
                attrs["group_id"] = str(groups.setdefault(p.sign_id, len(groups) + 1))
            sh = ET.SubElement(el, "polygon", attrs)
            for k, v in p.attributes.items():
                ET.SubElement(sh, "attribute", name=str(k)).text = str(v)
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def save(aset: AnnotationSet, path: str | Path) -> Path:
    return schema.atomic_write_text(path, dumps(aset))
