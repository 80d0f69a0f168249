"""Parametric mesh primitives as plain arrays (no trimesh): boxes, capped cylinders, quads.

Every primitive returns a :class:`MeshData` with float32-ready vertices (metres), int faces
wound counter-clockwise seen from outside, per-vertex unit normals (flat faces get their own
vertices, so edges stay sharp) and optional UVs (OpenGL convention: v = 0 at the bottom).

Cylinders use :data:`SEGMENTS` sides (a multiple of 4) with a vertex at angle 0, so their
extent along both cross-section axes is exactly the diameter — bounding boxes of exported
assets therefore equal the input dimensions.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

#: Sides of a cylinder (multiple of 4: extreme vertices lie on both cross-section axes).
SEGMENTS = 32

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class MeshData:
    """A triangle mesh: ``vertices`` (N, 3), ``faces`` (M, 3) int, ``normals`` (N, 3), ``uv`` (N, 2) or None."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None = None

    def translated(self, offset) -> "MeshData":
        return MeshData(self.vertices + np.asarray(offset, dtype=float), self.faces, self.normals, self.uv)

    @property
    def bounds(self) -> np.ndarray:
        return np.array([self.vertices.min(axis=0), self.vertices.max(axis=0)])


# (normal, u axis, v axis) with u × v = normal, for the 6 faces of an axis-aligned box
_BOX_FACES = {
    "+x": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-x": ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    "+y": ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    "-y": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    "+z": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    "-z": ((0, 0, -1), (0, 1, 0), (1, 0, 0)),
}


@functools.lru_cache(maxsize=16)
def _box_frame(faces: tuple[str, ...]):
    """What a box's mesh has whatever its size, for the sides ``faces``: their normals, u and v
    axes as (F, 3) float arrays, the per-vertex normals (4 per side) and the faces. Cached (a
    sign has several boxes of the same sides); arrays are read-only.

    Raises:
        ValueError: an unknown face name (the first one).
    """
    for name in faces:
        if name not in _BOX_FACES:
            raise ValueError(f"unknown box face {name!r}; expected one of {sorted(_BOX_FACES)}")
    n, u, v = (np.array([_BOX_FACES[name][i] for name in faces], dtype=float).reshape(-1, 3) for i in range(3))
    norms = np.repeat(n, 4, axis=0)
    o = 4 * np.arange(len(faces))[:, None]
    tris = (o[:, None, :] + np.array([[0, 1, 2], [0, 2, 3]])[None]).reshape(-1, 3).astype(np.int64)
    for a in (n, u, v, norms, tris):
        a.flags.writeable = False
    return n, u, v, norms, tris


def box(size, center=(0.0, 0.0, 0.0), faces: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")) -> MeshData:
    """An axis-aligned box of ``size`` (sx, sy, sz) around ``center``; ``faces`` picks which sides to emit.

    Per side (normal n, axes u and v) the centre ``base = c + n·half`` and the corners
    ``base ∓ u·half ∓ v·half`` (counter-clockwise seen from outside), all sides at once.

    Raises:
        ValueError: for a non-positive size or an unknown face name.
    """
    size = np.asarray(size, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"box size must be 3 positive finite numbers, got {size.tolist()}")
    n, u, v, norms, tris = _box_frame(tuple(faces))
    half = size / 2
    base = np.asarray(center, dtype=float) + n * half
    hu, hv = u * half, v * half
    lo, hi = base - hu, base + hu
    verts = np.stack([lo - hv, hi - hv, hi + hv, lo + hv], axis=1).reshape(-1, 3)
    return MeshData(verts, tris.copy(), norms.copy())


def quad_xy(width: float, height: float, center=(0.0, 0.0, 0.0)) -> MeshData:
    """A ``width`` × ``height`` rectangle in the XY plane facing +Z, UV (0,0) bottom-left → (1,1) top-right."""
    if not (width > 0 and height > 0):
        raise ValueError(f"quad size must be positive, got {width!r} x {height!r}")
    c = np.asarray(center, dtype=float)
    hw, hh = width / 2, height / 2
    verts = c + np.array([[-hw, -hh, 0], [hw, -hh, 0], [hw, hh, 0], [-hw, hh, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    return MeshData(verts, faces, normals, uv)


@functools.lru_cache(maxsize=16)
def _cylinder_frame(segments: int, axis: str):
    """What a cylinder's mesh has whatever its size: the ring's cosines and sines, the faces,
    the normals (rotated to ``axis``) and the rotation taking +Y to ``axis`` (``None`` for y).
    Cached: every sign has several cylinders of the same segment count. Arrays are read-only."""
    n = segments
    th = 2 * np.pi * np.arange(n) / n
    cs, sn = np.cos(th), np.sin(th)
    radial = np.stack([cs, np.zeros(n), sn], axis=1)
    i = np.arange(n)
    j = (i + 1) % n
    side_f = np.vstack([np.stack([i, n + i, n + j], axis=1), np.stack([i, n + j, j], axis=1)])
    # caps: centre + ring with flat normals
    o_top = 2 * n
    top_f = np.stack([np.zeros(n, dtype=np.int64), 1 + j, 1 + i], axis=1) + o_top
    o_bot = o_top + n + 1
    bot_f = np.stack([np.zeros(n, dtype=np.int64), 1 + i, 1 + j], axis=1) + o_bot
    normals = np.vstack([radial, radial, np.tile([0.0, 1.0, 0.0], (n + 1, 1)), np.tile([0.0, -1.0, 0.0], (n + 1, 1))])
    faces = np.vstack([side_f, top_f, bot_f]).astype(np.int64)
    rot = None
    if axis != "y":
        # proper rotations taking +Y to the requested axis (winding and handedness preserved)
        rot = {"x": np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], dtype=float),   # y → x
               "z": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)}[axis]  # y → z
        normals = normals @ rot.T
    for a in (cs, sn, faces, normals):
        a.flags.writeable = False
    return cs, sn, faces, normals, rot


def cylinder(radius: float, length: float, axis: str = "y", start=(0.0, 0.0, 0.0),
             segments: int = SEGMENTS) -> MeshData:
    """A capped cylinder of ``radius`` from ``start`` along +``axis`` for ``length`` metres.

    The side has smooth normals; each cap has its own vertices with the flat cap normal.

    Raises:
        ValueError: for non-positive sizes, an unknown axis or a segment count that is not a
            multiple of 4 (≥ 8).
    """
    if not (radius > 0 and length > 0 and np.isfinite(radius) and np.isfinite(length)):
        raise ValueError(f"cylinder radius and length must be positive, got {radius!r}, {length!r}")
    if axis not in _AXES:
        raise ValueError(f"unknown axis {axis!r}; expected x, y or z")
    if segments < 8 or segments % 4:
        raise ValueError(f"segments must be a multiple of 4 and >= 8, got {segments}")
    cs, sn, faces, normals, rot = _cylinder_frame(segments, axis)
    n = segments
    # canonical frame: axis = +Y, cross-section in (x, z)
    ring = np.stack([radius * cs, np.zeros(n), radius * sn], axis=1)
    top = ring + [0.0, length, 0.0]
    verts = np.vstack([ring, top, [[0.0, length, 0.0]], top, [[0.0, 0.0, 0.0]], ring])  # side, top cap, bottom cap
    if rot is not None:
        verts = verts @ rot.T
    return MeshData(verts + np.asarray(start, dtype=float), faces, normals)
