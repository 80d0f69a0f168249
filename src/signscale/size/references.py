"""Reference parts measured in the fronto-parallel board frame (paper §3.1).

A *measurement* is one standard dimension of one reference part expressed as a fraction of the
board: ``axis='w'`` → a horizontal length as a fraction of the board width (Δu), ``axis='h'``
→ a vertical length as a fraction of the board height (Δv). With the catalog value L (mm) of
the dimension, a 'w' measurement implies W = L / Δu and an 'h' one H = L / Δv.

Reference parts and what is measured:

* ``route_shield`` — box width (w) and height (h); catalog ``width`` / ``height`` (the box is
  the shield's outline).
* ``text_line`` — box height (h) = the nominal character height: catalog ``char_height``, or
  ``latin_cap_height`` when ``attributes['script'] == 'latin'``.
* ``arrow`` — the **shaft (stroke) width**, measured in the photo: the arrow box is resampled
  into the metric board frame, the white stroke is segmented (min RGB channel, white on
  blue/green), and the width is the mode of the horizontal and vertical run lengths with
  sub-pixel edges (0.5-level crossings). Runs touching the crop border are ignored. Without an
  image the arrow is not a usable reference (its box is not its stroke).

Each measurement carries ``sigma``: the 1-σ log-error from pixel noise (box edges, or the
stroke's edge noise and run scatter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..geometry.homography import local_jacobian
from ..geometry.rectify import BoardPlane, warp_board_region
from ..vocab import BOARD_PARTS
from .config import SizingConfig
from .model import Observation

REFERENCE_KINDS = ("route_shield", "text_line", "arrow")


@dataclass
class Measurement:
    """One measured dimension of one reference part (see module doc)."""

    part_id: str
    part: str
    dimension: str  # catalog dimension name
    axis: str  # 'w' (fraction of board width) | 'h' (fraction of board height)
    value: float
    sigma: float  # 1-σ of log(value) from pixel noise
    confidence: float
    method: str
    detail: dict[str, Any] = field(default_factory=dict)
    uv: np.ndarray | None = None  # the part's quad in board (u, v), for box-based measurements


class StrokeError(ValueError):
    """The arrow's stroke could not be measured (low contrast, nothing white, too small)."""


def part_uv(obs: Observation, plane: BoardPlane) -> np.ndarray:
    """The part's quad in board (u, v) coordinates, whatever its frame."""
    if obs.frame == "board":
        return np.asarray(obs.quad, dtype=float)
    if obs.frame == "image":
        return plane.px_to_uv(obs.quad)
    raise ValueError(f"part {obs.part_id or obs.part}: unknown frame {obs.frame!r}")


def box_extent(uv: np.ndarray) -> tuple[float, float]:
    """(Δu, Δv) of a TL, TR, BR, BL quad: mean of the opposite edges' extents."""
    du = 0.5 * (abs(uv[1, 0] - uv[0, 0]) + abs(uv[2, 0] - uv[3, 0]))
    dv = 0.5 * (abs(uv[3, 1] - uv[0, 1]) + abs(uv[2, 1] - uv[1, 1]))
    return float(du), float(dv)


def px_per_unit(plane: BoardPlane, uv_point) -> tuple[float, float]:
    """Image px per unit u and per unit v at a board point."""
    j = local_jacobian(plane.H, uv_point)
    return float(np.linalg.norm(j[:, 0])), float(np.linalg.norm(j[:, 1]))


def _crossings(profile: np.ndarray, level: float = 0.5) -> list[tuple[float, float, bool]]:
    """Runs of ``profile > level`` as (start, end, touches_border) with sub-pixel ends."""
    above = profile > level
    n = len(profile)
    if not above.any():
        return []
    d = np.diff(above.astype(np.int8))
    starts = list(np.nonzero(d == 1)[0] + 1)
    ends = list(np.nonzero(d == -1)[0] + 1)
    if above[0]:
        starts = [0] + starts
    if above[-1]:
        ends = ends + [n]
    out = []
    for s, e in zip(starts, ends):
        touches = s == 0 or e == n
        # sub-pixel: crossing between pixel s-1 and s, and between e-1 and e (pixel centres i + 0.5)
        if s > 0:
            a, b = profile[s - 1], profile[s]
            xs = (s - 1) + 0.5 + (level - a) / (b - a)
        else:
            xs = 0.0
        if e < n:
            a, b = profile[e - 1], profile[e]
            xe = (e - 1) + 0.5 + (a - level) / (a - b)
        else:
            xe = float(n)
        out.append((xs, xe, touches))
    return out


def blurred_box_width(q: np.ndarray) -> float | None:
    """Width (px) of a box profile blurred by an unknown Gaussian, from one sampled profile.

    ``q`` is the background-subtracted intensity across one stroke. With the integral I,
    variance V and peak P of the profile, a box of width w and contrast A blurred by σ has
    I = A·w, V = w²/12 + σ², P = A·erf(w / (2√2 σ)); w is solved by bisection. This needs
    neither the white level nor the blur, so thin strokes (a few photo px) are unbiased where
    a 0.5-threshold width is not. Returns None for a profile with no mass.
    """
    q = np.clip(np.asarray(q, dtype=float), 0.0, None)
    i = float(q.sum())
    if i <= 0:
        return None
    x = np.arange(len(q)) + 0.5
    m = float((x * q).sum() / i)
    v = float(((x - m) ** 2 * q).sum() / i)
    peak = float(q.max())
    wmax = math.sqrt(12.0 * v)
    if wmax <= 0:
        return None

    def f(w: float) -> float:
        sig2 = v - w * w / 12.0
        if sig2 <= 1e-12:
            return i / w - peak
        return (i / w) * math.erf(w / (2.0 * math.sqrt(2.0 * sig2))) - peak

    lo, hi = 1e-3 * wmax, wmax * (1 - 1e-9)
    if f(hi) >= 0:  # sharper than the model: flat top
        return i / peak
    if f(lo) <= 0:  # more peaked than a Gaussian (noise): contrast-free fallback
        return i / peak
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


#: Most profiles (rows, and columns) of the upsampled arrow crop measured for the stroke width.
MAX_PROFILES = 48


def _run_widths(profile: np.ndarray, ext: int) -> list[float]:
    """Sub-pixel widths of the white runs of one profile (runs touching the border dropped).

    A run is found by its 0.5-level crossings; its width is :func:`blurred_box_width` of the
    profile over the run widened by ``ext`` px on each side (clipped halfway to the
    neighbouring runs).
    """
    runs = _crossings(profile)
    out = []
    n = len(profile)
    for k, (xs, xe, touches) in enumerate(runs):
        if touches:
            continue
        lo = int(math.floor(xs)) - ext
        hi = int(math.ceil(xe)) + ext
        if k > 0:
            lo = max(lo, int(math.ceil((runs[k - 1][1] + xs) / 2)))
        if k + 1 < len(runs):
            hi = min(hi, int(math.floor((xe + runs[k + 1][0]) / 2)))
        lo, hi = max(lo, 0), min(hi, n)
        if lo == 0 or hi == n:
            continue
        w = blurred_box_width(profile[lo:hi])
        if w is not None:
            out.append(w)
    return out


def measure_stroke(image: np.ndarray, plane: BoardPlane, uv: np.ndarray,
                   stroke_sigma_px: float = 0.35) -> tuple[str, float, float, dict[str, Any]]:
    """Stroke (shaft) width of a white arrow inside a board-frame box.

    Args:
        image: the photo, H×W×3 uint8 (BGR or RGB: the min channel is used).
        plane: the board plane.
        uv: the arrow's quad in board coordinates.
        stroke_sigma_px: 1-σ edge-position error of the width in photo px.

    Returns:
        (axis, value, sigma, detail): axis 'w' (value = Δu) when most shaft runs are
        horizontal, else 'h' (value = Δv); sigma = 1-σ of log(value).

    Raises:
        StrokeError: see class doc.
    """
    u0, v0 = float(uv[:, 0].min()), float(uv[:, 1].min())
    u1, v1 = float(uv[:, 0].max()), float(uv[:, 1].max())
    if u1 - u0 <= 0 or v1 - v0 <= 0:
        raise StrokeError("empty arrow box")
    u0, v0, u1, v1 = max(u0, 0.0), max(v0, 0.0), min(u1, 1.0), min(v1, 1.0)
    if u1 - u0 <= 0 or v1 - v0 <= 0:
        raise StrokeError("arrow box lies outside the board")
    cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
    ppu_u, ppu_v = px_per_unit(plane, (cu, cv))
    # photo px per board-height unit (isotropic metric frame), then upsample ~4x, cap the size
    photo_ppu = max(ppu_v, ppu_u / plane.aspect)
    box_photo_px = max((u1 - u0) * ppu_u, (v1 - v0) * ppu_v)
    if box_photo_px < 4:
        raise StrokeError(f"arrow box only {box_photo_px:.1f} px in the photo")
    up = float(np.clip(4.0, 1.0, 700.0 / max(1.0, box_photo_px)))
    ppu = photo_ppu * up
    crop, _ = warp_board_region(image, plane, (u0, v0, u1, v1), ppu, margin=0.04)
    g = crop.astype(float)
    if g.ndim == 3:
        g = g.min(axis=2)
    bg, fg = np.percentile(g, 15), np.percentile(g, 99.5)
    if fg - bg < 30:
        raise StrokeError(f"no white stroke (contrast {fg - bg:.0f} grey levels)")
    p = np.clip((g - bg) / (fg - bg), 0.0, 1.0)
    ext = int(math.ceil(2.0 * up))  # ≈ 2 photo px of blur on each side
    # the crop is upsampled ~4x, so neighbouring profiles are nearly identical: at most
    # MAX_PROFILES evenly spaced rows and columns carry the same information at a fraction of the cost
    rows = p[np.unique(np.linspace(0, p.shape[0] - 1, min(MAX_PROFILES, p.shape[0])).astype(int))]
    cols = p.T[np.unique(np.linspace(0, p.shape[1] - 1, min(MAX_PROFILES, p.shape[1])).astype(int))]
    runs_h = [w for row in rows for w in _run_widths(row, ext)]
    runs_v = [w for col in cols for w in _run_widths(col, ext)]
    widths = np.array(runs_h + runs_v, dtype=float)
    is_h = np.array([True] * len(runs_h) + [False] * len(runs_v))
    min_run = max(2.0, 0.8 * up)
    keep = widths >= min_run
    widths, is_h = widths[keep], is_h[keep]
    if len(widths) < 5:
        raise StrokeError("too few stroke runs")
    # mode: the width supported by the most runs within ±6 %
    cand = np.quantile(widths, np.linspace(0.02, 0.98, 49))
    counts = [int(np.sum(np.abs(widths - c) <= 0.06 * c)) for c in cand]
    c0 = cand[int(np.argmax(counts))]
    sel = np.abs(widths - c0) <= 0.08 * c0
    if sel.sum() < 4:
        raise StrokeError("no dominant stroke width")
    n_h, n_v = int(np.sum(sel & is_h)), int(np.sum(sel & ~is_h))
    horizontal = n_h >= n_v
    use = sel & (is_h if horizontal else ~is_h)
    w_px = float(np.median(widths[use]))
    scatter = float(np.std(np.log(widths[use])) / math.sqrt(max(1, use.sum()))) if use.sum() > 1 else 0.05
    # metric crop px → board fraction
    if horizontal:
        axis, value = "w", w_px / ppu / plane.aspect
        photo_px = value * ppu_u
    else:
        axis, value = "h", w_px / ppu
        photo_px = value * ppu_v
    if photo_px < 2.0:
        raise StrokeError(f"stroke only {photo_px:.2f} px wide in the photo (< 2 px: unresolved)")
    # edge noise, run scatter, and the blur/stroke confusion of strokes only a few px wide
    sigma = math.sqrt((stroke_sigma_px / photo_px) ** 2 + scatter ** 2 + (0.5 * (1.5 / photo_px) ** 2) ** 2)
    detail = {"stroke_photo_px": round(photo_px, 3), "runs": int(use.sum()),
              "direction": "horizontal" if horizontal else "vertical", "upsample": round(up, 2)}
    return axis, float(value), float(sigma), detail


#: A text line without a ``script`` attribute whose height is below this fraction of the
#: sign's tallest such line is read as a romaji line (cap height H/2 under kanji of height H).
LATIN_HEIGHT_RATIO = 0.72


def _crop_box_px(o: Observation) -> tuple[float, float] | None:
    """(width, height) in pixels of the board-crop image the detector saw, for board-stage
    detections (``attributes['box_crop_px']``): the box edges are only as precise as that
    resolution, which can be coarser than the photo's."""
    box = o.attributes.get("box_crop_px")
    if not box or len(box) != 4:
        return None
    w, h = float(box[2]) - float(box[0]), float(box[3]) - float(box[1])
    return (w, h) if w > 0 and h > 0 else None


def _latin_lines_by_height(obs_parts: list[Observation], plane: BoardPlane) -> set[int]:
    """Indices of text lines (without a ``script`` attribute) that are romaji by their height.

    A detector has one ``text_line`` class; on a Japanese guide board the kanji place names
    are H tall and the romaji below them H/2 (capital height), so within one sign the lines
    fall into two height groups about 2× apart: the shorter group is Latin.
    """
    heights: dict[int, float] = {}
    for i, o in enumerate(obs_parts):
        if o.part != "text_line" or o.attributes.get("script"):
            continue
        try:
            uv = part_uv(o, plane)
        except ValueError:
            continue
        if np.all(np.isfinite(uv)):
            dv = box_extent(uv)[1]
            if dv > 0:
                heights[i] = dv
    if len(heights) < 2:
        return set()
    tallest = max(heights.values())
    return {i for i, h in heights.items() if h < LATIN_HEIGHT_RATIO * tallest}


def measure_references(obs_parts: list[Observation], plane: BoardPlane, image: np.ndarray | None,
                       config: SizingConfig) -> tuple[list[Measurement], list[dict[str, Any]]]:
    """Measure every usable reference part of a sign.

    Args:
        obs_parts: the sign's parts (any class; non-reference parts are ignored).
        plane: the rectified board.
        image: the photo or None.
        config: settings (pixel noise).

    Returns:
        (measurements, skipped): the measurements, and one dict per reference part that could
        not be used, ``{"part_id", "part", "reason"}``.
    """
    out: list[Measurement] = []
    skipped: list[dict[str, Any]] = []
    latin_by_height = _latin_lines_by_height(obs_parts, plane)
    for i, o in enumerate(obs_parts):
        if o.part not in REFERENCE_KINDS:
            continue
        pid = o.part_id or f"{o.part}-{i}"
        try:
            uv = part_uv(o, plane)
        except ValueError as e:
            skipped.append({"part_id": pid, "part": o.part, "reason": f"bad_frame: {e}"})
            continue
        if not np.all(np.isfinite(uv)):
            skipped.append({"part_id": pid, "part": o.part, "reason": "quad maps outside the board plane"})
            continue
        du, dv = box_extent(uv)
        centre = uv.mean(axis=0)
        if not (-0.05 <= centre[0] <= 1.05 and -0.05 <= centre[1] <= 1.05):
            skipped.append({"part_id": pid, "part": o.part, "reason": "part lies outside the board"})
            continue
        ppu_u, ppu_v = px_per_unit(plane, centre)
        conf = float(o.confidence)
        box_sigma = config.annotated_sigma_px if o.source == "annotated" else config.box_sigma_px
        crop_px = _crop_box_px(o)
        if o.part == "route_shield":
            for dim, axis, ext, ppx in (("width", "w", du, ppu_u), ("height", "h", dv, ppu_v)):
                if ext <= 0:
                    continue
                px = ext * ppx if crop_px is None else min(ext * ppx, crop_px[0 if axis == "w" else 1])
                out.append(Measurement(pid, o.part, dim, axis, ext, math.sqrt(2) * box_sigma / px,
                                       conf, "box", {"px": round(px, 2), "box_sigma_px": box_sigma}, uv))
        elif o.part == "text_line":
            script = str(o.attributes.get("script", "")).lower()
            latin = script == "latin" if script else i in latin_by_height
            script_source = "attribute" if script else "relative_height"
            dim = "latin_cap_height" if latin else "char_height"
            if dv <= 0:
                skipped.append({"part_id": pid, "part": o.part, "reason": "zero-height text box"})
                continue
            px = dv * ppu_v if crop_px is None else min(dv * ppu_v, crop_px[1])
            out.append(Measurement(pid, o.part, dim, "h", dv, math.sqrt(2) * box_sigma / px,
                                   conf, "box_height", {"px": round(px, 2), "script": "latin" if latin else "ja",
                                                         "script_source": script_source,
                                                         "box_sigma_px": box_sigma}, uv))
        elif o.part == "arrow":
            if image is None:
                skipped.append({"part_id": pid, "part": o.part,
                                "reason": "no_image: the shaft width must be measured in the photo"})
                continue
            try:
                axis, val, sig, det = measure_stroke(image, plane, uv, config.stroke_sigma_px)
            except StrokeError as e:
                skipped.append({"part_id": pid, "part": o.part, "reason": f"stroke: {e}"})
                continue
            out.append(Measurement(pid, o.part, "shaft_width", axis, val, sig, conf, "stroke", det))
    return out, skipped


def board_colour(image: np.ndarray | None, plane: BoardPlane, bgr: bool = True) -> dict[str, Any] | None:
    """Road class suggested by the board's ground colour (blue → general, green → expressway).

    The board is resampled at low resolution; pixels that are not white (min channel well
    below max channel) give the median ground colour, whose hue decides (threshold 185°,
    between guide green ≈ 155° and guide blue ≈ 215°).

    Returns:
        ``{"road_class", "hue_deg", "confidence", "rgb"}`` or None without an image / when the
        ground is not saturated enough to tell.
    """
    if image is None or image.ndim != 3:
        return None
    crop, _ = warp_board_region(image, plane, (0.04, 0.04, 0.96, 0.96), 48.0)
    px = crop.reshape(-1, 3).astype(float)
    if bgr:
        px = px[:, ::-1]
    mx, mn = px.max(axis=1), px.min(axis=1)
    ground = px[(mx - mn) > 0.35 * np.maximum(mx, 1)]
    if len(ground) < 20:
        return None
    r, g, b = np.median(ground, axis=0)
    mxc, mnc = max(r, g, b), min(r, g, b)
    if mxc - mnc < 15:
        return None
    if mxc == r:
        hue = (60 * ((g - b) / (mxc - mnc))) % 360
    elif mxc == g:
        hue = 60 * ((b - r) / (mxc - mnc)) + 120
    else:
        hue = 60 * ((r - g) / (mxc - mnc)) + 240
    if not (100 <= hue <= 270):
        return {"road_class": None, "hue_deg": round(float(hue), 1), "confidence": 0.0,
                "rgb": [round(float(c)) for c in (r, g, b)]}
    road = "expressway" if hue < 185 else "general"
    conf = float(min(1.0, abs(hue - 185) / 20.0))
    return {"road_class": road, "hue_deg": round(float(hue), 1), "confidence": round(conf, 3),
            "rgb": [round(float(c)) for c in (r, g, b)]}


__all__ = ["Measurement", "StrokeError", "measure_references", "measure_stroke", "board_colour", "part_uv",
           "box_extent", "px_per_unit", "REFERENCE_KINDS", "BOARD_PARTS"]
