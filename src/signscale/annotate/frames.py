"""Board frame ↔ image frame, board aspect, and perspective rectification of a board.

The **board homography** ``H`` of a board quad maps board-normalised coordinates (u, v) to
image pixels: (0, 0) → TL, (1, 0) → TR, (1, 1) → BR, (0, 1) → BL (see
:mod:`signscale.annotate.model`). A rectified board crop of ``W × H_c`` pixels is that frame
scaled by (W, H_c), so board-frame coordinates are also the crop's normalised coordinates.

Pixel convention: continuous coordinates with the origin at the top-left corner of the top-left
pixel (the centre of pixel (i, j) is at (i + 0.5, j + 0.5)); the half-pixel shift to OpenCV's
centre-at-integer convention is applied inside :func:`rectify`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..geometry.homography import HomographyError, apply_homography, estimate_homography
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

#: Board corners TL, TR, BR, BL in the board frame.
UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


class FrameError(ValueError):
    """A board quad does not define a usable homography, or a board attribute is unusable."""


def quad_homography(src, dst) -> np.ndarray:
    """Exact homography mapping the 4 points ``src`` onto ``dst`` (float64, H[2,2] = 1).

    Raises:
        FrameError: degenerate configuration (collinear points, non-finite values).
    """
    try:
        return estimate_homography(np.asarray(src, dtype=float).reshape(4, 2), np.asarray(dst, dtype=float).reshape(4, 2))
    except HomographyError as exc:
        raise FrameError(f"degenerate quad: {exc}") from None


#: Map (N, 2) points through a homography (the geometry package's implementation).
apply_h = apply_homography


def board_homography(board_quad) -> np.ndarray:
    """Board frame (u, v) → image pixels for a board quad TL, TR, BR, BL."""
    return quad_homography(UNIT_SQUARE, board_quad)


def board_to_image(uv, board_quad) -> np.ndarray:
    """Board-frame points → image pixels."""
    return apply_h(board_homography(board_quad), uv)


def image_to_board(xy, board_quad) -> np.ndarray:
    """Image pixels → board-frame (u, v)."""
    return apply_h(np.linalg.inv(board_homography(board_quad)), xy)


def estimated_aspect(board_quad) -> float:
    """Width/height of a board from its quad: mean of top/bottom over mean of left/right sides.

    This ignores foreshortening, so it is only an estimate for oblique views; an ``aspect``
    attribute on the board part takes precedence (see :func:`board_aspect`).
    """
    q = np.asarray(board_quad, dtype=float).reshape(4, 2)
    w = 0.5 * (np.linalg.norm(q[1] - q[0]) + np.linalg.norm(q[2] - q[3]))
    h = 0.5 * (np.linalg.norm(q[3] - q[0]) + np.linalg.norm(q[2] - q[1]))
    if not (h > 0 and w > 0):
        raise FrameError("board quad has a zero-length side")
    return float(w / h)


def attribute_aspect(attributes: dict[str, Any]) -> float | None:
    """The ``aspect`` attribute (board width / height) as a positive float, None when absent.

    Raises:
        FrameError: the attribute is present but not a positive finite number.
    """
    if "aspect" not in attributes or attributes["aspect"] in (None, ""):
        return None
    raw = attributes["aspect"]
    try:
        val = float(raw) if not isinstance(raw, bool) else float("nan")
    except (TypeError, ValueError):
        val = float("nan")
    if not (math.isfinite(val) and val > 0):
        raise FrameError(f"attribute aspect={raw!r} is not a positive number (board width / height)")
    return val


def board_aspect(board: AnnotatedPart) -> float:
    """The board's width/height: its ``aspect`` attribute, else :func:`estimated_aspect`."""
    a = attribute_aspect(board.attributes)
    return a if a is not None else estimated_aspect(board.quad)


def crop_size(aspect: float, long_side: int = 640, min_side: int = 32) -> tuple[int, int]:
    """(width, height) of a rectified crop with the given aspect and long side."""
    if aspect >= 1:
        w, h = long_side, long_side / aspect
    else:
        w, h = long_side * aspect, long_side
    return max(min_side, int(round(w))), max(min_side, int(round(h)))


def rectify(image: np.ndarray, board_quad, size: tuple[int, int]) -> np.ndarray:
    """Perspective-warp the board quad of ``image`` to a fronto-parallel ``size`` = (W, H) crop.

    Crop pixel (i, j) shows board point ((i + 0.5) / W, (j + 0.5) / H).
    """
    import cv2

    w, h = size
    # crop (continuous) → board (u, v) → image (continuous); then shift both ends by half a pixel
    crop_to_uv = np.diag([1.0 / w, 1.0 / h, 1.0])
    shift_in = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    shift_out = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])
    m = shift_out @ board_homography(board_quad) @ crop_to_uv @ shift_in
    return cv2.warpPerspective(image, m, (int(w), int(h)), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=(114, 114, 114))


def part_in_image(part: AnnotatedPart, im: ImageAnnotation) -> np.ndarray:
    """The part's quad in image pixels (board-frame parts mapped through their board).

    Raises:
        FrameError: a board-frame part whose board is missing or unusable.
    """
    if part.frame == "image":
        return np.asarray(part.quad, dtype=float)
    board = im.part(part.board_id) if part.board_id else None
    if board is None or board.frame != "image":
        raise FrameError(f"part {part.part_id!r}: board {part.board_id!r} not found in {im.image!r}")
    return board_to_image(part.quad, board.quad)


def part_in_board(part: AnnotatedPart, board: AnnotatedPart) -> np.ndarray:
    """The part's quad in the board frame of ``board`` (image-frame parts mapped back)."""
    if part.frame == "board":
        return np.asarray(part.quad, dtype=float)
    return image_to_board(part.quad, board.quad)


def to_image_frame(aset: AnnotationSet) -> AnnotationSet:
    """A copy of ``aset`` with every board-frame part mapped to image pixels (for tool writers).

    The mapped part keeps its ``board_id``; parts whose board is missing are left out.
    """
    out = AnnotationSet(source_format=aset.source_format, meta=dict(aset.meta))
    for im in aset.images:
        parts = []
        for p in im.parts:
            try:
                q = part_in_image(p, im)
            except FrameError:
                continue
            parts.append(AnnotatedPart(p.part_id, p.part, q, "image", p.sign_id, p.board_id, p.occluded,
                                       dict(p.attributes)))
        out.images.append(ImageAnnotation(im.image, im.width, im.height, parts))
    return out
