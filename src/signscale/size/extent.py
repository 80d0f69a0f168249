"""Is the board quad the whole board? Edges cut by an occluder in front.

A tree or a pole between the camera and the sign hides part of the board; the detector then
boxes the visible part, and the corner refinement puts the quad's edge on the occluder's
outline, which is as sharp an edge as the board's own. The board's width (or height) measured
on that quad is then only a lower bound, and every ratio to it is wrong.

The cue used here is the legend: guide boards keep their legend (arrows, route shields, text
lines) off their edges, behind the outer rim and the white border line, and the board stage
boxes what it sees on the rectified crop. A reference part whose box reaches within
``margin`` board heights of a quad edge (in the board's metric frame, so the same margin on
every edge) is cut by that edge: the edge is not the board's. On the synthetic validation
scenes (seed 6001, the 197 sized detected signs, the quads they were sized on) a margin of
0.01 board heights with parts of confidence ≥ 0.5 flags 7 of the 17 edges lying more than 8 %
of the board inside the true board and 1 of the 674 within 2 % of its edge; an occluder that
hides only the empty margin, or a board whose legend sits away from the hidden side, is not
found this way.

:func:`signscale.size.estimate_sign` records the cut edges in ``basis_detail.board_cut``; with
``SizingConfig.cut_censor`` it treats the dimension across a cut edge as a lower bound (the
design match's size term and the snap under :func:`signscale.size.failsafe.censored_nll`, the
structure ratios to it not scored, the pose from the visible part).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry.rectify import BoardPlane
from .model import Observation
from .references import part_uv

#: Reference parts whose boxes tell where the legend ends (sub-panels may reach the rim).
LEGEND_PARTS = ("arrow", "route_shield", "text_line")

#: Which board dimension an edge bounds.
EDGE_AXIS = {"top": "height", "bottom": "height", "left": "width", "right": "width"}


def cut_edges(parts: list[Observation], plane: BoardPlane, margin: float,
              min_confidence: float = 0.0) -> dict[str, dict[str, Any]]:
    """The quad edges that cut the legend: ``{edge: {"part_id", "part", "margin_h"}}`` with the
    part that reaches nearest the edge and its distance from it in board heights (negative:
    beyond the edge), for every edge some legend part reaches within ``margin`` of. Detected
    parts below ``min_confidence`` are not used (annotated ones, without a confidence, are).

    Parts in frame ``board`` are read as normalised (u, v) of ``plane``'s quad, those in frame
    ``image`` are mapped into it; parts that cannot be mapped are left out.
    """
    a = float(plane.aspect)
    nearest: dict[str, tuple[float, Observation]] = {}
    for p in parts:
        if p.part not in LEGEND_PARTS or p.quad is None:
            continue
        if p.confidence is not None and p.confidence < min_confidence:
            continue
        try:
            uv = np.asarray(part_uv(p, plane), dtype=float).reshape(-1, 2)
        except ValueError:
            continue
        if not np.all(np.isfinite(uv)):
            continue
        u0, v0 = uv.min(axis=0)
        u1, v1 = uv.max(axis=0)
        # distances in board heights: the metric frame has height 1 and width = the aspect
        for edge, d in (("top", v0), ("bottom", 1.0 - v1), ("left", u0 * a), ("right", (1.0 - u1) * a)):
            if edge not in nearest or d < nearest[edge][0]:
                nearest[edge] = (float(d), p)
    return {edge: {"part_id": p.part_id, "part": p.part, "margin_h": round(d, 4)}
            for edge, (d, p) in nearest.items() if d < margin}


def censored_axes(cut: dict[str, Any]) -> frozenset[str]:
    """The board dimensions (``width`` / ``height``) that the cut edges leave as lower bounds."""
    return frozenset(EDGE_AXIS[e] for e in cut)


__all__ = ["cut_edges", "censored_axes", "LEGEND_PARTS", "EDGE_AXIS"]
