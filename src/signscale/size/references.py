"""Reference parts measured in the fronto-parallel board frame (paper §3.1).

A *measurement* is one standard dimension of one reference part expressed as a fraction of the
board: ``axis='w'`` → a horizontal length as a fraction of the board width (Δu), ``axis='h'``
→ a vertical length as a fraction of the board height (Δv). With the catalog value L (mm) of
the dimension, a 'w' measurement implies W = L / Δu and an 'h' one H = L / Δv.

Reference parts and what is measured. A *detected* part's box (from a board-stage detector)
is only a region of interest: the dimension is measured from the pixels of the metric board
frame (:func:`ink_crop`: the region resampled ~4× finer than the photo, white legend on the
blue/green ground from the min RGB channel, sub-pixel level crossings), and the box itself is
the fallback, with the reason, when the pixels cannot be measured. An *annotated* box is the
part's outline by definition (synthetic truth, careful annotation) and is used as it is.

* ``route_shield`` — outer width (w) and height (h); catalog ``width`` / ``height``.
  Detected: the white rim's extent along the rows and the columns (:func:`measure_shield`),
  the box widened by ``shield_roi_margin``. Annotated (or pixels failed): the box.
* ``text_line`` — the nominal character height: catalog ``char_height``, or
  ``latin_cap_height`` for a romaji line (``attributes['script'] == 'latin'``, or by its height
  relative to the sign's other lines). Detected: the line's ink height (:func:`measure_text_line`:
  Japanese lines from the top of the highest glyph to the bottom of the lowest, romaji from the
  capital/ascender top to the baseline) divided by the typeface's ink fraction
  (:class:`~signscale.size.config.InkModel`, fitted on rendered lines by
  ``bench/bench_ink_fraction.py``). Annotated (or pixels failed): the box height.
* ``arrow`` — the **shaft (stroke) width**, measured in the photo: the arrow box is resampled
  into the metric board frame, the white stroke is segmented (min RGB channel, white on
  blue/green), and the width is the mode of the horizontal and vertical run lengths with
  sub-pixel edges (0.5-level crossings). Runs touching the crop border are ignored. Without an
  image the arrow is not a usable reference (its box is not its stroke).

Each measurement carries ``sigma``: the 1-σ log-error from pixel noise (box edges, the
stroke's edge noise and run scatter, or the fitted scatter of ink measurements at their size in
the photo), and ``sigma_shared``: the part of it common to all of a sign's measurements of that
kind (the photo's blur for text ink), which the fusion adds once per catalog row.

:func:`board_quad_check` tells whether a detected board quad's edges lie on the board's colour
edges (the engine refuses to size a board whose quad is off them).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import jit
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
    sigma_shared: float = 0.0  # 1-σ of log(value) common to all of the sign's measurements of this kind


class PixelMeasurementError(ValueError):
    """A reference could not be measured from the pixels (the box-based value is used instead)."""


class StrokeError(PixelMeasurementError):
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
    return _norm(j[:, 0]), _norm(j[:, 1])


def _norm(x: np.ndarray) -> float:
    """``float(np.linalg.norm(x))`` of a real float vector, by numpy's own steps (√ of the
    dot product of the raveled vector), without its wrapper's checks."""
    v = x.ravel(order="K")
    return math.sqrt(v.dot(v))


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


def blurred_box_widths(integral: np.ndarray, var: np.ndarray, peak: np.ndarray) -> np.ndarray:
    """Widths (px) of box profiles blurred by unknown Gaussians, from their moments (vectorised).

    For one background-subtracted profile across a stroke with integral I, variance V and
    peak P, a box of width w and contrast A blurred by σ has I = A·w, V = w²/12 + σ²,
    P = A·erf(w / (2√2 σ)); w is solved by bisection (40 halvings, all profiles at once). This
    needs neither the white level nor the blur, so thin strokes (a few photo px) are unbiased
    where a 0.5-threshold width is not. A profile sharper than the model (flat top) or more
    peaked than a Gaussian (noise) gets the contrast-free I / P. NaN where a profile has no
    mass or no spread.
    """
    from scipy.special import erf

    i, v, pk = (np.asarray(t, dtype=float) for t in (integral, var, peak))
    out = np.full(i.shape, np.nan)
    # a spread under 1e-9 px² is a one-pixel window (exactly 0, up to the prefix sums' rounding)
    wmax = np.sqrt(12.0 * np.where(v > 1e-9, v, 0.0))
    ok = (i > 0) & (wmax > 0) & (pk > 0)
    if not ok.any():
        return out
    i, v, pk, wmax = i[ok], v[ok], pk[ok], wmax[ok]

    def model_peak(w: np.ndarray, i: np.ndarray, v: np.ndarray) -> np.ndarray:
        sig2 = v - w * w / 12.0
        sharp = sig2 <= 1e-12
        iw = i / w
        if not sharp.any():  # the usual case: the same values without the selections
            return iw * erf(w / (2.0 * np.sqrt(2.0 * sig2)))
        z = w / (2.0 * np.sqrt(2.0 * np.where(sharp, 1.0, sig2)))
        return np.where(sharp, iw, iw * erf(z))

    def usual_peak(w: np.ndarray, i: np.ndarray, v: np.ndarray) -> np.ndarray:
        """model_peak where no profile is sharp (the same operations)."""
        return i / w * erf(w / (2.0 * np.sqrt(2.0 * (v - w * w / 12.0))))

    lo, hi = 1e-3 * wmax, wmax * (1 - 1e-9)
    flat = (model_peak(hi, i, v) - pk >= 0) | (model_peak(lo, i, v) - pk <= 0)
    res = i / pk
    # the bisection of the other profiles (each on its own: the same halvings as all at once)
    b = ~flat
    if b.any():
        ib, vb, pkb, lo, hi = i[b], v[b], pk[b], lo[b], hi[b]
        # every mid stays <= the first hi, and v - w·w / 12 cannot grow with w (each rounding is
        # monotonic), so when no profile is sharp at hi none is at any mid: model_peak's usual
        # case then, without its test each halving
        peak_at = model_peak if np.any(vb - hi * hi / 12.0 <= 1e-12) else usual_peak
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            up = peak_at(mid, ib, vb) > pkb  # f(mid) - P > 0 (exact: x - y > 0 iff x > y)
            np.copyto(lo, mid, where=up)
            np.copyto(hi, mid, where=~up)
        res[b] = 0.5 * (lo + hi)
    out[ok] = res
    return out


#: Most profiles (rows, and columns) of the upsampled arrow crop measured for the stroke width.
MAX_PROFILES = 48


def run_moments(profiles: np.ndarray, ext: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(integral, variance, peak) of the white runs of every row of ``profiles`` (all rows at
    once), for :func:`blurred_box_widths`.

    A run is where a row is above 0.5 (sub-pixel ends as in :func:`_crossings`); runs touching
    the row's ends are dropped. Its moments are those of the row over the run widened by ``ext``
    px on each side, clipped halfway to the neighbouring runs; a widened run that reaches the
    row's ends is dropped. Runs in row order, then in order along the row.
    """
    p = np.clip(np.asarray(profiles, dtype=float), 0.0, None)
    n_rows, n = p.shape
    above = np.zeros((n_rows, n + 2), dtype=np.int8)
    above[:, 1:-1] = p > 0.5
    d = np.diff(above, axis=1)  # +1 at a run's first pixel, −1 one past its last
    r, s = np.nonzero(d == 1)
    _, e = np.nonzero(d == -1)  # row-major: the k-th end closes the k-th start
    none = (np.zeros(0),) * 3
    if len(r) == 0:
        return none
    sm1, ec = np.maximum(s - 1, 0), np.minimum(e, n - 1)
    a, b = p[r, sm1], p[r, s]
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = np.where(s > 0, s - 0.5 + (0.5 - a) / (b - a), 0.0)
        a, b = p[r, e - 1], p[r, ec]
        xe = np.where(e < n, e - 0.5 + (a - 0.5) / (a - b), float(n))
    lo = np.floor(xs).astype(int) - ext
    hi = np.ceil(xe).astype(int) + ext
    same_prev = np.zeros(len(r), bool)
    same_prev[1:] = r[1:] == r[:-1]
    same_next = np.zeros(len(r), bool)
    same_next[:-1] = same_prev[1:]
    mid_prev = np.ceil((np.concatenate([xe[-1:], xe[:-1]]) + xs) / 2).astype(int)  # np.roll(xe, 1)
    mid_next = np.floor((xe + np.concatenate([xs[1:], xs[:1]])) / 2).astype(int)  # np.roll(xs, -1)
    lo = np.where(same_prev, np.maximum(lo, mid_prev), lo)
    hi = np.where(same_next, np.minimum(hi, mid_next), hi)
    keep = (s > 0) & (e < n) & (lo > 0) & (hi < n) & (hi > lo)
    r, lo, hi = r[keep], lo[keep], hi[keep]
    if len(r) == 0:
        return none
    # moments of every run's window from row prefix sums (pixel centres at i + ½)
    x = np.arange(n) + 0.5
    px = p * x
    c0, c1, c2 = np.zeros((3, n_rows, n + 1))  # each a 0 column, then the running sums
    np.cumsum(p, axis=1, out=c0[:, 1:])
    np.cumsum(px, axis=1, out=c1[:, 1:])
    np.cumsum(px * x, axis=1, out=c2[:, 1:])
    integral = c0[r, hi] - c0[r, lo]
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = (c1[r, hi] - c1[r, lo]) / integral
        var = (c2[r, hi] - c2[r, lo]) / integral - mean * mean
    flat_idx = np.empty(2 * len(r), dtype=np.intp)
    flat_idx[0::2], flat_idx[1::2] = r * n + lo, r * n + hi
    return integral, var, np.maximum.reduceat(p.ravel(), flat_idx)[0::2]


def stroke_run_widths(rows: np.ndarray, cols: np.ndarray, ext: int, compiled: bool | None = None
                      ) -> tuple[np.ndarray, int]:
    """The blurred-box widths of the white runs of the ``rows`` profiles, then of the ``cols``
    profiles (:func:`run_moments` with ``ext``, then :func:`blurred_box_widths`), and how many
    of them are the rows'. As compiled loops (:mod:`signscale.size.reference_kernels`) when
    :data:`signscale.jit.ENABLED` (``compiled`` overrides), else as arrays."""
    kernels = jit.kernels("signscale.size.reference_kernels", compiled)
    if kernels is not None:
        mom_h = kernels.run_moments(np.asarray(rows, dtype=np.float64), ext)
        mom_v = kernels.run_moments(np.asarray(cols, dtype=np.float64), ext)
        widths = kernels.box_widths(*(np.concatenate([a, b]) for a, b in zip(mom_h, mom_v)))
    else:
        mom_h, mom_v = run_moments(rows, ext), run_moments(cols, ext)
        widths = blurred_box_widths(*(np.concatenate([a, b]) for a, b in zip(mom_h, mom_v)))
    return widths, len(mom_h[0])


@dataclass
class InkCrop:
    """A board region resampled into the metric board frame, as normalised white ink.

    ``p`` is 0 on the board ground and 1 on its white legend (min RGB channel, white on
    blue/green, scaled between the 15th and 99.5th percentile of the crop); crop pixel (i, j)
    covers board (u, v) = (u0 + (j + ½) / (A·ppu), v0 + (i + ½) / ppu) of ``region``.
    """

    p: np.ndarray
    ppu: float  # crop px per board-height unit
    up: float  # crop px per photo px
    ppu_u: float  # photo px per unit u at the region centre
    ppu_v: float  # photo px per unit v at the region centre
    region: tuple[float, float, float, float]
    contrast: float  # white − ground, grey levels


def _bounds(uv: np.ndarray, error: type[PixelMeasurementError]) -> tuple[float, float, float, float]:
    """(u0, v0, u1, v1) of a board-frame quad; ``error`` when it is empty."""
    u0, v0 = float(uv[:, 0].min()), float(uv[:, 1].min())
    u1, v1 = float(uv[:, 0].max()), float(uv[:, 1].max())
    if u1 - u0 <= 0 or v1 - v0 <= 0:
        raise error("empty box")
    return u0, v0, u1, v1


def percentiles_u8(a: np.ndarray, q) -> np.ndarray:
    """``np.percentile(a, q)`` (linear method) of a non-empty uint8 array, from its histogram.

    The order statistics come from the cumulative counts instead of a partition of the whole
    array; the virtual indices, their bounds and the interpolation are numpy's own steps
    (``numpy.lib._function_base_impl._quantile``), in the same float64 arithmetic, so the
    result is the same to the bit.
    """
    import cv2

    n = a.size
    if n < 2 ** 24:  # OpenCV's histogram (float32 counts: exact below 2^24), several times faster
        counts = cv2.calcHist([np.ascontiguousarray(a.reshape(-1, a.shape[-1]) if a.ndim else a.reshape(1, 1))],
                              [0], None, [256], [0, 256]).ravel().astype(np.int64)
    else:
        counts = np.bincount(a.ravel(), minlength=256)
    cum = np.cumsum(counts).tolist()
    # q / 100 and (n - 1)·q as numpy forms them, in plain floats (the same float64 operations)
    qs = [x / 100 for x in np.asarray(q, dtype=float).ravel().tolist()]
    if not all(0 <= x <= 1 for x in qs):  # NaN fails too, as numpy's check
        raise ValueError("Percentiles must be in the range [0, 100]")
    if n == 0:
        raise IndexError("index 0 is out of bounds for axis 0 with size 0")
    out = []
    for virtual in [(n - 1) * x for x in qs]:  # numpy's previous / next index and gamma of each
        prev = math.floor(virtual)
        nxt = prev + 1
        if virtual >= n - 1:
            prev = nxt = -1
        gamma = virtual - prev
        # the sorted array's values at those indices: the first grey level whose count passes
        # them (np.searchsorted(cum, k, side="right"))
        lo, hi = (bisect.bisect_right(cum, n - 1 if k < 0 else k) for k in (prev, nxt))
        diff = float(hi - lo)
        out.append(hi - diff * (1 - gamma) if gamma >= 0.5 else lo + diff * gamma)
    return np.array(out, dtype=float).reshape(np.shape(q))


def quantile_f8(a: np.ndarray, q):
    """``np.quantile(a, q)`` (linear method) of a 1-D float64 array without NaN, by one sort.

    The order statistics of a sort are those of numpy's partition; the virtual indices, their
    bounds and the interpolation ``lo + (hi - lo)·γ`` (``hi - (hi - lo)·(1 - γ)`` for γ ≥ ½) are
    numpy's own steps (``numpy.lib._function_base_impl._quantile``, as in
    :func:`percentiles_u8`), so the result is the same to the bit, without numpy's generic
    overhead (tens of µs a call). Anything else (NaN, empty, another dtype or shape, q outside
    [0, 1]) goes to ``np.quantile``.
    """
    a = np.asarray(a)
    qs = np.asarray(q, dtype=float)
    if (a.dtype != np.float64 or a.ndim != 1 or not a.size or qs.ndim > 1
            or not np.all((qs >= 0) & (qs <= 1)) or np.isnan(a).any()):
        return np.quantile(a, q)
    s = np.sort(a)
    n = len(s)
    if qs.ndim == 0:
        virtual = (n - 1) * float(qs)
        prev = math.floor(virtual)
        nxt = prev + 1
        if virtual >= n - 1:
            prev = nxt = -1
        gamma = virtual - prev
        lo, hi = float(s[prev]), float(s[nxt])
        diff = hi - lo
        return np.float64(hi - diff * (1 - gamma) if gamma >= 0.5 else lo + diff * gamma)
    virtual = (n - 1) * qs
    prev = np.floor(virtual)
    nxt = prev + 1
    above = virtual >= n - 1
    prev[above] = -1
    nxt[above] = -1
    prev, nxt = prev.astype(np.intp), nxt.astype(np.intp)
    gamma = virtual - prev
    lo, hi = s[prev], s[nxt]
    diff = hi - lo
    out = lo + diff * gamma
    np.subtract(hi, diff * (1 - gamma), out=out, where=gamma >= 0.5)
    return out


def median_f8(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a non-empty 1-D float64 array without NaN: the middle value,
    or the mean ``(a + b) / 2`` of the two middle values of a sort (numpy's ``mean`` of the
    partition's middle elements); anything else goes to ``np.median``."""
    a = np.asarray(a)
    if a.dtype != np.float64 or a.ndim != 1 or not a.size or np.isnan(a).any():
        return float(np.median(a))
    s = np.sort(a)
    k = len(s) // 2
    return float(s[k]) if len(s) % 2 else (float(s[k - 1]) + float(s[k])) / 2.0


def _percentiles(a: np.ndarray, q) -> np.ndarray:
    """``np.percentile(a, q)``; by :func:`percentiles_u8` for a non-empty uint8 array."""
    return percentiles_u8(a, q) if a.dtype == np.uint8 and a.size else np.percentile(a, q)


def ink_crop(image: np.ndarray, plane: BoardPlane, box: tuple[float, float, float, float], margin: float = 0.0,
             max_px: float = 700.0, error: type[PixelMeasurementError] | None = None,
             core: tuple[float, float, float, float] | None = None) -> InkCrop:
    """Resample ``box`` (u0, v0, u1, v1; clipped to the board) ~4× finer than the photo.

    ``core`` (a sub-box, board coordinates) sets the ground and white levels instead of the
    whole crop, so that a brighter neighbour at the crop's edge does not set the white.

    Raises:
        PixelMeasurementError (or ``error``): empty box, box off the board, under 4 photo px,
            or no white legend (contrast < 30 grey levels).
    """
    import cv2

    err = error or PixelMeasurementError
    u0, v0, u1, v1 = (float(t) for t in box)
    if u1 - u0 <= 0 or v1 - v0 <= 0:
        raise err("empty box")
    u0, v0, u1, v1 = max(u0, 0.0), max(v0, 0.0), min(u1, 1.0), min(v1, 1.0)
    if u1 - u0 <= 0 or v1 - v0 <= 0:
        raise err("box lies outside the board")
    ppu_u, ppu_v = px_per_unit(plane, ((u0 + u1) / 2, (v0 + v1) / 2))
    # photo px per board-height unit (isotropic metric frame), then upsample ~4x, cap the size
    photo_ppu = max(ppu_v, ppu_u / plane.aspect)
    box_photo_px = max((u1 - u0) * ppu_u, (v1 - v0) * ppu_v)
    if box_photo_px < 4:
        raise err(f"box only {box_photo_px:.1f} px in the photo")
    up = float(np.clip(4.0, 1.0, max_px / max(1.0, box_photo_px)))
    crop, region = warp_board_region(image, plane, (u0, v0, u1, v1), photo_ppu * up, margin=margin)
    g = min_channel(crop) if crop.ndim == 3 else crop
    u8 = g.dtype == np.uint8  # else: in float
    if not u8:
        g = g.astype(float)
    ref = g
    if core is not None:
        a, ppu = plane.aspect, photo_ppu * up
        j0 = int(np.clip(math.floor((core[0] - region[0]) * a * ppu), 0, g.shape[1] - 1))
        j1 = int(np.clip(math.ceil((core[2] - region[0]) * a * ppu), j0 + 1, g.shape[1]))
        i0 = int(np.clip(math.floor((core[1] - region[1]) * ppu), 0, g.shape[0] - 1))
        i1 = int(np.clip(math.ceil((core[3] - region[1]) * ppu), i0 + 1, g.shape[0]))
        ref = g[i0:i1, j0:j1]
    bg, fg = _percentiles(ref, (15, 99.5))  # uint8 grey levels: from their histogram, the same values
    if fg - bg < 30:
        raise err(f"no white legend (contrast {fg - bg:.0f} grey levels)")
    if u8:  # the same arithmetic on the 256 grey levels, then looked up
        p = cv2.LUT(g, np.clip((np.arange(256.0) - bg) / (fg - bg), 0.0, 1.0))
    else:
        p = np.clip((g - bg) / (fg - bg), 0.0, 1.0)
    return InkCrop(p, photo_ppu * up, up, ppu_u, ppu_v, region, float(fg - bg))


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
    ic = ink_crop(image, plane, _bounds(uv, StrokeError), margin=0.04, error=StrokeError)
    p, up, ppu, ppu_u, ppu_v = ic.p, ic.up, ic.ppu, ic.ppu_u, ic.ppu_v
    ext = int(math.ceil(2.0 * up))  # ≈ 2 photo px of blur on each side
    # the crop is upsampled ~4x, so neighbouring profiles are nearly identical: at most
    # MAX_PROFILES evenly spaced rows and columns carry the same information at a fraction of the cost
    rows = p[np.unique(np.linspace(0, p.shape[0] - 1, min(MAX_PROFILES, p.shape[0])).astype(int))]
    cols = p.T[np.unique(np.linspace(0, p.shape[1] - 1, min(MAX_PROFILES, p.shape[1])).astype(int))]
    widths, n_h = stroke_run_widths(rows, cols, ext)
    is_h = np.arange(len(widths)) < n_h
    min_run = max(2.0, 0.8 * up)
    keep = widths >= min_run  # NaN (no width) compares False: dropped with the short runs
    widths, is_h = widths[keep], is_h[keep]
    if len(widths) < 5:
        raise StrokeError("too few stroke runs")
    # mode: the width supported by the most runs within ±6 %
    cand = quantile_f8(widths, np.linspace(0.02, 0.98, 49))
    counts = np.count_nonzero(np.abs(widths[None, :] - cand[:, None]) <= 0.06 * cand[:, None], axis=1)
    c0 = cand[int(np.argmax(counts))]
    sel = np.abs(widths - c0) <= 0.08 * c0
    if sel.sum() < 4:
        raise StrokeError("no dominant stroke width")
    n_h, n_v = int(np.sum(sel & is_h)), int(np.sum(sel & ~is_h))
    horizontal = n_h >= n_v
    use = sel & (is_h if horizontal else ~is_h)
    w_px = median_f8(widths[use])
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


#: Ink level (of the white) at which a text line's union profile is cut: below ½ so that thin
#: strokes blurred below half contrast at the line's top or bottom still count.
TEXT_INK_LEVEL = 0.3


class TextLineError(PixelMeasurementError):
    """A text line's ink could not be measured (no ink band, band cut by the region, too small)."""


def _bands(profile: np.ndarray, gap: float) -> list[tuple[float, float, bool]]:
    """0.5-level runs of ``profile`` (see :func:`_crossings`) with gaps under ``gap`` px merged."""
    out: list[tuple[float, float, bool]] = []
    for xs, xe, touches in _crossings(profile):
        if out and xs - out[-1][1] < gap:
            out[-1] = (out[-1][0], xe, out[-1][2] or touches)
        else:
            out.append((xs, xe, touches))
    return out


def _last_fall(profile: np.ndarray, level: float, lo: int, hi: int) -> float | None:
    """Sub-pixel position (px, pixel centres at i + ½) of the last fall of ``profile`` through
    ``level`` within rows [lo, hi)."""
    idx = np.nonzero((profile[lo:hi - 1] >= level) & (profile[lo + 1:hi] < level))[0]
    if len(idx) == 0:
        return None
    i = lo + int(idx[-1])
    a, b = float(profile[i]), float(profile[i + 1])
    return i + 0.5 + (a - level) / (a - b)


def _edge(profile: np.ndarray, x: float, direction: int, level: float, limit: int) -> float:
    """Move a run edge at ``x`` (px) outward (``direction`` −1: up/left, +1: down/right) to
    where ``profile`` falls below ``level`` (sub-pixel), stopping at pixel ``limit``."""
    i = int(math.floor(x - 0.5)) if direction > 0 else int(math.ceil(x - 0.5))  # last pixel inside
    i = min(max(i, 0), len(profile) - 1)
    while 0 <= i + direction < len(profile) and (i + direction - limit) * direction <= 0 \
            and profile[i + direction] >= level:
        i += direction
    nxt = i + direction
    if not (0 <= nxt < len(profile)) or (nxt - limit) * direction > 0:
        return float(i + 0.5 + 0.5 * direction)
    a, b = float(profile[i]), float(profile[nxt])
    if a <= level or a == b:
        return float(i + 0.5 + 0.5 * direction)
    return float(i + 0.5 + direction * (a - level) / (a - b))


def ink_band(p: np.ndarray, b0: float, b1: float, up: float, error: type[PixelMeasurementError],
             what: str, edge_level: float = TEXT_INK_LEVEL) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The ink band of a part along the rows of the ink map ``p`` (see :func:`measure_text_line`).

    ``b0``–``b1`` is the part's detected box in rows. Two row profiles are taken: the union
    r(y) = max over the columns (after a 1-photo-px box filter against noise), scaled by its
    peak inside the box (a brighter neighbour must not set the level of thin, blurred strokes),
    and the coverage c(y) = mean over the columns. The band is the run of r > ½ (sub-pixel
    0.5-level crossings; gaps under 1 photo px or 8 % of the box merged) that overlaps the box
    most; when it runs into the region's first or last row, the columns whose ink reaches that
    row (a neighbouring part: an arrow head, a divider, descenders, the next line) are left out
    and the band is found again. Its edges are then moved out to where r falls to
    ``edge_level`` (default :data:`TEXT_INK_LEVEL`: thin strokes, blurred, may peak below ½),
    but not beyond the deepest point of the gap to a neighbouring band.

    Returns:
        (first, last, r, c): the band's edges in rows (sub-pixel) and the two profiles.

    Raises:
        ``error``: no ink, the band cut by the region, or covering under half of the box.
    """
    import cv2

    e = max(1, int(round(up)))
    cols = np.ones(p.shape[1], bool)
    for attempt in range(2):
        q = p[:, cols]
        qs = cv2.blur(q, (e, 1), borderType=cv2.BORDER_REPLICATE) if e > 1 else q
        r, c = qs.max(axis=1), q.mean(axis=1)
        peak = float(r[int(max(b0, 0)):int(math.ceil(min(b1, len(r))))].max(initial=0.0))
        if peak < 0.3:
            raise error(f"no ink in the {what} box (peak {peak:.2f} of the region's white)")
        r = np.minimum(r / peak, 1.0)
        bands = _bands(r, gap=max(1.0 * up, 0.08 * (b1 - b0)))
        if not bands:
            raise error(f"no ink in the {what} region")
        overlap = [max(0.0, min(xe, b1) - max(xs, b0)) for xs, xe, _ in bands]
        j = int(np.argmax(overlap))
        first, last, touches = bands[j]
        if not touches:
            break
        if attempt == 1:
            raise error("the ink band reaches the edge of the region (parts merged or the box far off)")
        hit = np.zeros(p.shape[1], bool)
        if first <= 0.0:
            hit |= p[:e].max(axis=0) >= 0.5
        if last >= len(r):
            hit |= p[-e:].max(axis=0) >= 0.5
        cols = ~hit
        if cols.mean() < 0.5:
            raise error(f"ink runs out of the region in {hit.mean():.0%} of the columns "
                        "(parts merged, a neighbouring part, or the box far off)")
    if overlap[j] < 0.5 * (b1 - b0):
        raise error(f"the ink band covers only {overlap[j] / (b1 - b0):.0%} of the box")
    n = len(r)
    lim_first = int(np.argmin(r[int(bands[j - 1][1]):int(first) + 1])) + int(bands[j - 1][1]) if j > 0 else 0
    lim_last = (int(np.argmin(r[int(last):int(bands[j + 1][0]) + 1])) + int(last) if j + 1 < len(bands)
                else n - 1)
    return _edge(r, first, -1, edge_level, lim_first), _edge(r, last, +1, edge_level, lim_last), r, c


def measure_text_line(image: np.ndarray, plane: BoardPlane, uv: np.ndarray, latin: bool,
                      config: SizingConfig) -> tuple[float, float, dict[str, Any]]:
    """Character height of one text line measured from its ink, the box only giving the region.

    The box is widened by ``config.text_roi_margin`` of its height above and below (its width
    shrunk by 3 % a side, so neighbouring parts stay out) and resampled into the metric board
    frame (:func:`ink_crop`); the line is the ink band of :func:`ink_band` along its rows.

    * Japanese line: its ink height (top of the highest glyph to bottom of the lowest) =
      ``config.kanji_ink.fraction`` × H.
    * Latin (romaji) line: from the top of the band (capitals and ascenders) to the baseline,
      the last fall of the coverage profile c(y) through half its 90th percentile in the band
      (the x-height band sits on the baseline; descenders below it carry little ink) =
      ``config.latin_ink.fraction`` × the capital height H/2.

    The fractions are properties of the typeface and of this way of cutting the ink edge,
    measured on rendered lines (``bench/bench_ink_fraction.py``, :class:`~signscale.size.config.InkModel`);
    so is σ, split into the part independent from line to line and the part shared by the
    lines of one photo (``detail['sigma_shared']``, its blur). Lines whose ink is under
    ``config.text_min_ink_px`` tall, or more than ``config.text_max_box_ratio`` × their box
    (merged with a neighbour), are not measured.

    Returns:
        (Δv, sigma, detail): the nominal height (H, or H/2 for latin) as a fraction of the board
        height, its 1-σ log error, and diagnostics.

    Raises:
        TextLineError: see class doc.
    """
    u0, v0, u1, v1 = _bounds(uv, TextLineError)
    bw, bh = u1 - u0, v1 - v0
    m = config.text_roi_margin
    ic = ink_crop(image, plane, (u0 + 0.03 * bw, v0 - m * bh, u1 - 0.03 * bw, v1 + m * bh), error=TextLineError)
    p, up, ppu = ic.p, ic.up, ic.ppu
    b0, b1 = (v0 - ic.region[1]) * ppu, (v1 - ic.region[1]) * ppu  # the box in crop rows
    top, bottom, r, c = ink_band(p, b0, b1, up, TextLineError, "text")
    n = len(r)
    if latin:
        lo, hi = int(math.floor(top)), min(n, int(math.ceil(bottom)) + 1)
        level = 0.5 * float(quantile_f8(c[lo:hi], 0.9))
        base = _last_fall(c, level, lo, hi) if level > 0 else None
        if base is None or base <= top + 0.4 * (bottom - top):
            raise TextLineError("no baseline in the romaji line")
        ink = base - top
    else:
        ink = bottom - top
    model = config.latin_ink if latin else config.kanji_ink
    ink_photo = ink / ppu * ic.ppu_v  # crop px → board units → photo px
    if ink_photo < config.text_min_ink_px:
        raise TextLineError(f"ink only {ink_photo:.1f} px tall in the photo (< {config.text_min_ink_px:g} px: unresolved)")
    frac = model.fraction
    value = ink / ppu / frac
    total = model.sigma_at(ink_photo)
    shared = min(model.shared, total)
    if value > config.text_max_box_ratio * bh:
        raise TextLineError(f"ink {value / bh:.2f}× the box height (> {config.text_max_box_ratio:g}): "
                            "merged with a neighbouring line or part")
    detail = {"ink_photo_px": round(ink_photo, 2), "ink_fraction": round(frac, 4), "box_ratio": round(value / bh, 3),
              "upsample": round(up, 2), "sigma_shared": round(shared, 4)}
    sigma = math.sqrt(total ** 2 - shared ** 2)
    return float(value), float(sigma), detail


#: Ink level of a shield's outline edges (flat rim edges, blurred: crossed at half contrast).
SHIELD_INK_LEVEL = 0.5


class ShieldError(PixelMeasurementError):
    """A route shield's outline could not be measured from its white rim."""


def measure_shield(image: np.ndarray, plane: BoardPlane, uv: np.ndarray,
                   config: SizingConfig) -> tuple[tuple[float, float], tuple[float, float], dict[str, Any]]:
    """Outer width and height of a route shield measured from its white rim, the box giving the region.

    A shield (national: inverted rounded triangle; prefectural: hexagon) is a white-rimmed
    outline whose outer bounding box is the catalog's width × height. The box is widened by
    ``config.shield_roi_margin`` of its size on each side and resampled into the metric board
    frame (:func:`ink_crop`); the outline's vertical extent is the ink band of
    :func:`ink_band` along the rows, its horizontal extent the band along the columns (the
    numbers and names inside the rim do not reach beyond it). Pointed and rounded ends (the
    hexagon's side corners, the triangle's bottom) lose a little to blur: the extents are
    divided by ``config.shield_ink.fraction`` (width) and ``config.shield_ink_h.fraction``
    (height), fitted on rendered shields by ``bench/bench_ink_fraction.py``, which also gives σ.

    Returns:
        ((Δu, Δv), (σ_u, σ_v), detail): the outline as fractions of the board width and height
        and their 1-σ log errors.

    Raises:
        ShieldError: see class doc.
    """
    u0, v0, u1, v1 = _bounds(uv, ShieldError)
    bw, bh = u1 - u0, v1 - v0
    m = config.shield_roi_margin
    ic = ink_crop(image, plane, (u0 - m * bw, v0 - m * bh, u1 + m * bw, v1 + m * bh), error=ShieldError)
    p, up, ppu = ic.p, ic.up, ic.ppu
    a = plane.aspect
    r0, r1 = (v0 - ic.region[1]) * ppu, (v1 - ic.region[1]) * ppu
    c0, c1 = (u0 - ic.region[0]) * a * ppu, (u1 - ic.region[0]) * a * ppu
    top, bottom, _, _ = ink_band(p, r0, r1, up, ShieldError, "shield", SHIELD_INK_LEVEL)
    left, right, _, _ = ink_band(p.T, c0, c1, up, ShieldError, "shield", SHIELD_INK_LEVEL)
    h_photo = (bottom - top) / ppu * ic.ppu_v
    w_photo = (right - left) / (a * ppu) * ic.ppu_u
    if min(h_photo, w_photo) < config.shield_min_px:
        raise ShieldError(f"shield only {min(h_photo, w_photo):.1f} px in the photo (< {config.shield_min_px:g} px)")
    du = (right - left) / (a * ppu) / config.shield_ink.fraction
    dv = (bottom - top) / ppu / config.shield_ink_h.fraction
    for name, val, box in (("width", du, bw), ("height", dv, bh)):
        ratio = val / box
        if not (1.0 / config.shield_max_box_ratio <= ratio <= config.shield_max_box_ratio):
            raise ShieldError(f"outline {name} {ratio:.2f}× the box's: merged with a neighbouring part or not a shield")
    su, sv = config.shield_ink.sigma_at(w_photo), config.shield_ink_h.sigma_at(h_photo)
    detail = {"outline_photo_px": [round(w_photo, 2), round(h_photo, 2)],
              "box_ratio": [round(du / bw, 3), round(dv / bh, 3)], "upsample": round(up, 2)}
    return (float(du), float(dv)), (float(su), float(sv)), detail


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
        conf = float(o.confidence)
        box_sigma = config.annotated_sigma_px if o.source == "annotated" else config.box_sigma_px
        crop_px = _crop_box_px(o)
        if o.part == "route_shield":
            pixel_error = None
            if image is not None and o.source != "annotated":  # a detected box is only a region of interest
                try:
                    (mu, mv), (su, sv), det = measure_shield(image, plane, uv, config)
                except PixelMeasurementError as e:
                    pixel_error = str(e)
                else:
                    out.append(Measurement(pid, o.part, "width", "w", mu, su, conf, "outline", det))
                    out.append(Measurement(pid, o.part, "height", "h", mv, sv, conf, "outline", det))
                    continue
            ppu_u, ppu_v = px_per_unit(plane, centre)  # the box's size in the photo
            for dim, axis, ext, ppx in (("width", "w", du, ppu_u), ("height", "h", dv, ppu_v)):
                if ext <= 0:
                    continue
                px = ext * ppx if crop_px is None else min(ext * ppx, crop_px[0 if axis == "w" else 1])
                info = {"px": round(px, 2), "box_sigma_px": box_sigma}
                if pixel_error is not None:
                    info["outline_failed"] = pixel_error
                out.append(Measurement(pid, o.part, dim, axis, ext, math.sqrt(2) * box_sigma / px,
                                       conf, "box", info, uv))
        elif o.part == "text_line":
            script = str(o.attributes.get("script", "")).lower()
            latin = script == "latin" if script else i in latin_by_height
            script_source = "attribute" if script else "relative_height"
            dim = "latin_cap_height" if latin else "char_height"
            if dv <= 0:
                skipped.append({"part_id": pid, "part": o.part, "reason": "zero-height text box"})
                continue
            info = {"script": "latin" if latin else "ja", "script_source": script_source}
            pixel_error = None
            if image is not None and o.source != "annotated":  # a detected box is only a region of interest
                try:
                    val, sig, det = measure_text_line(image, plane, uv, latin, config)
                except PixelMeasurementError as e:
                    pixel_error = str(e)
                else:
                    out.append(Measurement(pid, o.part, dim, "h", val, sig, conf, "ink", {**det, **info},
                                           sigma_shared=det["sigma_shared"]))
                    continue
            ppu_v = px_per_unit(plane, centre)[1]
            px = dv * ppu_v if crop_px is None else min(dv * ppu_v, crop_px[1])
            info.update({"px": round(px, 2), "box_sigma_px": box_sigma})
            if pixel_error is not None:
                info["ink_failed"] = pixel_error
            out.append(Measurement(pid, o.part, dim, "h", dv, math.sqrt(2) * box_sigma / px,
                                   conf, "box_height", info, uv))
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


#: A 1 × 3 structuring element: the minimum of each element and its two row neighbours.
_ROW_TRIPLE = np.ones((1, 3), np.uint8)


def min_channel(img: np.ndarray) -> np.ndarray:
    """Per-pixel minimum over the last (colour) axis: the same as ``img.min(axis=-1)``, several
    times faster for 3 channels (numpy reduces a length-3 innermost axis element by element)."""
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.size and img.flags.c_contiguous:
        import cv2

        # a photo crop's rows as interleaved channels: OpenCV's erosion by a 1 × 3 element puts
        # the minimum of pixel k's three channels at element 3k + 1 (integers: exactly numpy's)
        return np.ascontiguousarray(cv2.erode(img.reshape(img.shape[0], -1), _ROW_TRIPLE)[:, 1::3])
    return np.minimum(np.minimum(img[..., 0], img[..., 1]), img[..., 2])


def max_channel(img: np.ndarray) -> np.ndarray:
    """Per-pixel maximum over the last (colour) axis (see :func:`min_channel`)."""
    return np.maximum(np.maximum(img[..., 0], img[..., 1]), img[..., 2])


def hue_saturation(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hue (degrees) and saturation ((max − min) / max) of N×3 RGB rows."""
    rgb = np.asarray(rgb, dtype=float).reshape(-1, 3)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    mx, mn = max_channel(rgb), min_channel(rgb)
    d = np.maximum(mx - mn, 1e-9)
    # max blue: 60 (r − g) / d + 240; max green: 60 (b − r) / d + 120; max red (first): 60 (g − b) / d mod 360,
    # each computed where it applies
    hue = 60 * (r - g) / d + 240
    k = mx == g
    hue[k] = 60 * (b[k] - r[k]) / d[k] + 120
    k = mx == r
    hue[k] = (60 * (g[k] - b[k]) / d[k]) % 360
    return hue, (mx - mn) / np.maximum(mx, 1e-9)


def hue_saturation_one(r: float, g: float, b: float) -> tuple[float, float]:
    """:func:`hue_saturation` of one colour, in plain floats (the same float64 operations,
    ``%`` with numpy's floored-remainder semantics; ``reference_kernels._hue_saturation`` is
    this code compiled)."""
    mx, mn = max(r, g, b), min(r, g, b)
    d = max(mx - mn, 1e-9)
    if mx == r:
        hue = (60 * (g - b) / d) % 360
    elif mx == g:
        hue = 60 * (b - r) / d + 120
    else:
        hue = 60 * (r - g) / d + 240
    return hue, (mx - mn) / max(mx, 1e-9)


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
    mx, mn = max_channel(px), min_channel(px)
    ground = px[(mx - mn) > 0.35 * np.maximum(mx, 1)]
    if len(ground) < 20:
        return None
    r, g, b = np.median(ground, axis=0)
    if max(r, g, b) - min(r, g, b) < 15:
        return None
    hue = hue_saturation_one(float(r), float(g), float(b))[0]
    if not (100 <= hue <= 270):
        return {"road_class": None, "hue_deg": round(float(hue), 1), "confidence": 0.0,
                "rgb": [round(float(c)) for c in (r, g, b)]}
    road = "expressway" if hue < 185 else "general"
    conf = float(min(1.0, abs(hue - 185) / 20.0))
    return {"road_class": road, "hue_deg": round(float(hue), 1), "confidence": round(conf, 3),
            "rgb": [round(float(c)) for c in (r, g, b)]}


#: Board-quad check strips, photo px from the edge: inside (from, to) and outside (from, to).
QUAD_STRIP_INSIDE_PX = (2.0, 6.0)
QUAD_STRIP_OUTSIDE_PX = (1.5, 5.0)


def board_quad_check(image: np.ndarray, plane: BoardPlane, colour: dict[str, Any] | None,
                     config: SizingConfig, bgr: bool = True) -> dict[str, Any]:
    """Whether a detected board quad's edges lie on the board's colour edges.

    For each edge, a strip just inside the quad (:data:`QUAD_STRIP_INSIDE_PX`) and one just
    outside (:data:`QUAD_STRIP_OUTSIDE_PX`), without the edge's end tenths, are resampled. A
    pixel is *ground* when its hue is within 30° of the board's ground hue
    (:func:`board_colour`) and its saturation at least half the ground's, *white* when it is
    unsaturated (< 0.3) and brighter than halfway from the ground to the board's white (98th
    percentile of the min channel inside the board). Hue and saturation rather than RGB
    distance: shading and dark scenes change brightness, not hue. An edge is **off** when
    under ``config.quad_min_inside`` of its inside strip is ground or white (the quad reaches
    beyond the board: background inside it) or over ``config.quad_max_outside`` of its outside
    strip is ground (the board goes on beyond the quad). An edge whose strips leave the photo
    (a board cut by the image border) is not checked.

    Returns:
        ``{"verdict": "consistent" | "off_edges" | "unchecked", "edges": {top|right|bottom|left:
        {"inside": fraction board-coloured, "outside": fraction ground, "off": bool}}, "reason"}``
        (``unchecked`` without a saturated ground colour).
    """
    if colour is None or image.ndim != 3:
        return {"verdict": "unchecked", "reason": "no saturated board ground colour", "edges": {}}
    ground_rgb = np.array(colour["rgb"], dtype=float)
    g_hue, g_sat = hue_saturation_one(*ground_rgb.tolist())
    inner, _ = warp_board_region(image, plane, (0.05, 0.05, 0.95, 0.95), 48.0)
    white = float(_percentiles(min_channel(inner), 98))
    g_min = float(ground_rgb.min())
    h_img, w_img = image.shape[:2]
    edges: dict[str, Any] = {}
    # the two strips of every edge: (edge, side, box, samples per board unit); edge: (fixed
    # coordinate, along-edge axis, inward direction)
    strips = []
    for name, axis, fixed, inward in (("top", "v", 0.0, 1), ("right", "u", 1.0, -1), ("bottom", "v", 1.0, -1),
                                      ("left", "u", 0.0, 1)):
        mid = (0.5, fixed) if axis == "v" else (fixed, 0.5)
        ppu_u, ppu_v = px_per_unit(plane, mid)
        per_px = 1.0 / (ppu_v if axis == "v" else ppu_u)  # board units per photo px across the edge
        ppu = 2.0 * max(ppu_v, ppu_u / plane.aspect)  # 2 samples per photo px
        for side, (a, b) in (("inside", QUAD_STRIP_INSIDE_PX), ("outside", QUAD_STRIP_OUTSIDE_PX)):
            sgn = inward if side == "inside" else -inward
            o0, o1 = sorted((fixed + sgn * a * per_px, fixed + sgn * b * per_px))
            box = (0.1, o0, 0.9, o1) if axis == "v" else (o0, 0.1, o1, 0.9)
            strips.append((name, side, box, ppu))
    corners = plane.uv_to_px(np.array([[(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
                                       for _, _, (u0, v0, u1, v1), _ in strips]).reshape(-1, 2)).reshape(-1, 4, 2)
    # a strip that leaves the photo: its edge cannot be checked
    inside = np.all(corners >= 0, axis=(1, 2)) & np.all(corners[..., 0] <= w_img, axis=1) \
        & np.all(corners[..., 1] <= h_img, axis=1)
    cut = {name for (name, _, _, _), ok in zip(strips, inside.tolist()) if not ok}
    # every strip's pixels classified at once (element by element: the same as strip by strip)
    checked = [st for st in strips if st[0] not in cut]
    crops = [warp_board_region(image, plane, box, ppu)[0].reshape(-1, 3) for _, _, box, ppu in checked]
    fr: dict[tuple[str, str], float] = {}
    kernels = jit.kernels("signscale.size.reference_kernels") if checked else None
    if kernels is not None:
        sizes = [len(x) for x in crops]
        hits = kernels.strip_hits(np.concatenate(crops), np.array(sizes, np.int64),
                                  np.array([side == "inside" for _, side, _, _ in checked]), bool(bgr),
                                  float(g_hue), float(g_sat), g_min, white)
        for (name, side, _, _), k, n in zip(checked, hits.tolist(), sizes):
            fr[name, side] = k / n
    elif checked:
        rgbs = [px[:, ::-1] if bgr else px for px in (c.astype(float) for c in crops)]
        rgb = np.concatenate(rgbs)
        mx, mn = max_channel(rgb), min_channel(rgb)
        sat = (mx - mn) / np.maximum(mx, 1e-9)  # hue_saturation's saturation
        # only pixels saturated enough can be ground: the hue (pixel by pixel, the same values)
        # of those alone
        cand = sat > 0.5 * g_sat
        is_ground = np.zeros(len(rgb), dtype=bool)
        if cand.any():
            is_ground[cand] = np.abs((hue_saturation(rgb[cand])[0] - g_hue + 180) % 360 - 180) < 30
        is_white = (sat < 0.3) & (mn > g_min + 0.5 * (white - g_min))
        sizes = [len(x) for x in rgbs]
        in_strip = np.repeat([side == "inside" for _, side, _, _ in checked], sizes)
        # each strip's fraction: its count / its size, as np.mean of its booleans
        hits = np.add.reduceat((is_ground | (is_white & in_strip)).astype(np.int64), np.cumsum([0] + sizes[:-1]))
        for (name, side, _, _), k, n in zip(checked, hits.tolist(), sizes):
            fr[name, side] = k / n
    for name in ("top", "right", "bottom", "left"):
        if name in cut:
            edges[name] = {"inside": None, "outside": None, "off": False, "unchecked": "strip outside the photo"}
            continue
        f_in, f_out = fr[name, "inside"], fr[name, "outside"]
        off = f_in < config.quad_min_inside or f_out > config.quad_max_outside
        edges[name] = {"inside": round(f_in, 3), "outside": round(f_out, 3), "off": bool(off)}
    bad = [k for k, e in edges.items() if e["off"]]
    if not bad:
        return {"verdict": "consistent", "reason": "every edge on a board colour edge", "edges": edges}
    why = "; ".join(f"{k}: {100 * edges[k]['inside']:.0f} % board colour inside, {100 * edges[k]['outside']:.0f} % "
                    f"ground outside" for k in bad)
    return {"verdict": "off_edges", "reason": f"board quad not on the board's edges ({why})", "edges": edges}


__all__ = ["Measurement", "PixelMeasurementError", "StrokeError", "TextLineError", "ShieldError", "measure_references",
           "measure_stroke", "measure_text_line", "measure_shield", "board_colour", "board_quad_check", "part_uv",
           "box_extent", "px_per_unit", "REFERENCE_KINDS", "BOARD_PARTS"]
