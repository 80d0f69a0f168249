"""The pinhole camera used by every stage.

Intrinsics come from (in order of preference) a camera file, the photo's EXIF focal length,
or a documented default field of view (:data:`DEFAULT_HFOV_DEG`); ``source`` records which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

#: Horizontal field of view assumed when neither a camera file nor EXIF gives intrinsics.
#: 60° sits between dash cameras (nuScenes front 64.6°, Cityscapes 48.7°) and phones (~65°).
DEFAULT_HFOV_DEG = 60.0
#: 35 mm-equivalent sensor width used to turn an EXIF 35 mm focal length into pixels.
FULL_FRAME_WIDTH_MM = 36.0
#: What the camera is, as a camera file may say (:attr:`Camera.mount`): a ``vehicle`` (dash)
#: camera looks down the road with a nearly fixed pitch; a ``handheld`` one (a phone) is aimed
#: by hand; ``unknown`` (the default) says nothing.
MOUNTS = ("vehicle", "handheld", "unknown")


def valid_pitch_deg(v) -> bool:
    """A camera pitch in degrees: a finite number within (-90, 90)."""
    return isinstance(v, (int, float)) and math.isfinite(v) and -90 < v < 90


def valid_pitch_sigma_deg(v) -> bool:
    """A camera pitch's 1-σ in degrees: a finite number within (0, 45]."""
    return isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 45


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics in pixels for an image of ``width`` × ``height``.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels.
        width, height: image size in pixels.
        source: where the intrinsics came from: ``file``, ``exif``, ``default`` or ``truth``.
        mount: what the camera is, one of :data:`MOUNTS` (default ``unknown``); the sizing
            engine takes a prior on the camera pitch from it (``SizingConfig.pitch_prior``).
        pitch_deg: measured camera pitch in degrees, positive when the optical axis points above
            the horizon (e.g. from the vehicle's extrinsic calibration or the phone's IMU), or
            None.
        pitch_sigma_deg: 1-σ of ``pitch_deg`` in degrees (None: ``SizingConfig.measured_pitch_sigma_deg``);
            only with ``pitch_deg``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    source: str = "file"
    mount: str = "unknown"
    pitch_deg: float | None = None
    pitch_sigma_deg: float | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"camera {name} must be a positive finite number of pixels, got {v!r}")
        for name in ("cx", "cy"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"camera {name} must be finite, got {v!r}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera image size must be positive, got {self.width}x{self.height}")
        if self.mount not in MOUNTS:
            raise ValueError(f"camera mount must be one of {', '.join(MOUNTS)}, got {self.mount!r}")
        if self.pitch_deg is not None and not valid_pitch_deg(self.pitch_deg):
            raise ValueError(f"camera pitch_deg must be a finite angle within (-90, 90) degrees, got {self.pitch_deg!r}")
        if self.pitch_sigma_deg is not None:
            if self.pitch_deg is None:
                raise ValueError("camera pitch_sigma_deg is given without pitch_deg")
            if not valid_pitch_sigma_deg(self.pitch_sigma_deg):
                raise ValueError(f"camera pitch_sigma_deg must be within (0, 45] degrees, got {self.pitch_sigma_deg!r}")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / (2 * self.fx)))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float = DEFAULT_HFOV_DEG,
                 source: str = "default") -> "Camera":
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(f, f, width / 2, height / 2, int(width), int(height), source)

    @classmethod
    def from_focal_35mm(cls, width: int, height: int, focal_35mm: float, source: str = "exif") -> "Camera":
        """From the EXIF ``FocalLengthIn35mmFilm`` value (mm on a 36 mm wide frame)."""
        if not (focal_35mm and focal_35mm > 0):
            raise ValueError(f"35 mm focal length must be positive, got {focal_35mm!r}")
        f = focal_35mm / FULL_FRAME_WIDTH_MM * max(width, height)
        return cls(f, f, width / 2, height / 2, int(width), int(height), source)

    def scaled(self, sx: float, sy: float | None = None) -> "Camera":
        """Intrinsics for the same camera after resizing the image by ``sx`` (and ``sy``)."""
        sy = sx if sy is None else sy
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy,
                       width=int(round(self.width * sx)), height=int(round(self.height * sy)))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project N×3 camera-frame points (x right, y down, z forward, metres) to N×2 px."""
        p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        z = p[:, 2:3]
        return np.hstack([self.fx * p[:, :1] / z + self.cx, self.fy * p[:, 1:2] / z + self.cy])

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height, "source": self.source, "mount": self.mount,
                "pitch_deg": self.pitch_deg, "pitch_sigma_deg": self.pitch_sigma_deg}
