"""Helpers of the assemble tests: estimates as the sizing engine gives them, tool availability."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from signscale.catalogs.records import DesignRecord
from signscale.size.model import Interval, PartEstimate, SignEstimate

REPO = Path(__file__).resolve().parents[2]
NODE_MODULES = REPO / "node_modules"
CHROMIUM = Path("/usr/bin/chromium")


def make_estimate(rec: DesignRecord, *, sign_id: str = "s-0", w: float = 3.1, h: float = 2.3,
                  column_height: float | None = None, clearance: float | None = None,
                  status: str = "ok") -> SignEstimate:
    """A SignEstimate as the sizing engine gives it: board measured, the rest from ``rec``."""
    parts = [PartEstimate("board-0", "board", "detected", 0.9, np.zeros((4, 2)),
                          {"width": Interval(w, w * 0.95, w * 1.05), "height": Interval(h, h * 0.95, h * 1.05)})]
    est = SignEstimate(sign_id=sign_id, status=status, basis="parts:arrow+route_shield",
                       board_width=Interval(w, w * 0.95, w * 1.05), board_height=Interval(h, h * 0.95, h * 1.05),
                       road_class=rec.road_class, size_class="H300", char_height_mm=rec.char_height_mm,
                       structure_type=rec.structure_type, design=rec, parts=parts,
                       basis_detail={"references": ["arrow", "route_shield"]})
    if column_height is not None:
        est.column_height = Interval(column_height, column_height - 0.3, column_height + 0.3)
        parts.append(PartEstimate("column-0", "column", "detected", 0.8, np.zeros((4, 2)),
                                  {"length": est.column_height}))
    if clearance is not None:
        est.clearance = Interval(clearance, clearance - 0.2, clearance + 0.2)
    return est


def have_node_modules(*names: str) -> str | None:
    """None when node and the named npm packages are installed, else the reason to skip."""
    if shutil.which("node") is None:
        return "node is not installed (CI: apt-get install nodejs)"
    missing = [n for n in names if not (NODE_MODULES / n / "package.json").is_file()]
    if missing:
        return f"npm packages {missing} missing under {NODE_MODULES} (run `npm ci` at the repo root)"
    return None
