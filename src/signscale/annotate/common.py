"""Shared pieces of the annotation readers: issues, read results, point parsing, safe file reads.

Every reader (``cvat``, ``labelstudio``, ``labelme``, ``coco``, ``native``) returns a
:class:`ReadResult`: the :class:`~signscale.annotate.model.AnnotationSet` of the items it could
parse, plus one :class:`Issue` per item it could not (an unsupported shape, a label without
points, an annotation pointing at an unknown image...). A file that cannot be parsed at all
(bad JSON or XML, wrong top-level shape) raises :class:`AnnotationFileError` with one clear
message naming the file; a batch over many files catches it and continues.

Parts produced by the tool readers are always in the ``image`` frame, with the vertices in the
order the tool stored them (canonical TL, TR, BR, BL ordering is applied by validation, so a
self-intersecting polygon stays detectable).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .model import AnnotationSet

#: Largest annotation file a reader accepts (bytes); larger files are refused, not parsed.
MAX_FILE_BYTES = 256 * 1024 * 1024


class AnnotationFileError(ValueError):
    """A whole annotation file is unusable (malformed JSON/XML, wrong structure, too large)."""


@dataclass
class Issue:
    """One invalid item: what failed, where, and why.

    Attributes:
        file: the annotation file the item came from ('' when unknown).
        image: the image name as written in the file ('' for file-level problems).
        part_id: the part id (None for image- or file-level problems).
        error: short machine-readable kind, e.g. ``vertex_count``, ``self_intersecting``,
            ``zero_area``, ``out_of_bounds``, ``non_finite``, ``unknown_class``, ``duplicate_id``,
            ``duplicate_image``, ``image_missing``, ``image_unreadable``, ``image_size_mismatch``,
            ``unsafe_path``, ``board_missing``, ``bad_frame``, ``non_convex``, ``bad_attribute``,
            ``unsupported_shape``, ``bad_points``, ``missing_size``, ``unknown_image``,
            ``not_annotated`` (a Label Studio task with no annotation, or all of them cancelled),
            ``malformed_file``.
        message: a human-readable sentence naming the item and the problem.
    """

    file: str
    image: str
    part_id: str | None
    error: str
    message: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class ReadResult:
    """What a reader got from one file: the parsed set and the items it had to reject."""

    annotations: AnnotationSet
    issues: list[Issue] = field(default_factory=list)
    #: tool label → number of shapes skipped because the label map ignores the label
    ignored: dict[str, int] = field(default_factory=dict)

    def ignore(self, label: str) -> None:
        self.ignored[label] = self.ignored.get(label, 0) + 1


def read_text(path: str | Path) -> str:
    """Read an annotation file as UTF-8 (BOM tolerated), refusing huge or undecodable files.

    Raises:
        AnnotationFileError: file missing, larger than :data:`MAX_FILE_BYTES`, or not UTF-8.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise AnnotationFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size > MAX_FILE_BYTES:
        raise AnnotationFileError(f"{path}: file is {size} bytes, larger than the limit of {MAX_FILE_BYTES}")
    try:
        return path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise AnnotationFileError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise AnnotationFileError(f"{path}: cannot read: {exc.strerror or exc}") from None


def parse_json(text: str, name: str) -> Any:
    """``json.loads`` with a clear :class:`AnnotationFileError` (line/column) on bad JSON."""
    import json

    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise AnnotationFileError(f"{name}: malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise AnnotationFileError(f"{name}: malformed JSON: nesting too deep") from None


def to_points(raw: Any) -> np.ndarray:
    """Coerce ``[[x, y], ...]`` or a flat ``[x1, y1, x2, y2, ...]`` list to an (N, 2) float array.

    A closing vertex equal to the first one (some tools repeat it) is dropped. Non-finite
    values are kept (validation reports them).

    Raises:
        ValueError: not a list of numbers / pairs.
    """
    if isinstance(raw, (str, bytes)) or raw is None:
        raise ValueError(f"points must be a list of numbers, got {type(raw).__name__}")
    if isinstance(raw, list) and raw and all(isinstance(v, (list, tuple)) for v in raw):
        if not all(len(v) == 2 for v in raw):
            raise ValueError("every point must be [x, y]")
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("points are not numbers") from None
    if arr.ndim == 1:
        if arr.size % 2:
            raise ValueError(f"odd number of coordinates ({arr.size})")
        arr = arr.reshape(-1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"points must be (x, y) pairs, got shape {arr.shape}")
    if len(arr) > 4 and np.array_equal(arr[0], arr[-1]):
        arr = arr[:-1]
    return arr


def box_corners(x1: float, y1: float, x2: float, y2: float, rotation_deg: float = 0.0,
                pivot: str = "center") -> np.ndarray:
    """Corners TL, TR, BR, BL of an axis-aligned box, optionally rotated clockwise on screen.

    Args:
        x1, y1, x2, y2: box edges in pixels.
        rotation_deg: clockwise rotation in degrees (image y points down).
        pivot: ``center`` (CVAT boxes) or ``topleft`` (Label Studio rectangles).
    """
    pts = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=float)
    if rotation_deg:
        c = pts.mean(axis=0) if pivot == "center" else pts[0].copy()
        t = math.radians(rotation_deg)
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        pts = (pts - c) @ rot.T + c
    return pts


def as_float(value: Any) -> float | None:
    """A finite float from a number or numeric string, else None."""
    if isinstance(value, bool):
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def truthy(value: Any) -> bool:
    """Interpret tool attribute values like ``1``, ``"true"``, ``"yes"`` as booleans."""
    if isinstance(value, str):
        return value.strip().lower() in {"1", "true", "yes", "y", "on"}
    if isinstance(value, list):
        return any(truthy(v) for v in value)
    return bool(value)
