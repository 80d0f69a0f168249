"""Structure assembly: where each parametric part of a :class:`StructureSpec` goes.

Coordinate frame of every asset (glTF conventions, metres):

* origin: the foot of column 0 (its axis) on the road surface;
* +Y up; the board's front face faces +Z (towards approaching traffic, i.e. the camera);
* X along the board width: to a viewer looking at the board front, +X is to the right.
  Arms and gantry beams reach from column 0 towards +X (Japan drives on the left: the
  column stands at the left road edge and the arm reaches over the carriageway).

Placement rules, per structure type (D = column diameter, Da = arm diameter, L = column
height, W × H × T = board, c = clearance, e = edge_to_column, s = arm_spacing):

=================  ===================================================================
roadside           columns at x = 0 (and x = column_spacing); the board is fixed to their
                   front: back face at z = D/2, spanning x ∈ [−e, −e + W]; no arms.
cantilever_l / _f  one column at x = 0; arm k (k = 0 upper) along +X from the column axis,
                   axis height L − Da/2 − k·s, length arm_length; the board hangs on the
                   arm front: back face at z = Da/2, x ∈ [e, e + W]; two brackets per
                   board (0.15 W in from each edge) tie the board back to the arms.
gantry             legs (``column_0``, ``column_1``) at x = 0 and x = column_spacing; beam k
                   (``arm_k``) along +X from leg 0, axis height L − Da/2 − k·s; board back at
                   z = Da/2, x ∈ [e, e + W]; brackets as for cantilevers.
all                board bottom edge at y = c; a square base plate under every column
                   (side max(2 D, D + 0.1 m), thickness clamp(0.1 D, 12 mm, 40 mm)); a
                   collar joint (diameter 1.2 D + 20 mm, height 1.6 Da) where each arm
                   meets a column.
=================  ===================================================================

Node hierarchy: ``<sign_id>`` → ``board`` (→ ``board_front``) and ``structure`` →
``column_i``, ``base_plate_i``, ``arm_k``, ``joint_j``, ``bracket_b``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import primitives as P
from .spec import StructureSpec

BRACKET_WIDTH_M = 0.08
BRACKET_INSET = 0.15  # of the board width, from each board edge


@dataclass
class PartNode:
    """One node of the asset.

    Attributes:
        name: node name (unique in the asset).
        part: part class: ``board``, ``board_front``, ``column``, ``arm``, ``base_plate``,
            ``joint``, ``bracket``.
        parent: parent node name (``structure``, ``board``, or the sign id).
        translation: node translation (3,) in metres, relative to the parent.
        mesh: the geometry in node-local coordinates.
        material: key of :data:`signscale.assemble.gltf.MATERIALS` (``board_front`` /
            ``board_back`` / ``steel``).
        dimensions: the part's own sizes in metres (``width``, ``height``, ``thickness``,
            ``diameter``, ``length`` ...).
        dims_from: dimension key → the spec dimension it comes from (for provenance).
        role: the part's role (``column`` / ``leg``, ``arm`` / ``beam`` ...).
        index: the part's index within its class.
    """

    name: str
    part: str
    parent: str
    translation: np.ndarray
    mesh: P.MeshData
    material: str
    dimensions: dict[str, float]
    dims_from: dict[str, str] = field(default_factory=dict)
    role: str = ""
    index: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def board_box(spec: StructureSpec) -> tuple[float, float, float, float]:
    """``(x_left, y_bottom, z_back, z_front)`` of the board in asset coordinates."""
    if spec.structure_type == "roadside":
        x0 = -spec.edge_to_column
        z_back = spec.column_diameter / 2
    else:
        x0 = spec.edge_to_column
        z_back = spec.arm_diameter / 2
    return x0, spec.clearance, z_back, z_back + spec.board_thickness


def column_positions(spec: StructureSpec) -> list[float]:
    """x of each column axis."""
    return [0.0] if spec.column_count == 1 else [0.0, float(spec.column_spacing)]


def arm_heights(spec: StructureSpec) -> list[float]:
    """y of each arm axis (upper arm first)."""
    if not spec.arm_count:
        return []
    top = spec.column_height - spec.arm_diameter / 2
    s = spec.arm_spacing or 0.0
    return [top - k * s for k in range(spec.arm_count)]


def layout(spec: StructureSpec) -> list[PartNode]:
    """The nodes of ``spec``'s asset, parents before children (see the module docstring)."""
    W, H, T = spec.board_width, spec.board_height, spec.board_thickness
    D = spec.column_diameter
    L = spec.column_height
    gantry = spec.structure_type == "gantry"
    x0, y0, z_back, _ = board_box(spec)
    nodes: list[PartNode] = []

    # board: body (back + edges) and its front face as a child
    centre = np.array([x0 + W / 2, y0 + H / 2, z_back + T / 2])
    body = P.box((W, H, T), faces=("+x", "-x", "+y", "-y", "-z"))
    nodes.append(PartNode("board", "board", spec.sign_id, centre, body, "board_back",
                          {"width": W, "height": H, "thickness": T},
                          {"width": "board_width", "height": "board_height", "thickness": "board_thickness"},
                          role="board"))
    nodes.append(PartNode("board_front", "board_front", "board", np.array([0.0, 0.0, T / 2]),
                          P.quad_xy(W, H), "board_front", {"width": W, "height": H},
                          {"width": "board_width", "height": "board_height"}, role="board face"))

    xs = column_positions(spec)
    plate = max(2 * D, D + 0.1)
    plate_t = float(np.clip(0.1 * D, 0.012, 0.04))
    for i, x in enumerate(xs):
        nodes.append(PartNode(f"column_{i}", "column", "structure", np.array([x, 0.0, 0.0]),
                              P.cylinder(D / 2, L, "y"), "steel", {"diameter": D, "height": L},
                              {"diameter": "column_diameter", "height": "column_height"},
                              role="leg" if gantry else "column", index=i))
        nodes.append(PartNode(f"base_plate_{i}", "base_plate", "structure", np.array([x, 0.0, 0.0]),
                              P.box((plate, plate_t, plate), center=(0.0, plate_t / 2, 0.0)), "steel",
                              {"width": plate, "thickness": plate_t, "depth": plate}, {},
                              role="base plate", index=i,
                              extra={"rule": "side max(2 D, D + 0.1 m), thickness clamp(0.1 D, 12 mm, 40 mm)"}))

    ys = arm_heights(spec)
    if ys:
        Da = spec.arm_diameter
        for k, y in enumerate(ys):
            nodes.append(PartNode(f"arm_{k}", "arm", "structure", np.array([0.0, y, 0.0]),
                                  P.cylinder(Da / 2, spec.arm_length, "x"), "steel",
                                  {"diameter": Da, "length": spec.arm_length},
                                  {"diameter": "arm_diameter", "length": "arm_length"},
                                  role="beam" if gantry else "arm", index=k))
        collar_r = 0.6 * D + 0.01
        collar_h = 1.6 * Da
        j = 0
        for k, y in enumerate(ys):
            for i, x in enumerate(xs):
                if x > spec.arm_length + 1e-9:
                    continue  # a short gantry beam that does not reach leg 1
                nodes.append(PartNode(f"joint_{j}", "joint", "structure", np.array([x, y - collar_h / 2, 0.0]),
                                      P.cylinder(collar_r, collar_h, "y"), "steel",
                                      {"diameter": 2 * collar_r, "height": collar_h}, {},
                                      role="arm-to-column joint", index=j,
                                      extra={"arm": f"arm_{k}", "column": f"column_{i}",
                                             "rule": "collar diameter 1.2 D + 20 mm, height 1.6 Da"}))
                j += 1
        y_lo = min(y0 + 0.1 * H, min(ys))
        y_hi = max(y0 + 0.9 * H, max(ys))
        depth = z_back - 0.001  # from the arm axis to 1 mm short of the board back (no coplanar faces)
        for b, x in enumerate((x0 + BRACKET_INSET * W, x0 + (1 - BRACKET_INSET) * W)):
            nodes.append(PartNode(f"bracket_{b}", "bracket", "structure",
                                  np.array([x, (y_lo + y_hi) / 2, depth / 2]),
                                  P.box((BRACKET_WIDTH_M, y_hi - y_lo, depth)), "steel",
                                  {"width": BRACKET_WIDTH_M, "height": y_hi - y_lo, "depth": depth}, {},
                                  role="board bracket", index=b,
                                  extra={"rule": f"{BRACKET_INSET:g} W in from each board edge, "
                                                 "from the arms to the board back"}))
    return nodes


def asset_bounds(spec: StructureSpec) -> np.ndarray:
    """(2, 3) axis-aligned bounds of the assembled asset (union of the parts), metres."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    offsets: dict[str, np.ndarray] = {spec.sign_id: np.zeros(3), "structure": np.zeros(3)}
    for n in layout(spec):
        off = offsets[n.parent] + n.translation
        offsets[n.name] = off
        b = n.mesh.bounds + off
        lo = np.minimum(lo, b[0])
        hi = np.maximum(hi, b[1])
    return np.array([lo, hi])
