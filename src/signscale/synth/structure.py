"""3D geometry of a sign structure (column(s), arm(s), board) from a design record.

Frames (metres, right-handed):

* **structure frame S** — origin on the road surface straight below the centre of the board's
  front face; X to the right as seen from the front (the viewer's side), Y away from the
  viewer (behind the board), Z up. The road surface is Z = 0.
* **board frame B** (OpenCV convention, the frame of the truth ``rvec``/``tvec``) — origin at
  the centre of the board's front face, x right, y down, z into the board (= S's Y). The
  board's front face is z = 0 with corners (±W/2, ±H/2, 0); its back face is z = thickness.
* **world frame W** (road frame) — X across the road (to the right for a driver), Y along
  the road (driving direction), Z up, road surface Z = 0. ``world_from_structure`` turns S
  by ``yaw`` about Z and moves it to ``(x, y, 0)``; with yaw 0 the board faces a driver.

Placement of the parts in S (following the design-catalog rules, signscale.catalogs.design_rules):

* ``roadside``: columns directly behind the board (axis at Y = thickness + r), column
  ``k`` at X = −W/2 + edge_to_column + k · column_spacing; Z from 0 to column_length.
* ``cantilever_l``: one column at X = −(W/2 + edge_to_column) (``mirrored``: +), arm axis at
  the column top (Z = column_length − r_arm), Y = thickness + r_arm, running arm_length
  from the column centre over the board; two thin hangers link the arm to the board back.
* ``cantilever_f``: as L with two arms at Z = board centre ± arm_spacing/2.
* ``gantry``: legs at X = −(W/2 + edge_to_column) and that + column_spacing, two beams of
  arm_length from the first leg at Z = board centre ± arm_spacing/2.

The board's back carries two horizontal stiffening rails (not annotated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..catalogs.records import DesignRecord
from ..vocab import STRUCTURE_TYPES

#: Rotation taking board-frame axes to structure-frame axes (columns: x_B, y_B, z_B in S).
R_S_FROM_B = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class StructureError(ValueError):
    """A design record cannot be built (names the record and the problem)."""


@dataclass
class Cylinder:
    """A cylinder from ``p0`` to ``p1`` (world metres) of radius ``radius``.

    ``part`` is ``column`` or ``arm`` for annotated parts, ``hanger`` / ``rail`` otherwise.
    """

    part: str
    p0: np.ndarray
    p1: np.ndarray
    radius: float
    index: int = 0

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))


@dataclass
class Structure:
    """A placed structure: board pose and size, cylinders, all in world metres.

    Attributes:
        record: the design record it was built from.
        R_wb, t_wb: board frame → world (x_w = R_wb @ x_b + t_wb).
        width, height, thickness: board size in metres.
        cylinders: columns, arms (annotated) and hangers / rails (not annotated).
    """

    record: DesignRecord
    R_wb: np.ndarray
    t_wb: np.ndarray
    width: float
    height: float
    thickness: float
    cylinders: list[Cylinder] = field(default_factory=list)
    mirrored: bool = False

    def board_points(self, z: float = 0.0) -> np.ndarray:
        """World coordinates of the board corners TL, TR, BR, BL at board depth ``z``."""
        w, h = self.width / 2, self.height / 2
        pb = np.array([[-w, -h, z], [w, -h, z], [w, h, z], [-w, h, z]])
        return pb @ self.R_wb.T + self.t_wb

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the front face, pointing out of the front (towards the viewer)."""
        return -self.R_wb[:, 2]


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def build_structure(rec: DesignRecord, x: float = 0.0, y: float = 0.0, yaw_rad: float = 0.0,
                    mirrored: bool = False) -> Structure:
    """Place the structure of ``rec`` in the world (see the module docstring).

    Args:
        rec: the design record (mm).
        x, y: world position of the S origin (road surface below the board front centre).
        yaw_rad: turn of S about the vertical (positive: counter-clockwise seen from above).
        mirrored: cantilevers only — the column stands right of the board instead of left.

    Raises:
        StructureError: unknown structure type or a missing/invalid dimension.
    """
    st = rec.structure_type
    if st not in STRUCTURE_TYPES:
        raise StructureError(f"design record {rec.design_id!r}: unknown structure_type {st!r}")
    W, H, T = rec.board_width_mm / 1000, rec.board_height_mm / 1000, rec.board_thickness_mm / 1000
    if not (W > 0 and H > 0):
        raise StructureError(f"design record {rec.design_id!r}: board size must be positive")
    T = max(T, 0.002)
    rc = rec.column_diameter_mm / 2000
    Lc = rec.column_length_mm / 1000
    clr = rec.clearance_mm / 1000
    zc = clr + H / 2
    edge = rec.edge_to_column_mm / 1000
    if rc <= 0 or Lc <= 0:
        raise StructureError(f"design record {rec.design_id!r}: column diameter and length must be positive")
    need_arm = st != "roadside"
    if need_arm and not (rec.arm_diameter_mm and rec.arm_length_mm):
        raise StructureError(f"design record {rec.design_id!r}: {st} needs arm_diameter_mm and arm_length_mm")
    ra = (rec.arm_diameter_mm or 0) / 2000
    La = (rec.arm_length_mm or 0) / 1000
    cyl: list[Cylinder] = []

    def add(part, a, b, r, i=0):
        cyl.append(Cylinder(part, np.asarray(a, float), np.asarray(b, float), r, i))

    if st == "roadside":
        n = max(1, rec.column_count)
        sp = (rec.column_spacing_mm or 0) / 1000
        for k in range(n):
            cx = -W / 2 + edge + k * sp
            add("column", (cx, T + rc, 0.0), (cx, T + rc, Lc), rc, k)
    else:
        ya = T + 0.03 + ra
        sign = 1.0 if mirrored else -1.0
        x0 = sign * (W / 2 + edge)
        if st == "gantry":
            if mirrored:
                x0 = -x0
            sp = (rec.column_spacing_mm or La * 1000) / 1000
            add("column", (x0, ya, 0.0), (x0, ya, Lc), rc, 0)
            add("column", (x0 + sp, ya, 0.0), (x0 + sp, ya, Lc), rc, 1)
            arm_z = [zc + (rec.arm_spacing_mm or 0) / 2000, zc - (rec.arm_spacing_mm or 0) / 2000]
            for k, z in enumerate(arm_z[: max(1, rec.arm_count)]):
                add("arm", (x0, ya, z), (x0 + La, ya, z), ra, k)
        else:
            add("column", (x0, ya, 0.0), (x0, ya, Lc), rc, 0)
            direction = -sign
            if st == "cantilever_l":
                z = Lc - ra
                add("arm", (x0, ya, z), (x0 + direction * La, ya, z), ra, 0)
                top = clr + H
                if z > top - 0.05:
                    for k, hx in enumerate((-W / 3, W / 3)):
                        add("hanger", (hx, T + 0.03, top - 0.25 * H), (hx, T + 0.03, z), 0.03, k)
            else:
                for k, z in enumerate((zc + (rec.arm_spacing_mm or 0) / 2000, zc - (rec.arm_spacing_mm or 0) / 2000)):
                    add("arm", (x0, ya, z), (x0 + direction * La, ya, z), ra, k)
    for k, z in enumerate((zc - 0.3 * H, zc + 0.3 * H)):
        add("rail", (-W / 2 + 0.05, T + 0.025, z), (W / 2 - 0.05, T + 0.025, z), 0.025, k)

    R = _rz(yaw_rad)
    t = np.array([x, y, 0.0])
    for c in cyl:
        c.p0 = R @ c.p0 + t
        c.p1 = R @ c.p1 + t
    R_wb = R @ R_S_FROM_B
    t_wb = R @ np.array([0.0, 0.0, zc]) + t
    return Structure(rec, R_wb, t_wb, W, H, T, cyl, mirrored)


def footprint_x(rec: DesignRecord, mirrored: bool = False) -> tuple[float, float]:
    """X extent (m, in S) of the structure's columns relative to the board centre: (min, max)."""
    W = rec.board_width_mm / 1000
    edge = rec.edge_to_column_mm / 1000
    if rec.structure_type == "roadside":
        sp = (rec.column_spacing_mm or 0) / 1000
        xs = [-W / 2 + edge + k * sp for k in range(max(1, rec.column_count))]
    elif rec.structure_type == "gantry":
        sp = (rec.column_spacing_mm or rec.arm_length_mm or 0) / 1000
        x0 = -(W / 2 + edge)
        xs = [x0, x0 + sp]
    else:
        xs = [(1 if mirrored else -1) * (W / 2 + edge)]
    return min(xs), max(xs)
