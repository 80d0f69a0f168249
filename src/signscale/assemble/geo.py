"""Geo-placement of a sign from the photo's EXIF GPS and the PnP offset of the board.

Only what the photo states is used: no GPS in the EXIF → :func:`read_exif_gps` returns
``None``; no GPSImgDirection → :func:`geo_place` cannot turn the camera-frame offset into a
compass direction and returns ``(None, None, None)``. Nothing is guessed.

Assumptions of :func:`geo_place` (documented limits):

* the camera is roughly level (the offset's vertical component is ignored, the forward and
  right components are used as a horizontal displacement);
* ``GPSImgDirection`` is the compass direction of the optical axis; magnetic directions
  (``GPSImgDirectionRef = 'M'``) are used as they are (no declination model; in Japan the
  declination is 5–10° west);
* the board faces the camera's direction of travel, i.e. the sign faces
  ``camera heading + 180°`` (guide signs are mounted facing approaching traffic);
* the displacement is applied on the WGS 84 ellipsoid's local tangent plane (exact to
  well under a centimetre at sign distances).
"""

from __future__ import annotations

import io
import math
import os
from typing import Any

import numpy as np

_A = 6378137.0                   # WGS 84 semi-major axis, m
_F = 1 / 298.257223563
_E2 = _F * (2 - _F)

GPS_IFD = 0x8825
#: GPS IFD tag numbers (EXIF 2.3)
TAG_LAT_REF, TAG_LAT, TAG_LON_REF, TAG_LON = 1, 2, 3, 4
TAG_ALT_REF, TAG_ALT = 5, 6
TAG_DIR_REF, TAG_DIR = 16, 17


def _rational(v: Any) -> float | None:
    """An EXIF rational (PIL IFDRational, (num, den) tuple or number) → float; None if invalid."""
    try:
        if isinstance(v, tuple) and len(v) == 2:
            num, den = v
            if float(den) == 0:
                return None
            f = float(num) / float(den)
        else:
            f = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if math.isfinite(f) else None


def _dms(v: Any) -> float | None:
    if v is None:
        return None
    if isinstance(v, (list, tuple)) and len(v) == 3:
        parts = [_rational(x) for x in v]
        if any(p is None for p in parts):
            return None
        d, m, s = parts
        return d + m / 60.0 + s / 3600.0
    return _rational(v)


def _ref(v: Any) -> str | None:
    if v is None:
        return None
    if isinstance(v, bytes):
        v = v.decode("ascii", "replace")
    s = str(v).strip("\x00 ").upper()
    return s or None


def _gps_ifd(source: Any) -> dict[int, Any] | None:
    """The GPS IFD as {tag: value} from a path, bytes, PIL image or dict."""
    if isinstance(source, dict):
        if "GPS" in source:  # signscale.build.load's exif dict
            inner = source["GPS"]
            return {int(k): v for k, v in inner.items()} if isinstance(inner, dict) else None
        if GPS_IFD in source and isinstance(source[GPS_IFD], dict):
            return {int(k): v for k, v in source[GPS_IFD].items()}
        try:
            return {int(k): v for k, v in source.items()}
        except (TypeError, ValueError):
            return None
    from PIL import Image, UnidentifiedImageError

    if isinstance(source, Image.Image):
        img = source
        exif = img.getexif()
    else:
        try:
            if isinstance(source, (bytes, bytearray, memoryview)):
                img = Image.open(io.BytesIO(bytes(source)))
            elif isinstance(source, (str, os.PathLike)):
                img = Image.open(source)
            else:
                raise TypeError(f"read_exif_gps: unsupported source type {type(source).__name__}")
        except (UnidentifiedImageError, OSError):
            return None
        with img:
            exif = img.getexif()
            return _ifd_of(exif)
    return _ifd_of(exif)


def _ifd_of(exif) -> dict[int, Any] | None:
    try:
        gps = exif.get_ifd(GPS_IFD)
    except Exception:  # corrupt EXIF: treated as absent
        return None
    return {int(k): v for k, v in gps.items()} if gps else None


def read_exif_gps(source: Any) -> dict[str, Any] | None:
    """The photo's GPS position (and camera heading) from its EXIF, or ``None``.

    Args:
        source: an image path, the file's bytes, a ``PIL.Image``, or a dict: the GPS IFD
            ({tag number: value}), ``{0x8825: gps_ifd}``, or an exif dict with a ``"GPS"``
            entry (as :func:`signscale.build.load.decode_image` gives).

    Returns:
        ``{"lat": deg (+N), "lon": deg (+E), "alt_m": float | None, "heading_deg":
        float | None (GPSImgDirection, 0 = north, clockwise), "heading_ref": "T" | "M" |
        None}``; ``None`` when the EXIF has no usable latitude/longitude (missing, corrupt,
        out of range, or the 0°/0° that cameras write without a fix).
    """
    gps = _gps_ifd(source)
    if not gps:
        return None
    lat, lon = _dms(gps.get(TAG_LAT)), _dms(gps.get(TAG_LON))
    if lat is None or lon is None:
        return None
    if _ref(gps.get(TAG_LAT_REF)) == "S":
        lat = -lat
    if _ref(gps.get(TAG_LON_REF)) == "W":
        lon = -lon
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
        return None
    alt = _rational(gps.get(TAG_ALT)) if gps.get(TAG_ALT) is not None else None
    if alt is not None:
        alt_ref = gps.get(TAG_ALT_REF)
        if isinstance(alt_ref, bytes):
            alt_ref = alt_ref[:1] == b"\x01"
        if alt_ref in (1, True):
            alt = -alt
    heading = _rational(gps.get(TAG_DIR)) if gps.get(TAG_DIR) is not None else None
    if heading is not None and not (0.0 <= heading <= 360.0):
        heading = None
    return {"lat": lat, "lon": lon, "alt_m": alt,
            "heading_deg": None if heading is None else heading % 360.0,
            "heading_ref": _ref(gps.get(TAG_DIR_REF)) if heading is not None else None}


def offset_latlon(lat: float, lon: float, east_m: float, north_m: float) -> tuple[float, float]:
    """(lat, lon) in degrees after moving ``east_m`` / ``north_m`` on the WGS 84 tangent plane."""
    phi = math.radians(lat)
    s2 = math.sin(phi) ** 2
    m = _A * (1 - _E2) / (1 - _E2 * s2) ** 1.5   # meridian radius of curvature
    n = _A / math.sqrt(1 - _E2 * s2)              # prime-vertical radius
    dlat = math.degrees(north_m / m)
    cos_phi = math.cos(phi)
    if abs(cos_phi) < 1e-12:
        raise ValueError("cannot move east at a pole")
    dlon = math.degrees(east_m / (n * cos_phi))
    lon2 = (lon + dlon + 180.0) % 360.0 - 180.0
    return lat + dlat, lon2


def geo_place(camera_lat: float | None, camera_lon: float | None, camera_heading_deg: float | None,
              tvec: Any) -> tuple[float | None, float | None, float | None]:
    """The sign's position and the compass direction its front faces.

    Args:
        camera_lat, camera_lon: the photo's GPS position, degrees (+N, +E).
        camera_heading_deg: compass direction of the optical axis (GPSImgDirection; 0 =
            north, 90 = east).
        tvec: the board centre in the camera frame (OpenCV: x right, y down, z forward),
            metres — the PnP translation of the sizing engine.

    Returns:
        ``(lat, lon, heading_deg)`` of the board centre and the direction its front faces
        (0 = north, clockwise), or ``(None, None, None)`` when any input is missing or not
        finite (see the module docstring: nothing is guessed).

    Raises:
        ValueError: for a tvec that is not 3 numbers, or a latitude/longitude out of range.
    """
    if camera_lat is None or camera_lon is None or camera_heading_deg is None or tvec is None:
        return None, None, None
    t = np.asarray(tvec, dtype=float).reshape(-1)
    if t.size != 3:
        raise ValueError(f"tvec must be 3 numbers (x right, y down, z forward), got {t.size}")
    vals = [float(camera_lat), float(camera_lon), float(camera_heading_deg), *t.tolist()]
    if not all(math.isfinite(v) for v in vals):
        return None, None, None
    if not (-90.0 <= camera_lat <= 90.0 and -180.0 <= camera_lon <= 180.0):
        raise ValueError(f"camera position out of range: lat {camera_lat}, lon {camera_lon}")
    theta = math.radians(camera_heading_deg)
    right, forward = float(t[0]), float(t[2])
    east = forward * math.sin(theta) + right * math.cos(theta)
    north = forward * math.cos(theta) - right * math.sin(theta)
    lat, lon = offset_latlon(float(camera_lat), float(camera_lon), east, north)
    return lat, lon, (float(camera_heading_deg) + 180.0) % 360.0
