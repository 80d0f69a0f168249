"""In-memory form of an annotation set (the native format's data model).

An :class:`AnnotationSet` holds one :class:`ImageAnnotation` per image; each holds
:class:`AnnotatedPart` objects: a part class, four corners and the frame they are in.

Frames:

* ``image`` — pixel coordinates of the photo (x right, y down, origin top-left corner of the
  top-left pixel).
* ``board`` — normalised coordinates (u, v) ∈ [0, 1]² of the rectified, fronto-parallel board
  defined by the quad of the board part named in ``board_id``: (0, 0) is the board's TL
  corner, (1, 0) TR, (1, 1) BR, (0, 1) BL. The paper annotates arrows and route shields in
  this frame (after perspective rectification).

Corners are kept in canonical order TL, TR, BR, BL (see :mod:`signscale.geometry.quad`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class AnnotatedPart:
    part_id: str
    part: str
    quad: np.ndarray  # (4, 2) float, TL, TR, BR, BL
    frame: str = "image"
    sign_id: str | None = None
    board_id: str | None = None
    occluded: bool = False
    attributes: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.quad = np.asarray(self.quad, dtype=float).reshape(-1, 2)


@dataclass
class ImageAnnotation:
    image: str  # path relative to the image root, POSIX separators
    width: int
    height: int
    parts: list[AnnotatedPart] = field(default_factory=list)

    def part(self, part_id: str) -> AnnotatedPart | None:
        for p in self.parts:
            if p.part_id == part_id:
                return p
        return None


@dataclass
class AnnotationSet:
    images: list[ImageAnnotation] = field(default_factory=list)
    source_format: str = "native"
    meta: dict[str, Any] = field(default_factory=dict)

    def __iter__(self):
        return iter(self.images)

    def __len__(self) -> int:
        return len(self.images)

    def n_parts(self) -> int:
        return sum(len(im.parts) for im in self.images)
