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


def rows_of(est, image: str = "a.jpg"):
    """signs / parts rows the way the contract describes them (metres, _lo_m/_hi_m)."""
    iv = lambda i, a="value": None if i is None else getattr(i, a)  # noqa: E731
    sign = {"image": image, "sign_id": est.sign_id, "status": est.status, "basis": est.basis,
            "road_class": est.road_class, "structure_type": est.structure_type, "design_id": est.design_id,
            "board_width_m": iv(est.board_width), "board_height_m": iv(est.board_height),
            "board_width_lo_m": iv(est.board_width, "lo"), "board_width_hi_m": iv(est.board_width, "hi"),
            "board_height_lo_m": iv(est.board_height, "lo"), "board_height_hi_m": iv(est.board_height, "hi"),
            "column_diameter_m": iv(est.column_diameter), "column_height_m": iv(est.column_height),
            "clearance_m": iv(est.clearance), "basis_detail": '{"references": ["arrow", "route_shield"]}'}
    parts = []
    for p in est.parts:
        row = {"sign_id": est.sign_id, "part_id": p.part_id, "part": p.part, "source": p.source}
        for d in ("width", "height", "diameter", "length"):
            i = p.dims.get(d)
            row.update({f"{d}_m": iv(i), f"{d}_lo_m": iv(i, "lo"), f"{d}_hi_m": iv(i, "hi")})
        parts.append(row)
    return sign, parts
