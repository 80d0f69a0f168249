"""Compiled loops of the reference measurements (:mod:`signscale.size.references`).

* :func:`run_moments` — the white runs of every profile and the moments of their windows:
  what :func:`signscale.size.references.run_moments` computes, the same floats (prefix sums in
  NumPy's order);
* :func:`box_widths` — the blurred-box widths of :func:`signscale.size.references.blurred_box_widths`
  from those moments (the same 40 halvings on each profile, with the C library's ``erf``);
* :func:`strip_hits` — the board-quad check's pixel classification, strip by strip
  (``references.hue_saturation_one``'s hue and saturation), the same counts.

Used when :data:`signscale.jit.ENABLED`; the NumPy forms stay the reference.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel


@kernel
def run_moments(profiles, ext):
    """``(integral, variance, peak)`` of the white runs of every row of ``profiles``
    ``(rows, n)`` float64, as :func:`signscale.size.references.run_moments`."""
    n_rows, n = profiles.shape
    cap = n_rows * (n // 2 + 1)
    integral, var, peak = np.empty(cap), np.empty(cap), np.empty(cap)
    p = np.empty(n)
    c0, c1, c2 = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
    starts, ends = np.empty(n // 2 + 1, np.int64), np.empty(n // 2 + 1, np.int64)
    xs, xe = np.empty(n // 2 + 1), np.empty(n // 2 + 1)
    out = 0
    for r in range(n_rows):
        runs = 0
        inside = False
        for i in range(n):
            v = profiles[r, i]
            p[i] = 0.0 if v < 0.0 else v  # np.clip(v, 0, None): NaN stays NaN
            above = p[i] > 0.5
            if above and not inside:
                starts[runs] = i
                inside = True
            elif inside and not above:
                ends[runs] = i
                runs += 1
                inside = False
        if inside:
            ends[runs] = n
            runs += 1
        if runs == 0:
            continue
        for k in range(runs):
            s, e = starts[k], ends[k]
            if s > 0:
                a, b = p[s - 1], p[s]
                xs[k] = (s - 0.5) + (0.5 - a) / (b - a)
            else:
                xs[k] = 0.0
            if e < n:
                a, b = p[e - 1], p[e]
                xe[k] = (e - 0.5) + (a - 0.5) / (a - b)
            else:
                xe[k] = float(n)
        for i in range(n):  # the row's prefix sums (np.cumsum adds in order)
            x = i + 0.5
            px = p[i] * x
            c0[i + 1] = c0[i] + p[i]
            c1[i + 1] = c1[i] + px
            c2[i + 1] = c2[i] + px * x
        for k in range(runs):
            lo = int(math.floor(xs[k])) - ext
            hi = int(math.ceil(xe[k])) + ext
            if k > 0:
                lo = max(lo, int(math.ceil((xe[k - 1] + xs[k]) / 2)))
            if k + 1 < runs:
                hi = min(hi, int(math.floor((xe[k] + xs[k + 1]) / 2)))
            if not (starts[k] > 0 and ends[k] < n and lo > 0 and hi < n and hi > lo):
                continue
            m0 = c0[hi] - c0[lo]
            mean = (c1[hi] - c1[lo]) / m0
            integral[out] = m0
            var[out] = (c2[hi] - c2[lo]) / m0 - mean * mean
            top = p[lo]
            for i in range(lo + 1, hi):
                if p[i] > top or p[i] != p[i]:  # NaN wins, as in np.maximum
                    top = p[i]
                    if top != top:
                        break
            peak[out] = top
            out += 1
    return integral[:out], var[:out], peak[:out]


@kernel
def _model_peak(w, i, v):
    sig2 = v - w * w / 12.0
    if sig2 <= 1e-12:  # sharper than the model: a flat top
        return i / w
    return i / w * math.erf(w / (2.0 * math.sqrt(2.0 * sig2)))


@kernel
def box_widths(integral, var, peak):
    """:func:`signscale.size.references.blurred_box_widths` of the runs' moments: per run, the
    box width whose blurred peak matches (40 halvings), ``I / P`` for a run sharper or more
    peaked than the model, NaN without mass or spread."""
    m = integral.shape[0]
    out = np.full(m, np.nan)
    for k in range(m):
        i, v, pk = integral[k], var[k], peak[k]
        wmax = math.sqrt(12.0 * (v if v > 1e-9 else 0.0))
        if not (i > 0 and wmax > 0 and pk > 0):
            continue
        lo, hi = 1e-3 * wmax, wmax * (1 - 1e-9)
        if _model_peak(hi, i, v) - pk >= 0 or _model_peak(lo, i, v) - pk <= 0:
            out[k] = i / pk
            continue
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _model_peak(mid, i, v) > pk:
                lo = mid
            else:
                hi = mid
        out[k] = 0.5 * (lo + hi)
    return out


@kernel
def _hue_saturation(r, g, b):
    """``references.hue_saturation_one``, written out again here: a compiled loop's cache is
    keyed by its own file only (see :func:`signscale.jit.kernel`), so the code it calls must
    live in this file (the tests check the two agree)."""
    mx, mn = max(r, g, b), min(r, g, b)
    d = max(mx - mn, 1e-9)
    if mx == r:
        hue = (60 * (g - b) / d) % 360
    elif mx == g:
        hue = 60 * (b - r) / d + 120
    else:
        hue = 60 * (r - g) / d + 240
    return hue, (mx - mn) / max(mx, 1e-9)


@kernel
def strip_hits(pixels, sizes, inside, bgr, g_hue, g_sat, g_min, white):
    """Per strip of :func:`signscale.size.references.board_quad_check`, how many of its pixels
    count: ground colour (saturation over half the ground's and hue within 30° of it), or,
    in an ``inside`` strip, white (saturation under 0.3 and the min channel over half-way from
    the ground's to the board's white). ``pixels`` ``(N, 3)`` uint8 are the strips' pixels one
    strip after the other (``sizes``), BGR when ``bgr``. The same float operations as the
    NumPy form (``references.hue_saturation_one``'s hue and saturation, NumPy's floored ``%``)."""
    hits = np.zeros(sizes.shape[0], np.int64)
    start = 0
    white_min = g_min + 0.5 * (white - g_min)
    for s in range(sizes.shape[0]):
        count = 0
        for q in range(start, start + sizes[s]):
            if bgr:
                r, g, b = float(pixels[q, 2]), float(pixels[q, 1]), float(pixels[q, 0])
            else:
                r, g, b = float(pixels[q, 0]), float(pixels[q, 1]), float(pixels[q, 2])
            hue, sat = _hue_saturation(r, g, b)
            hit = sat > 0.5 * g_sat and abs((hue - g_hue + 180) % 360 - 180) < 30
            if not hit and inside[s]:
                hit = sat < 0.3 and min(r, g, b) > white_min
            if hit:
                count += 1
        hits[s] = count
        start += sizes[s]
    return hits
