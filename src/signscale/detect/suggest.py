"""Detector predictions as pre-annotations (model-assisted annotation).

:func:`suggestions` turns two-stage detections into a native :class:`AnnotationSet` that the
annotation writers (``signscale.annotate.cvat | labelstudio | labelme``) export in each tool's
import format. Every part is written in the **image** frame (labelling tools draw on the
photo): the board as its 4 predicted corners, columns and arms as their boxes, board-stage
parts as their rectified-crop boxes mapped back through the board homography (4-point
polygons). Each part's ``attributes`` carry ``confidence`` (model score) and
``source: "model"`` so annotators can sort by doubt; ``sign_id`` groups the parts of a sign.
"""

from __future__ import annotations

from typing import Iterable

import cv2
import numpy as np

from ..annotate.model import AnnotatedPart, AnnotationSet, ImageAnnotation
from ..size.model import SignObservation

UNIT = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)


def board_to_image(quad_uv: np.ndarray, board_quad_px: np.ndarray) -> np.ndarray:
    """Map ``(4, 2)`` board-frame (u, v) points to image pixels through the board quad."""
    h = cv2.getPerspectiveTransform(UNIT, np.asarray(board_quad_px, dtype=np.float32))
    pts = cv2.perspectiveTransform(np.asarray(quad_uv, dtype=np.float64).reshape(-1, 1, 2), h.astype(np.float64))
    return pts.reshape(-1, 2)


def image_annotation(rel: str, width: int, height: int, signs: Iterable[SignObservation]) -> ImageAnnotation:
    """One image's pre-annotation from :func:`signscale.detect.onnx.detect_sign_parts` output."""
    parts: list[AnnotatedPart] = []
    k = 0
    for s_i, s in enumerate(signs):
        sid = f"s{s_i}"
        attrs = {"confidence": round(float(s.board.confidence), 4), "source": "model"}
        parts.append(AnnotatedPart(f"p{k}", "board", np.asarray(s.board.quad), "image", sid, None, False, attrs))
        k += 1
        for o in s.parts:
            q = board_to_image(o.quad, s.board.quad) if o.frame == "board" else np.asarray(o.quad)
            attrs = {"confidence": round(float(o.confidence), 4), "source": "model"}
            parts.append(AnnotatedPart(f"p{k}", o.part, q, "image", sid, None, False, attrs))
            k += 1
    return ImageAnnotation(rel, int(width), int(height), parts)


def suggestions(items: Iterable[tuple[str, int, int, list[SignObservation]]]) -> AnnotationSet:
    """An :class:`AnnotationSet` (``source_format="model"``) from ``(rel, w, h, signs)`` items."""
    return AnnotationSet([image_annotation(*it) for it in items], source_format="model",
                         meta={"generator": "signscale suggest"})
