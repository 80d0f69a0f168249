"""Camera intrinsics for a build: camera file, EXIF focal length, or the default field of view.

Camera file (``--camera``): CSV or Parquet with columns ``image, fx, fy, cx, cy`` (pixels).
``image`` is a path relative to IMAGES, or ``*`` for the default of all images.

Optional columns say what the camera is; the sizing engine takes its camera-pitch prior from
them (the board's elevation above the camera, a size-class cue, needs the pitch). Empty cells
and absent columns mean "not given" (the defaults, as without the columns):

* ``mount``: ``vehicle`` (a dash camera looking down the road: the fitted vehicle pitch
  prior), ``handheld`` (a phone aimed by hand: a broad fitted prior) or ``unknown`` (default:
  the pitch is estimated from the board's own tilt);
* ``pitch_deg``: the camera's measured pitch in degrees, positive above the horizon (extrinsic
  calibration, IMU); it overrides the mount's prior;
* ``pitch_sigma_deg``: its 1-σ in degrees (needs ``pitch_deg``; default
  ``SizingConfig.measured_pitch_sigma_deg``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..geometry.camera import MOUNTS, Camera, valid_pitch_deg, valid_pitch_sigma_deg

REQUIRED = ("image", "fx", "fy", "cx", "cy")
#: Optional columns: what the camera is (see the module doc).
OPTIONAL = ("mount", "pitch_deg", "pitch_sigma_deg")


class CameraFileError(ValueError):
    """The camera file as a whole is unusable (unreadable, columns missing)."""


@dataclass
class CameraTable:
    """Parsed camera file: per-image intrinsics, an optional default, and per-row problems."""

    per_image: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    default: tuple[float, float, float, float] | None = None
    problems: dict[str, str] = field(default_factory=dict)  # image → reason (bad row)
    #: image (or ``*``) → the optional columns given for its row (``mount``, ``pitch_deg``,
    #: ``pitch_sigma_deg``; only those not empty)
    kinds: dict[str, dict] = field(default_factory=dict)

    def camera_for(self, image: str, width: int, height: int, exif: dict | None = None) -> Camera:
        """Intrinsics for ``image``: file row, ``*`` row, EXIF 35 mm focal, else default FOV.

        Raises:
            ValueError: the camera file has an invalid row for this image.
        """
        if image in self.problems:
            raise ValueError(self.problems[image])
        row, key = self._row(image)
        if row is not None:
            fx, fy, cx, cy = row
            return Camera(fx, fy, cx, cy, width, height, "file", **self.kinds.get(key, {}))
        return camera_from_exif(width, height, exif)

    def _row(self, image: str) -> tuple[tuple[float, float, float, float] | None, str]:
        """``image``'s intrinsics row and the key of its optional columns: its own row, else the
        ``*`` row (``(None, "*")`` when the file has neither)."""
        row = self.per_image.get(image)
        return (row, image) if row is not None else (self.default, "*")

    def row_key(self, image: str) -> str:
        """What this file says about ``image`` (its row or the ``*`` row, its optional columns,
        or its row's problem), as a canonical string: part of the image's work key."""
        if image in self.problems:  # a bad row: the image fails on it, whatever the * row says
            return json.dumps({"problem": self.problems[image]})
        row, key = self._row(image)
        return json.dumps({"row": list(row) if row else None, "kind": self.kinds.get(key)}, sort_keys=True)

    def subset(self, images) -> "CameraTable":
        """The rows of ``images`` and the ``*`` row only: what a batch of those images needs
        (a worker gets this with each batch instead of the whole file)."""
        names = set(images)
        return CameraTable(per_image={k: v for k, v in self.per_image.items() if k in names},
                           default=self.default,
                           problems={k: v for k, v in self.problems.items() if k in names},
                           kinds={k: v for k, v in self.kinds.items() if k in names or k == "*"})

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


def _empty(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or (isinstance(v, str) and not v.strip())


def _camera_kind(r: dict) -> tuple[dict, str | None]:
    """The optional columns of one row as :class:`Camera` keywords, or the reason they are bad."""
    kind: dict = {}
    m = r.get("mount")
    if not _empty(m):
        m = str(m).strip().lower()
        if m not in MOUNTS:
            return {}, f"mount={r['mount']!r} is not one of {', '.join(MOUNTS)}"
        kind["mount"] = m
    for c, valid, what in (("pitch_deg", valid_pitch_deg, "a pitch within (-90, 90) degrees"),
                           ("pitch_sigma_deg", valid_pitch_sigma_deg, "a 1-sigma within (0, 45] degrees")):
        v = r.get(c)
        if _empty(v):
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            return {}, f"{c}={v!r} is not a number"
        if not valid(x):
            return {}, f"{c}={v!r} must be {what}"
        kind[c] = x
    if "pitch_sigma_deg" in kind and "pitch_deg" not in kind:
        return {}, "pitch_sigma_deg is given without pitch_deg"
    return kind, None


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
    csv = path.suffix.lower() != ".parquet"
    if csv and not isinstance(df.index, pd.RangeIndex):  # pandas took the first column for an index
        raise CameraFileError(f"camera file {path}: its first row has more fields than its header "
                              f"({', '.join(map(str, df.columns))})")
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise CameraFileError(f"camera file {path}: missing column(s) {', '.join(missing)} (need {', '.join(REQUIRED)})")
    first_row: dict[str, tuple[int, tuple, str | None]] = {}  # image → (row, values, problem) of its first row
    for i, r in enumerate(df.to_dict("records")):
        image = str(r["image"]).strip()
        while image.startswith("./"):  # the same path as the listing's (relative to IMAGES)
            image = image[2:]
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
        kind: dict = {}
        if not bad:
            kind, bad = _camera_kind(r)
        said = (tuple(vals), tuple(sorted(kind.items())))  # what the row says of its image
        seen = first_row.setdefault(image, (i + 2, said, bad))
        if seen[0] != i + 2 and (seen[1] != said or seen[2] or bad):
            # two rows for one image that do not say the same: which one is meant is not known
            bad = f"rows {seen[0]} and {i + 2} both give {image!r}, with different values: keep one"
            table.per_image.pop(image, None)
            table.kinds.pop(image, None)
            if image == "*":
                table.default = None
        if image in table.problems:  # a row of an image already refused: it stays refused
            continue
        if bad:
            table.problems[image] = f"camera file row {i + 2} ({image}): {bad}"
            continue
        if kind:
            table.kinds[image] = kind
        if image == "*":
            table.default = tuple(vals)  # type: ignore[assignment]
        else:
            table.per_image[image] = tuple(vals)  # type: ignore[assignment]
    if "*" in table.problems:  # the row every image without its own falls back on
        raise CameraFileError(table.problems["*"])
    return table
