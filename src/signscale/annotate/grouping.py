"""Sign grouping: which board each part belongs to, and which sign each part is in.

Rules (applied to the valid parts of one image, filling only ids that are missing):

1. Every board without a ``sign_id`` gets a new one (``s0``, ``s1``... skipping ids in use).
   Tool group ids arrive as ``sign_id`` already (readers set ``g<group id>``).
2. A board-stage part (arrow, route_shield, text_line, sub_panel) in the image frame without a
   ``board_id`` is given the board whose quad contains the part's centre (the smallest such
   board when boards overlap), looking first among the boards of its own sign (group) when it
   has one; if its group has exactly one board, that board is used even if the centre lies
   outside it. Its ``sign_id`` becomes the board's when missing.
3. A board-frame part without a ``sign_id`` takes its board's.
4. A column or arm without a ``sign_id`` takes the sign of the nearest board (distance from
   the part's centre to the board quad; 0 inside).
"""

from __future__ import annotations

import numpy as np

from .. import vocab
from .model import AnnotatedPart, ImageAnnotation


def _signed_distance(quad: np.ndarray, pt: np.ndarray) -> float:
    """Signed distance of ``pt`` to the polygon ``quad`` (positive inside, 0 on the edge)."""
    import cv2

    contour = np.asarray(quad, dtype=np.float32).reshape(-1, 1, 2)
    return float(cv2.pointPolygonTest(contour, (float(pt[0]), float(pt[1])), True))


def _area(quad: np.ndarray) -> float:
    x, y = quad[:, 0], quad[:, 1]
    return abs(0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def containing_board(part: AnnotatedPart, boards: list[AnnotatedPart]) -> AnnotatedPart | None:
    """The smallest board whose quad contains the centre of ``part`` (image frame), or None."""
    c = np.asarray(part.quad, dtype=float).mean(axis=0)
    inside = [b for b in boards if _signed_distance(b.quad, c) >= 0]
    return min(inside, key=lambda b: _area(b.quad)) if inside else None


def nearest_board(part: AnnotatedPart, boards: list[AnnotatedPart]) -> AnnotatedPart | None:
    """The board whose quad is nearest to the centre of ``part``, or None without boards."""
    if not boards:
        return None
    c = np.asarray(part.quad, dtype=float).mean(axis=0)
    return min(boards, key=lambda b: max(0.0, -_signed_distance(b.quad, c)))


def assign_groups(im: ImageAnnotation) -> ImageAnnotation:
    """Fill missing ``sign_id`` / ``board_id`` of the parts of ``im`` in place (see module rules).

    Returns:
        ``im`` itself.
    """
    boards = [p for p in im.parts if p.part == "board" and p.frame == "image"]
    used = {p.sign_id for p in im.parts if p.sign_id}
    k = 0
    for b in boards:
        if b.sign_id is None:
            while f"s{k}" in used:
                k += 1
            b.sign_id = f"s{k}"
            used.add(b.sign_id)
    by_id = {b.part_id: b for b in boards}
    for p in im.parts:
        if p.part in vocab.BOARD_PARTS:
            if p.frame == "board":
                b = by_id.get(p.board_id or "")
                if b is not None and p.sign_id is None:
                    p.sign_id = b.sign_id
                continue
            if p.board_id is None:
                group = [b for b in boards if p.sign_id is not None and b.sign_id == p.sign_id]
                b = containing_board(p, group) if group else None
                if b is None and len(group) == 1:
                    b = group[0]
                if b is None:
                    b = containing_board(p, boards)
                if b is not None:
                    p.board_id = b.part_id
            b = by_id.get(p.board_id or "")
            if b is not None and p.sign_id is None:
                p.sign_id = b.sign_id
        elif p.part in ("column", "arm") and p.sign_id is None:
            b = nearest_board(p, boards)
            if b is not None:
                p.sign_id = b.sign_id
    return im
