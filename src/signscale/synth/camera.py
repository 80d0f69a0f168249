"""Camera intrinsics and pose sampling for synthetic scenes.

Camera frame (OpenCV): x right, y down, z forward (the optical axis). A pose is the rotation
``R_cw`` (world → camera) and the camera centre ``C`` in world metres: ``x_c = R_cw (x_w − C)``.
Heading ``yaw`` is measured from the road direction +Y towards +X (to the right), ``pitch``
is positive upwards, ``roll`` turns the image clockwise about the optical axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.camera import Camera
from .params import CAMERA_MODELS, CAMERA_WEIGHTS, SceneRanges


@dataclass(frozen=True)
class Pose:
    """World → camera rotation, camera centre (m), and the angles it was built from (rad)."""

    R_cw: np.ndarray
    C: np.ndarray
    yaw: float
    pitch: float
    roll: float

    def to_camera(self, pts_w: np.ndarray) -> np.ndarray:
        """N×3 world points → N×3 camera-frame points."""
        return (np.asarray(pts_w, float).reshape(-1, 3) - self.C) @ self.R_cw.T


def rotation_from_angles(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``R_cw`` for a camera looking along heading ``yaw``, elevation ``pitch``, with ``roll``."""
    f = np.array([math.cos(pitch) * math.sin(yaw), math.cos(pitch) * math.cos(yaw), math.sin(pitch)])
    r = np.array([math.cos(yaw), -math.sin(yaw), 0.0])
    d = np.cross(f, r)
    cr, sr = math.cos(roll), math.sin(roll)
    r2 = cr * r + sr * d
    d2 = -sr * r + cr * d
    return np.stack([r2, d2, f])  # rows: camera axes in world coordinates


def angles_towards(direction: np.ndarray) -> tuple[float, float]:
    """(yaw, pitch) of a world direction vector."""
    x, y, z = np.asarray(direction, float)
    return math.atan2(x, y), math.atan2(z, math.hypot(x, y))


def intrinsics(model: str, width: int, height: int, focal_scale: float = 1.0) -> Camera:
    """Intrinsics of ``model`` (see :data:`CAMERA_MODELS`) at ``width × height``.

    The horizontal field of view and the relative principal point are kept; pixels are square.
    """
    try:
        w0, h0, fx0, fy0, cx0, cy0, _ = CAMERA_MODELS[model]
    except KeyError:
        raise ValueError(f"unknown camera model {model!r}; known: {', '.join(CAMERA_MODELS)}") from None
    fx = fx0 * width / w0 * focal_scale
    return Camera(fx, fx * fy0 / fx0, cx0 / w0 * width, cy0 / h0 * height, int(width), int(height), "truth")


def sample_model(rng: np.random.Generator) -> str:
    names = list(CAMERA_WEIGHTS)
    p = np.array([CAMERA_WEIGHTS[n] for n in names], float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def sample_orientation(rng: np.random.Generator, model: str, cam: Camera, C: np.ndarray,
                       target: np.ndarray, ranges: SceneRanges) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in radians: dash cameras look down the road, phones at ``target``."""
    if model == "phone":
        yaw, pitch = angles_towards(target - C)
        hx = math.atan(cam.width / (2 * cam.fx))
        hy = math.atan(cam.height / (2 * cam.fy))
        j = ranges.phone_aim_jitter
        yaw += rng.uniform(-j, j) * hx
        pitch += rng.uniform(-j, j) * hy
        roll = math.radians(rng.uniform(*ranges.phone_roll_deg))
    else:
        yaw = math.radians(rng.uniform(*ranges.dash_yaw_deg))
        pitch = math.radians(rng.uniform(*ranges.dash_pitch_deg))
        roll = math.radians(rng.uniform(*ranges.dash_roll_deg))
    return yaw, pitch, roll
