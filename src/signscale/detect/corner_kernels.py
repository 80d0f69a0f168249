"""Compiled loops of the corner refinement (:mod:`signscale.detect.corners`).

Two steps of the refinement run as typed loops over each profile and each point pair instead
of a few dozen NumPy calls on small arrays (whose per-call cost was most of their time):

* :func:`edge_crossings` — per profile, the colour unmixing, the outermost rise of the
  smoothed front-face fraction (with the ground test), the local background and the level
  crossing: what :func:`signscale.detect.corners._crossings_numpy` computes, giving the same
  floats (every sum and product in NumPy's order; checked bit-equal by the tests);
* :func:`ransac_fit` — the pair scoring and the two total-least-squares rounds of
  :func:`signscale.detect.corners.ransac_line` on the same draws (the same inliers and line:
  both forms take every distance element by element and every sum in order).

They are used when :data:`signscale.jit.ENABLED`; the NumPy forms stay the reference.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel

STEP = 0.5  # profile sampling step (px), as corners._STEP
TIE = 1e-9  # as corners._TIE
#: offsets from the rise tried for the level crossing, nearest first (as corners._NEAR_OFFSETS)
NEAR = np.array([0, -1, 1, -2, 2, -3, 3])


@kernel
def _median_sorted(s, m):
    """Median of ``s[:m]`` (float64, ``m ≥ 1``) as :func:`numpy.median` gives it; sorts
    ``s[:m]`` in place (insertion sort: ``m`` is at most a few samples)."""
    for i in range(1, m):
        v = s[i]
        j = i - 1
        while j >= 0 and s[j] > v:
            s[j + 1] = s[j]
            j -= 1
        s[j + 1] = v
    if m % 2:
        return s[m // 2]
    return (s[m // 2 - 1] + s[m // 2]) / 2


@kernel
def _dot_pc(a, b):
    """``np.einsum("pc,pc->p")`` of one row of 3: its sum order ``(a0 b0 + a2 b2) + a1 b1``."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]


@kernel
def _norm3(u):
    """``corners._row_norm`` of one row of 3 (``np.add.reduce`` sums it in order)."""
    return math.sqrt((u[0] * u[0] + u[1] * u[1]) + u[2] * u[2])


@kernel
def _unmix(c, ground, legend, ridge, zf, zg):
    """``corners._unmix_weights`` of one background colour ``c``: front-face weights into
    ``zf``, ground weights into ``zg``."""
    g = np.empty(3)
    lv = np.empty(3)
    for i in range(3):
        g[i] = ground[i] - c[i]
        lv[i] = legend[i] - c[i]
    gg = _dot_pc(g, g)
    lam = (ridge * ridge) * gg + 1.0
    a11 = gg + lam
    a22 = _dot_pc(lv, lv) + lam
    a12 = _dot_pc(g, lv)
    det = a11 * a22 - a12 * a12
    x1, x2 = (a22 - a12) / det, (a11 - a12) / det
    y1, y2 = a22 / det, a12 / det
    for i in range(3):
        zf[i] = g[i] * x1 + lv[i] * x2
        zg[i] = g[i] * y1 - lv[i] * y2


@kernel
def _fraction(prof8, p, k, c, z):
    """``corners._dot3`` at sample ``k`` of profile ``p``: ``(t0 + t2) + t1``."""
    t0 = (float(prof8[p, k, 0]) - c[0]) * z[0]
    t2 = (float(prof8[p, k, 2]) - c[2]) * z[2]
    t0 += t2
    t1 = (float(prof8[p, k, 1]) - c[1]) * z[1]
    return t0 + t1


@kernel
def _smooth3(a, out):
    """``corners._smooth3`` of one profile."""
    n = a.shape[0]
    out[0] = a[0]
    out[n - 1] = a[n - 1]
    for k in range(1, n - 1):
        out[k] = 0.25 * a[k - 1] + 0.5 * a[k] + 0.25 * a[k + 1]


@kernel
def _low(a, k, win):
    """Minimum of ``a`` over ``[k − win, k]`` (clipped), as ``corners._window``'s low side."""
    lo = a[k]
    for j in range(max(0, k - win), k):
        if a[j] < lo:
            lo = a[j]
    return lo


@kernel
def _high(a, k, win):
    """Maximum of ``a`` over ``[k + 1, k + 1 + win]`` (clipped), as ``corners._window``'s high side."""
    hi = a[k + 1]
    for j in range(k + 2, min(a.shape[0], k + 2 + win)):
        if a[j] > hi:
            hi = a[j]
    return hi


@kernel
def _first_rise(sm, b0, b1, win, min_high, min_rise, gate, gate_win, min_gate):
    """The first slope ``s`` in ``b0 … b1 − 1`` that ``corners._rises`` counts as a rise of
    ``sm`` (a local maximum of the slope, ties within ``TIE`` included, rising by ``min_rise``
    to ``min_high`` or more); with ``gate_win ≥ 0`` also the ground test (``gate``'s high
    window of ``gate_win`` reaching ``min_gate``). −1 for none."""
    for s in range(b0, b1):
        d = sm[s + 1] - sm[s]
        if not (d > 0 and d >= (sm[s] - sm[s - 1]) - TIE and d >= (sm[s + 2] - sm[s + 1]) - TIE):
            continue
        hi = _high(sm, s, win)
        if not (hi >= min_high and hi - _low(sm, s, win) >= min_rise):
            continue
        if gate_win >= 0 and not (_high(gate, s, gate_win) >= min_gate):
            continue
        return s
    return -1


@kernel
def edge_crossings(prof8, t, n_out, b0, b1, win, ground, legend, ridge, min_contrast, min_high,
                   min_rise, min_ground, ground_win, ground_rise, adaptive_level, project):
    """Per profile of ``prof8`` ``(P, K, 3)`` uint8 (sampled at positions ``t`` ``(K,)``), the
    sub-pixel edge position along ``t`` and whether the profile has one.

    The steps of ``corners._crossings_numpy`` for ``subpixel`` ``"unmix"`` (``project``
    False) or ``"project"``: background = median of the first ``n_out`` samples; front-face
    (and, ``min_ground > 0``, ground) fractions by the unmixing; the first rise in slopes
    ``b0 … b1 − 1`` (or, ``ground_rise``, of the ground fraction); the local background at
    ``t[k] − 3.5 … t[k] − 1.5``; the level crossing nearest the rise.

    Returns ``(tt (P,), found (P,) bool)``; ``tt`` is 0 where nothing was found.
    """
    P, K = prof8.shape[0], prof8.shape[1]
    tt = np.zeros(P)
    found = np.zeros(P, np.bool_)
    ground_test = min_ground > 0
    buf = np.empty(max(n_out, 5))
    c_out, c_loc, u = np.empty(3), np.empty(3), np.empty(3)
    zf, zg, z = np.empty(3), np.empty(3), np.empty(3)
    frac, sm, gb, b_sm, g = np.empty(K), np.empty(K), np.empty(K), np.empty(K), np.empty(K)
    for p in range(P):
        for c in range(3):
            for q in range(n_out):
                buf[q] = prof8[p, q, c]
            c_out[c] = _median_sorted(buf, n_out)
            u[c] = ground[c] - c_out[c]
        if not (_norm3(u) >= min_contrast):  # every rise needs the profile's contrast
            continue
        _unmix(c_out, ground, legend, ridge, zf, zg)
        for k in range(K):
            frac[k] = _fraction(prof8, p, k, c_out, zf)
            if ground_test:
                gb[k] = _fraction(prof8, p, k, c_out, zg)
        _smooth3(frac, sm)
        if ground_test:
            _smooth3(gb, b_sm)
            k = _first_rise(sm, b0, b1, win, min_high, min_rise, b_sm, ground_win, min_ground)
            if k < 0 and ground_rise:
                k = _first_rise(b_sm, b0, b1, win, min_high, min_rise, b_sm, -1, min_ground)
        else:
            k = _first_rise(sm, b0, b1, win, min_high, min_rise, sm, -1, min_ground)
        if k < 0:
            continue
        found[p] = True
        # the background right outside the rise: samples k − 7 … k − 3 with t[k] − 3.5 ≤ t ≤ t[k] − 1.5
        m = 0
        for c in range(3):
            m = 0
            for j in range(max(0, k - 7), k - 2):
                if t[j] >= t[k] - 3.5 and t[j] <= t[k] - 1.5:
                    buf[m] = prof8[p, j, c]
                    m += 1
            c_loc[c] = _median_sorted(buf, m) if m > 0 else np.nan
        ok = False
        if m >= 2:
            for c in range(3):
                u[c] = ground[c] - c_loc[c]
            ok = _norm3(u) >= min_contrast
        j0, j1 = max(0, k - win), min(K, k + 2 + win)  # the samples g is used at
        if ok:
            if project:
                uu = _dot_pc(u, u)
                for c in range(3):
                    z[c] = u[c] / uu
            else:
                _unmix(c_loc, ground, legend, ridge, z, zg)
            for j in range(j0, j1):
                g[j] = _fraction(prof8, p, j, c_loc, z)
        else:
            for j in range(j0, j1):
                g[j] = frac[j]
        if adaptive_level:
            mid = 0.5 * (min(max(_low(g, k, win), 0.0), 1.0) + min(max(_high(g, k, win), 0.0), 1.0))
        else:
            mid = 0.5
        # the crossing of mid nearest the rise (corners._mid_crossing)
        kk, a, b = k, g[k], g[min(k + 1, K - 1)]
        for o in range(NEAR.shape[0]):
            j = k + NEAR[o]
            if j < 0 or j > K - 2:
                continue
            if (g[j] - mid) * (g[j + 1] - mid) <= 0 and g[j + 1] != g[j]:
                kk, a, b = j, g[j], g[j + 1]
                break
        fr = (mid - a) / (b - a) if b != a else 0.5
        tt[p] = t[kk] + STEP * min(max(fr, 0.0), 1.0)
    return tt, found


@kernel
def ransac_fit(pts, ii, jj, tol, resid_tie):
    """RANSAC over the point pairs ``(ii[m], jj[m])`` of ``pts`` ``(n, 2)``, then two rounds of
    total least squares, as :func:`signscale.detect.corners.ransac_line` (best pair = most
    points within ``tol``, ties by the smaller sum of ``min(distance, tol)``, sums within
    ``resid_tie`` of the smallest counting as equal, then the first).

    Returns ``(ok, a, b, c, inliers)``; ``ok`` False when no pair has a length or the best has
    fewer than 2 inliers.
    """
    n, n_pairs = pts.shape[0], ii.shape[0]
    counts = np.full(n_pairs, -1)
    resids = np.zeros(n_pairs)
    best_count = -1
    for m in range(n_pairs):
        xi, yi = pts[ii[m], 0], pts[ii[m], 1]
        dx, dy = pts[jj[m], 0] - xi, pts[jj[m], 1] - yi
        nrm = math.hypot(dx, dy)
        if not (nrm >= 1e-9):
            continue
        nx, ny = -dy / nrm, dx / nrm
        off = xi * nx + yi * ny
        count, resid = 0, 0.0
        for q in range(n):
            r = abs(pts[q, 0] * nx + pts[q, 1] * ny - off)
            if r <= tol:
                count += 1
                resid += r
            else:
                resid += tol
        counts[m], resids[m] = count, resid
        best_count = max(best_count, count)
    # the smallest residual sum among the pairs with most inliers; the first within resid_tie of it
    low = np.inf
    for m in range(n_pairs):
        if counts[m] == best_count and resids[m] < low:
            low = resids[m]
    best = -1
    for m in range(n_pairs):
        if counts[m] == best_count and resids[m] <= low + resid_tie:
            best = m
            break
    inl = np.zeros(n, np.bool_)
    if best < 0 or best_count < 2:
        return False, 0.0, 0.0, 0.0, inl
    xi, yi = pts[ii[best], 0], pts[ii[best], 1]
    dx, dy = pts[jj[best], 0] - xi, pts[jj[best], 1] - yi
    nrm = math.hypot(dx, dy)
    nx, ny = -dy / nrm, dx / nrm
    off = xi * nx + yi * ny
    for q in range(n):
        inl[q] = abs(pts[q, 0] * nx + pts[q, 1] * ny - off) <= tol
    a = b = c = 0.0
    for _ in range(2):  # corners.fit_line_tls on the inliers, then the new inliers
        sx, sy, k = 0.0, 0.0, 0
        for q in range(n):
            if inl[q]:
                sx += pts[q, 0]
                sy += pts[q, 1]
                k += 1
        cx, cy = sx / k, sy / k
        sxx, syy, sxy = 0.0, 0.0, 0.0
        for q in range(n):
            if inl[q]:
                ex, ey = pts[q, 0] - cx, pts[q, 1] - cy
                sxx += ex * ex
                syy += ey * ey
                sxy += ex * ey
        theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
        a, b = -math.sin(theta), math.cos(theta)
        c = a * cx + b * cy
        new = np.zeros(n, np.bool_)
        cnt = 0
        for q in range(n):
            if abs(pts[q, 0] * a + pts[q, 1] * b - c) <= tol:
                new[q] = True
                cnt += 1
        if cnt < 2:
            break
        inl = new
    return True, a, b, c, inl
