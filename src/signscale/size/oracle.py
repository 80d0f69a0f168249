"""Oracle mode: sign observations straight from annotations (sizing error without detection error).

:func:`observations_from_annotations` groups an image's annotated parts into signs:

* a sign is a ``board`` part in frame ``image``; its group is its ``sign_id`` (or, when it has
  none, its own part id);
* every other part joins the sign with the same ``sign_id``, else the sign whose board it
  names in ``board_id``, else — when the image has exactly one board — that sign; parts that
  match no sign are left out;
* board-frame parts (arrows / shields / text lines annotated on the rectified board, the
  paper's way) keep their normalised (u, v) quads; a board-frame part whose ``board_id`` names
  another sign's board joins that sign; image-frame board parts (annotated on the photo) are
  kept in px — the engine maps them into the board frame;
* ``occluded`` becomes ``attributes['occluded']``; every observation gets ``source='annotated'``
  and confidence 1.
"""

from __future__ import annotations

from ..annotate.model import ImageAnnotation
from .model import Observation, SignObservation


def observations_from_annotations(im: ImageAnnotation) -> list[SignObservation]:
    """Signs of one annotated image (see module doc), in the order of their board parts."""
    boards = [p for p in im.parts if p.part == "board" and p.frame == "image"]
    sign_of_board = {b.part_id: (b.sign_id or b.part_id) for b in boards}
    groups: dict[str, list] = {sid: [] for sid in sign_of_board.values()}
    only = next(iter(groups)) if len(groups) == 1 else None
    for p in im.parts:
        if p.part == "board" and p.frame == "image":
            continue
        sid = None
        if p.frame == "board" and p.board_id in sign_of_board:
            sid = sign_of_board[p.board_id]
        elif p.sign_id in groups:
            sid = p.sign_id
        elif p.board_id in sign_of_board:
            sid = sign_of_board[p.board_id]
        elif only is not None and p.frame == "image":
            sid = only
        if sid is None:
            continue
        attrs = dict(p.attributes)
        if p.occluded:
            attrs["occluded"] = True
        groups[sid].append(Observation(part=p.part, quad=p.quad, frame=p.frame, confidence=1.0, source="annotated",
                                       part_id=p.part_id, attributes=attrs))
    out = []
    for b in boards:
        sid = sign_of_board[b.part_id]
        attrs = dict(b.attributes)
        if b.occluded:
            attrs["occluded"] = True
        board = Observation(part="board", quad=b.quad, frame="image", confidence=1.0, source="annotated",
                            part_id=b.part_id, attributes=attrs)
        out.append(SignObservation(sign_id=sid, board=board, parts=groups[sid], image_width=int(im.width),
                                   image_height=int(im.height)))
    return out
