"""Size-class hypotheses and robust fusion of reference scales (paper §3.1, made robust).

A **hypothesis** is a (road class, size class) pair of the parts catalog, e.g.
(``general``, ``H300``). Under a hypothesis every measurement (see
:mod:`signscale.size.references`) has a catalog value L ± tol and implies a board dimension:
``log W = log L − log Δu`` (axis w) or ``log H = log L − log Δv`` (axis h).

Fusion under one hypothesis, in log space:

1. every reference part gives an implied board **height** (w-axis items go through the
   measured aspect A: log H = log W − log A), with σ = its pixel noise ⊕ catalog tolerance
   (a uniform ±tol has σ = tol/√3);
2. the consensus is the confidence-weighted median of the implied heights; a reference whose
   residual exceeds max(``reject_floor``, ``reject_nsigma``·σ) is **rejected** (the reason and
   residual are recorded); with exactly two references that disagree nothing can be rejected
   and the pair is flagged ``conflict``;
3. the accepted items are fitted jointly for (log W, log H) by weighted least squares, with
   the aspect as one more observation (log W − log H = log A ± σ_A). Items of the same catalog
   (part, dimension) share that row's tolerance, so they are averaged first and the tolerance
   is added once (it is a systematic, not independent, error); so is the measurement error
   they have in common (``Measurement.sigma_shared``, e.g. the photo's blur for text ink). The covariance is inflated by
   χ²/dof when the residuals are larger than their σ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .config import SizingConfig
from .references import Measurement


@dataclass(frozen=True)
class Hypothesis:
    road_class: str
    size_class: str
    char_height_mm: float

    @property
    def key(self) -> str:
        return f"{self.road_class}/{self.size_class}"


@dataclass
class CatalogIndex:
    """Parts-catalog lookup: (road_class, size_class, part, dimension) → (value_mm, tol_mm, row id)."""

    rows: dict[tuple[str, str, str, str], tuple[float, float, str]]
    hypotheses: list[Hypothesis]

    @classmethod
    def from_table(cls, table) -> "CatalogIndex":
        """Build from a ``parts_catalog`` pyarrow Table (or a list of row dicts).

        Raises:
            ValueError: a row lacks a required column or has a non-positive value.
        """
        recs = table.to_pylist() if hasattr(table, "to_pylist") else list(table)
        rows: dict[tuple[str, str, str, str], tuple[float, float, str]] = {}
        hyps: dict[tuple[str, str], Hypothesis] = {}
        for i, r in enumerate(recs):
            try:
                key = (str(r["road_class"]), str(r["size_class"]), str(r["part"]), str(r["dimension"]))
                val, tol = float(r["value_mm"]), float(r["tolerance_mm"])
                h = float(r["char_height_mm"])
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(f"parts catalog row {i}: {e}") from None
            if not (val > 0 and tol >= 0):
                raise ValueError(f"parts catalog row {i} ({r.get('id')}): value_mm must be > 0 and tolerance >= 0")
            rows[key] = (val, tol, str(r.get("id", "")))
            hyps.setdefault((key[0], key[1]), Hypothesis(key[0], key[1], h))
        order = sorted(hyps.values(), key=lambda x: (x.road_class, x.char_height_mm))
        return cls(rows, order)

    def lookup(self, hyp: Hypothesis, part: str, dimension: str) -> tuple[float, float, str] | None:
        return self.rows.get((hyp.road_class, hyp.size_class, part, dimension))


#: (table, index) of the last few pyarrow parts catalogs indexed (a Table cannot change).
_INDEXED: list[tuple[Any, CatalogIndex]] = []


def catalog_index(table) -> CatalogIndex:
    """:meth:`CatalogIndex.from_table`, built once per pyarrow Table (the engine sizes every
    sign of a bulk build against the same catalog); a list of row dicts is indexed each time."""
    if not hasattr(table, "to_pylist"):
        return CatalogIndex.from_table(table)
    for t, idx in _INDEXED:
        if t is table:
            return idx
    idx = CatalogIndex.from_table(table)
    _INDEXED[:] = [(table, idx)] + _INDEXED[:3]
    return idx


@dataclass
class Fusion:
    """Result of fusing the references under one hypothesis.

    Attributes:
        log_w, log_h: fused log board width / height (mm).
        cov: 2×2 covariance of (log_w, log_h).
        references: per reference part: id, part, implied W/H (mm), σ, residual, status.
        inliers: part ids accepted.
        rejected: ``{"part_id", "part", "reason", "residual"}`` per rejected reference.
        unusable: references with no catalog row under this hypothesis.
        spread: robust relative spread (log) of the accepted implied heights (0 for one).
        conflict: the references disagree and cannot be reconciled (see module doc).
        consistency: Σ (residual/σ)² over accepted references (hypothesis score part).
        groups: fitted catalog groups (for the Monte Carlo).
    """

    hypothesis: Hypothesis
    log_w: float
    log_h: float
    cov: np.ndarray
    references: list[dict[str, Any]]
    inliers: list[str]
    rejected: list[dict[str, Any]]
    unusable: list[str]
    spread: float
    conflict: bool
    consistency: float
    groups: list[dict[str, Any]] = field(default_factory=list)

    @property
    def width_mm(self) -> float:
        return math.exp(self.log_w)

    @property
    def height_mm(self) -> float:
        return math.exp(self.log_h)

    @property
    def sigma_w(self) -> float:
        return math.sqrt(max(self.cov[0, 0], 0.0))

    @property
    def sigma_h(self) -> float:
        return math.sqrt(max(self.cov[1, 1], 0.0))


def npsum(xs) -> float:
    """``float(np.sum(xs))`` of a short sequence of floats, in plain float arithmetic.

    numpy adds fewer than 8 float64 terms one after the other from 0 (its pairwise summation
    starts at 8 terms), so this is bit for bit the same; 8 terms or more go to numpy.
    """
    if len(xs) >= 8:
        return float(np.sum(np.asarray(xs, dtype=float)))
    s = 0.0
    for x in xs:
        s += x
    return s


def npdiv(a: float, b: float) -> float:
    """``a / b`` as numpy divides float64: ±inf or NaN for b = 0 instead of raising."""
    if b:
        return a / b
    return math.nan if a == 0 or a != a else math.copysign(math.inf, a) * math.copysign(1.0, b)


def npmax(*xs: float) -> float:
    """``np.max(xs)``: NaN when any is NaN."""
    return math.nan if any(x != x for x in xs) else max(xs)


def npmin(xs) -> float:
    """``np.min(xs)``: NaN when any is NaN."""
    return math.nan if any(x != x for x in xs) else min(xs)


def npmedian(xs) -> float:
    """``float(np.median(xs))`` of a non-empty sequence of floats, in plain floats (numpy: the
    middle value, or the mean (a + b) / 2 of the two middle values; NaN when any is NaN)."""
    if any(x != x for x in xs):
        return math.nan
    s = sorted(xs)
    k = len(s) // 2
    return float(s[k]) if len(s) % 2 else (s[k - 1] + s[k]) / 2.0


def weighted_median(x, w) -> float:
    n = len(x)
    if n < 8 and len(set(x)) == n and all(map(math.isfinite, x)):  # distinct: any sort is numpy's
        o = sorted(range(n), key=x.__getitem__)
        c, acc = [], 0.0
        for k in o:  # np.cumsum: running sum from the first weight
            acc = w[k] if not c else acc + w[k]
            c.append(acc)
        half = c[-1] / 2.0
        i = next((j for j, cj in enumerate(c) if cj >= half), n)  # np.searchsorted, side "left"
        if abs(c[i] - half) < 1e-12 * c[-1] and i + 1 < n:
            return float(0.5 * (x[o[i]] + x[o[i + 1]]))
        return float(x[o[i]])
    x, w = np.asarray(x, dtype=float), np.asarray(w, dtype=float)
    o = np.argsort(x)
    x, w = x[o], w[o]
    c = np.cumsum(w)
    half = c[-1] / 2.0
    i = int(np.searchsorted(c, half))
    if abs(c[i] - half) < 1e-12 * c[-1] and i + 1 < len(x):
        return float(0.5 * (x[i] + x[i + 1]))
    return float(x[i])


def _items(meas: list[Measurement], cat: CatalogIndex, hyp: Hypothesis):
    items, unusable = [], []
    for m in meas:
        row = cat.lookup(hyp, m.part, m.dimension)
        if row is None or m.value <= 0:
            unusable.append(m.part_id)
            continue
        val, tol, rid = row
        items.append({"m": m, "y": math.log(val) - math.log(m.value), "s_meas": m.sigma,
                      "s_tol": tol / val / math.sqrt(3.0), "s_shared": m.sigma_shared, "row": rid, "value_mm": val})
    return items, sorted(set(unusable))


def _full_rank(n: np.ndarray) -> bool:
    """``np.linalg.matrix_rank(n) == 2`` for a symmetric 2×2 ``n``: the singular values are
    |m ± r| (m the mean of the diagonal, r = hypot(half its difference, off-diagonal)), the
    smaller one |det| / (|m| + r); only a matrix within a factor 1e-8 of singular (far above
    numpy's tolerance 2·eps·s_max, so the answer cannot differ) goes to numpy's SVD."""
    a, b, d = float(n[0, 0]), float(n[0, 1]), float(n[1, 1])
    s_max = abs(0.5 * (a + d)) + math.hypot(0.5 * (a - d), b)
    if s_max > 0 and abs(a * d - b * b) / s_max > 1e-8 * s_max:
        return True
    return bool(np.linalg.matrix_rank(n) >= 2)


def wls_system(groups: list[dict[str, Any]], sigma_a: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Design matrix, weights and covariance (inverse normal matrix) of :func:`solve_wls`: they
    depend on the groups' axes and variances and the aspect's σ only, not on the values.

    Raises:
        ValueError: the references do not determine the board size.
    """
    rows = [[1.0, 0.0] if g["axis"] == "w" else [0.0, 1.0] for g in groups]
    rows.append([1.0, -1.0])
    ws = [1.0 / g["var"] for g in groups]
    ws.append(1.0 / max(sigma_a, 1e-6) ** 2)
    a, w = np.array(rows), np.array(ws)
    n = a.T @ (a * w[:, None])
    if not _full_rank(n):
        raise ValueError("references do not determine the board size")
    return a, w, np.linalg.inv(n)


def solve_wls(groups: list[dict[str, Any]], log_a: float, sigma_a: float) -> tuple[float, float, np.ndarray, float, int]:
    """Joint WLS for (log W, log H) from grouped items and the aspect observation.

    Each group is ``{"axis": 'w'|'h', "y": mean log value, "var": variance}``.

    Returns:
        (log_w, log_h, cov, chi2, dof)
    """
    a, w, cov = wls_system(groups, sigma_a)
    y = np.array([g["y"] for g in groups] + [log_a])
    x = cov @ (a.T @ (w * y))
    r = y - a @ x
    chi2 = float(np.sum(w * r * r))
    return float(x[0]), float(x[1]), cov, chi2, len(y) - 2


def group_items(items: list[dict[str, Any]], noise: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Average the items of each catalog row; add the row's tolerance once.

    ``noise`` optionally perturbs each item's y (Monte Carlo): key ``part_id/dimension``.
    """
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for it in items:
        by.setdefault((it["row"], it["m"].axis), []).append(it)
    groups = []
    for (row, axis), its in by.items():
        wts = [1.0 / max(i["s_meas"], 1e-4) ** 2 for i in its]
        ys = [i["y"] + (noise or {}).get(f"{i['m'].part_id}/{i['m'].dimension}", 0.0) for i in its]
        sw = npsum(wts)
        y = npsum([a * b for a, b in zip(wts, ys)]) / sw
        var = 1.0 / sw + its[0]["s_tol"] ** 2 + max(i.get("s_shared", 0.0) for i in its) ** 2
        groups.append({"row": row, "axis": axis, "y": y, "var": var, "n": len(its),
                       "parts": [i["m"].part_id for i in its], "s_tol": its[0]["s_tol"]})
    return groups


def _references(items: list[dict[str, Any]], log_a: float, aspect_sigma: float):
    """Per reference part: its implied log board height (w-axis items through the aspect), σ and
    confidence. Returns (refs, ids, lh, sd, conf)."""
    refs: dict[str, dict[str, Any]] = {}
    for it in items:
        m = it["m"]
        lh = it["y"] if m.axis == "h" else it["y"] - log_a
        var = it["s_meas"] ** 2 + it["s_shared"] ** 2 + it["s_tol"] ** 2 + (aspect_sigma ** 2 if m.axis == "w" else 0.0)
        r = refs.setdefault(m.part_id, {"part_id": m.part_id, "part": m.part, "conf": m.confidence,
                                        "lh": [], "var": [], "dims": {}})
        r["lh"].append(lh)
        r["var"].append(var)
        r["dims"][it.get("dimension", m.dimension)] = round(math.exp(it["y"]), 1)
        if it.get("reread"):
            r["script_reread"] = it["reread"]
    ids = list(refs)
    lh, sd = [], []
    for i in ids:  # np.average(lh, weights=1 / var) and 1 / sqrt(Σ 1 / var), in plain floats
        wts = [npdiv(1.0, v) for v in refs[i]["var"]]
        sw = npsum(wts)
        lh.append(npdiv(npsum([a * b for a, b in zip(refs[i]["lh"], wts)]), sw))
        sd.append(math.sqrt(npdiv(1.0, sw)))
    conf = [max(1e-3, refs[i]["conf"]) for i in ids]
    return refs, ids, lh, sd, conf


#: The catalog rows of a text line read as Japanese (character height H) and as romaji (capital
#: height H/2).
SCRIPT_ROWS = ("char_height", "latin_cap_height")


def _reread_scripts(items: list[dict[str, Any]], cat: CatalogIndex, hyp: Hypothesis, ids: list[str],
                    lh: list[float], thr: list[float], centre: float) -> int:
    """Re-read text lines whose script was guessed from their height when the other script fits.

    A detector has one text-line class; the script of a line without a ``script`` attribute is
    guessed from its height relative to the sign's other lines
    (:func:`signscale.size.references._latin_lines_by_height`), which fails when a box is
    merged, cut or the lines are all of one script. A line read in the wrong script implies a
    board exactly 2× (or ½×) the others'. Such a line (``detail['script_source'] ==
    'relative_height'``) is read in the other script when that puts it nearer the consensus and
    within its rejection threshold. ``items`` is changed in place; returns how many were re-read.
    """
    n = 0
    for k, pid in enumerate(ids):
        its = [i for i, it in enumerate(items) if it["m"].part_id == pid]
        if len(its) != 1:
            continue
        it = items[its[0]]
        m = it["m"]
        if m.part != "text_line" or m.detail.get("script_source") != "relative_height" or m.dimension not in SCRIPT_ROWS:
            continue
        other = SCRIPT_ROWS[1 - SCRIPT_ROWS.index(m.dimension)]
        row = cat.lookup(hyp, m.part, other)
        if row is None:
            continue
        val, tol, rid = row
        y = math.log(val) - math.log(m.value)
        if abs(y - centre) < abs(lh[k] - centre) and abs(y - centre) <= thr[k]:
            items[its[0]] = {**it, "y": y, "s_tol": tol / val / math.sqrt(3.0), "row": rid, "value_mm": val,
                             "dimension": other, "reread": f"{m.dimension} -> {other}"}
            n += 1
    return n


def fuse(meas: list[Measurement], cat: CatalogIndex, hyp: Hypothesis, aspect: float, aspect_sigma: float,
         config: SizingConfig) -> Fusion | None:
    """Fuse the measurements under ``hyp`` (see module doc); None when none is usable."""
    items, unusable = _items(meas, cat, hyp)
    if not items:
        return None
    log_a = math.log(aspect)
    refs, ids, lh, sd, conf = _references(items, log_a, aspect_sigma)
    centre = weighted_median(lh, conf)
    thr = [npmax(config.reject_floor, config.reject_nsigma * x) for x in sd]
    reread = _reread_scripts(items, cat, hyp, ids, lh, thr, centre)
    if reread:
        refs, ids, lh, sd, conf = _references(items, log_a, aspect_sigma)
        centre = weighted_median(lh, conf)
        thr = [npmax(config.reject_floor, config.reject_nsigma * x) for x in sd]
    resid = [x - centre for x in lh]
    conflict = False
    if len(ids) == 2:
        ok = [True, True]
        if abs(lh[0] - lh[1]) > max(thr):
            conflict = True
    else:
        ok = [abs(r) <= t for r, t in zip(resid, thr)]
        if sum(ok) == 0:
            r_min = npmin([abs(r) for r in resid])
            ok = [abs(r) == r_min for r in resid]
            conflict = True
        elif len(ids) >= 3 and sum(ok) * 2 < len(ids):
            conflict = True
    rejected = []
    for i, pid in enumerate(ids):
        if not ok[i]:
            rejected.append({"part_id": pid, "part": refs[pid]["part"],
                             "reason": (f"implied board {100 * (math.exp(resid[i]) - 1):+.1f}% from the consensus "
                                        f"(threshold {100 * (math.exp(thr[i]) - 1):.1f}%)"),
                             "residual": round(float(resid[i]), 4)})
    inl = [pid for i, pid in enumerate(ids) if ok[i]]
    groups = group_items([it for it in items if it["m"].part_id in inl])
    log_w, log_h, cov, chi2, dof = solve_wls(groups, log_a, aspect_sigma)
    if dof > 0 and chi2 / dof > 1.0:
        cov = cov * (chi2 / dof)
    acc = [x for x, k in zip(lh, ok) if k]
    if len(acc) >= 2:
        if len(acc) >= 3:
            m = npmedian(acc)
            spread = float(1.4826 * npmedian([abs(x - m) for x in acc]))
        else:
            spread = float((npmax(*acc) - npmin(acc)) / 2)
    else:
        spread = 0.0
    noise = 2.0 * npmedian([x for x, k in zip(sd, ok) if k]) if any(ok) else 0.0
    z = [npdiv(r, x) for r, x, k in zip(resid, sd, ok) if k]
    consistency = npsum([q * q for q in z]) if z else 0.0  # numpy squares as q * q
    # references conflict when they disagree beyond both the fixed threshold and what their own
    # measurement noise explains (detected boxes are far noisier than annotations)
    if spread > max(config.conflict_spread, noise):
        conflict = True
    ref_rows = []
    for i, pid in enumerate(ids):
        ref_rows.append({"part_id": pid, "part": refs[pid]["part"], "catalog_mm": refs[pid]["dims"],
                         "implied_board_height_mm": round(math.exp(lh[i]), 1),
                         "implied_board_width_mm": round(math.exp(lh[i] + log_a), 1),
                         "sigma": round(float(sd[i]), 4), "residual": round(float(resid[i]), 4),
                         "status": "used" if ok[i] else "rejected"})
        if "script_reread" in refs[pid]:
            ref_rows[-1]["script_reread"] = refs[pid]["script_reread"]
    return Fusion(hyp, log_w, log_h, cov, ref_rows, inl, rejected, unusable, spread, conflict, consistency, groups)


def fuse_fixed(groups_items: list[dict[str, Any]], log_a: float, sigma_a: float) -> tuple[float, float]:
    """(log W, log H) from already-grouped items (Monte Carlo re-fit with a fixed inlier set)."""
    lw, lh, _, _, _ = solve_wls(groups_items, log_a, sigma_a)
    return lw, lh
