"""Camera intrinsics for a build: camera file, EXIF focal length, or the default field of view.

Camera file (``--camera``): CSV or Parquet with columns ``image, fx, fy, cx, cy`` (pixels).
``image`` is a path relative to IMAGES, or ``*`` for the default of all images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..geometry.camera import Camera

REQUIRED = ("image", "fx", "fy", "cx", "cy")


class CameraFileError(ValueError):
    """The camera file as a whole is unusable (unreadable, columns missing)."""


@dataclass
class CameraTable:
    """Parsed camera file: per-image intrinsics, an optional default, and per-row problems."""

    per_image: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    default: tuple[float, float, float, float] | None = None
    problems: dict[str, str] = field(default_factory=dict)  # image → reason (bad row)

    def camera_for(self, image: str, width: int, height: int, exif: dict | None = None) -> Camera:
        """Intrinsics for ``image``: file row, ``*`` row, EXIF 35 mm focal, else default FOV.

        Raises:
            ValueError: the camera file has an invalid row for this image.
        """
        if image in self.problems:
            raise ValueError(self.problems[image])
        row = self.per_image.get(image) or self.default
        if row is not None:
            fx, fy, cx, cy = row
            return Camera(fx, fy, cx, cy, width, height, "file")
        return camera_from_exif(width, height, exif)

    def unmatched(self, images: list[str] | set[str]) -> list[str]:
        """Image names of the file's rows (good or bad) that name none of ``images``, sorted.

        Such rows (a deleted image, a typo, ``../x.jpg``, an absolute path) are never opened:
        names are only compared with the listed inputs' paths relative to IMAGES.
        """
        present = set(images)
        return sorted((set(self.per_image) | set(self.problems)) - present - {"*"})


def camera_from_exif(width: int, height: int, exif: dict | None) -> Camera:
    f35 = (exif or {}).get("FocalLengthIn35mmFilm")
    if f35 and math.isfinite(f35) and f35 > 0:
        return Camera.from_focal_35mm(width, height, float(f35))
    return Camera.from_fov(width, height)


def read_camera_file(path: str | Path | None) -> CameraTable:
    """Parse a camera file. Bad rows are recorded in ``problems``, not raised.

    Raises:
        CameraFileError: unreadable file or missing columns.
    """
    table = CameraTable()
    if path is None:
        return table
    path = Path(path)
    try:
        df = pd.read_parquet(path) if path.suffix.lower() == ".parquet" else pd.read_csv(path, dtype={"image": str})
    except FileNotFoundError:
        raise CameraFileError(f"camera file not found: {path}") from None
    except Exception as exc:
        raise CameraFileError(f"cannot read camera file {path}: {exc}") from None
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise CameraFileError(f"camera file {path}: missing column(s) {', '.join(missing)} (need {', '.join(REQUIRED)})")
    for i, r in enumerate(df.to_dict("records")):
        image = str(r["image"]).strip()
        vals = []
        bad = None
        for c in ("fx", "fy", "cx", "cy"):
            try:
                v = float(r[c])
            except (TypeError, ValueError):
                bad = f"{c}={r[c]!r} is not a number"
                break
            if not math.isfinite(v):
                bad = f"{c}={r[c]!r} is not finite"
                break
            if c in ("fx", "fy") and v <= 0:
                bad = f"{c}={v:g} must be a positive focal length in pixels"
                break
            vals.append(v)
        if bad:
            table.problems[image] = f"camera file row {i + 2} ({image}): {bad}"
            continue
        if image == "*":
            table.default = tuple(vals)  # type: ignore[assignment]
        else:
            table.per_image[image] = tuple(vals)  # type: ignore[assignment]
    if "*" in table.problems and table.default is None:
        raise CameraFileError(table.problems["*"])
    return table
