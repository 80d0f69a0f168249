"""Matplotlib figures of the dashboard, returned as PNG bytes (Agg canvas, no pyplot state).

Every function takes plain arrays / dicts and returns ``bytes`` (a PNG). Figures use the
object-oriented API (``matplotlib.figure.Figure``), so building them is thread-safe and leaves
no global pyplot state. Text falls back to IPAGothic (when installed) for Japanese labels.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

_PALETTE = ["#3366aa", "#ee7733", "#229955", "#cc3344", "#8866bb", "#aa7744", "#dd66aa", "#777777",
            "#99aa22", "#22aacc"]
_CONFIGURED = False
DPI = 100


def _setup() -> None:
    global _CONFIGURED
    if _CONFIGURED:
        return
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib import font_manager

    families = ["DejaVu Sans"]
    for f in (Path("/usr/share/fonts/opentype/ipafont-gothic/ipag.ttf"),
              Path("/usr/share/fonts/truetype/fonts-japanese-gothic.ttf")):
        if f.is_file():
            try:
                font_manager.fontManager.addfont(str(f))
                families.append(font_manager.FontProperties(fname=str(f)).get_name())
                break
            except (OSError, RuntimeError):
                pass
    matplotlib.rcParams.update({
        "font.family": families, "font.size": 9, "axes.titlesize": 10, "axes.titleweight": "bold",
        "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.3,
        "axes.prop_cycle": matplotlib.cycler(color=_PALETTE), "figure.dpi": DPI, "savefig.dpi": DPI,
    })
    _CONFIGURED = True


def _plain_log(axis) -> None:
    """Log axis with plain tick labels (0.1, 1, 10): the default scientific labels go through
    mathtext, which costs a third of a second per figure."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _fig(w: float = 6.0, h: float = 3.4):
    _setup()
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def to_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def colour(i: int) -> str:
    return _PALETTE[i % len(_PALETTE)]


def message(text: str, w: float = 6.0, h: float = 1.2) -> bytes:
    """A small figure holding only ``text`` (for an empty plot)."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    ax.axis("off")
    ax.text(0.5, 0.5, text, ha="center", va="center", color="#666666")
    return to_png(fig)


def bars(categories: Sequence[str], series: Mapping[str, Sequence[float]], title: str, ylabel: str = "",
         stacked: bool = False, horizontal: bool = False, w: float = 6.0, h: float = 3.4, annotate: bool = True,
         log: bool = False, colours: Sequence[str] | None = None) -> bytes:
    """Grouped (or stacked) bars: one group per category, one bar per series (``colours``: one
    per series, default the palette)."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    cats = list(categories)
    x = np.arange(len(cats))
    k = max(1, len(series))
    width = 0.8 if stacked else 0.8 / k
    bottom = np.zeros(len(cats))
    for i, (name, vals) in enumerate(series.items()):
        v = np.asarray(vals, dtype=float)
        pos = x if stacked else x - 0.4 + width * (i + 0.5)
        if horizontal:
            bc = ax.barh(pos, v, height=width, left=bottom if stacked else None, label=name,
                         color=colours[i] if colours else colour(i))
        else:
            bc = ax.bar(pos, v, width=width, bottom=bottom if stacked else None, label=name,
                        color=colours[i] if colours else colour(i))
        if annotate and not stacked and len(cats) * k <= 24:
            ax.bar_label(bc, labels=[f"{int(t)}" if float(t).is_integer() else f"{t:.2g}" for t in v],
                         fontsize=7, padding=1)
        if stacked:
            bottom = bottom + v
    if horizontal:
        ax.set_yticks(x, cats)
        ax.invert_yaxis()
        ax.set_xlabel(ylabel)
        if log:
            ax.set_xscale("log")
            _plain_log(ax.xaxis)
    else:
        ax.set_xticks(x, cats, rotation=30 if max((len(c) for c in cats), default=0) > 8 else 0, ha="right"
                      if max((len(c) for c in cats), default=0) > 8 else "center")
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
            _plain_log(ax.yaxis)
    if all(float(v).is_integer() for vals in series.values() for v in np.asarray(vals, dtype=float).ravel()):
        from matplotlib.ticker import MaxNLocator

        (ax.xaxis if horizontal else ax.yaxis).set_major_locator(MaxNLocator(integer=True))
    ax.set_title(title)
    if len(series) > 1:
        ax.legend(fontsize=8, frameon=False)
    return to_png(fig)


def hists(data: Mapping[str, Sequence[float]], title: str, xlabel: str, bins: int = 40,
          range_: tuple[float, float] | None = None, log_x: bool = False, w: float = 6.0, h: float = 3.2,
          vline: float | None = None) -> bytes:
    """Overlaid step histograms, one per key (empty keys skipped)."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    arrays = {k: np.asarray(v, dtype=float)[np.isfinite(np.asarray(v, dtype=float))] for k, v in data.items()}
    arrays = {k: v for k, v in arrays.items() if len(v)}
    if not arrays:
        ax.axis("off")
        ax.text(0.5, 0.5, "no data", ha="center", va="center", color="#666666")
        return to_png(fig)
    allv = np.concatenate(list(arrays.values()))
    if log_x:
        allv = allv[allv > 0]
        lo, hi = (range_ if range_ else (float(allv.min()), float(allv.max())))
        edges = np.geomspace(max(lo, 1e-9), max(hi, lo * 1.01 + 1e-9), bins + 1)
        ax.set_xscale("log")
        _plain_log(ax.xaxis)
    else:
        lo, hi = range_ if range_ else (float(np.nanpercentile(allv, 0.5)), float(np.nanpercentile(allv, 99.5)))
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, bins + 1)
    for i, (k, v) in enumerate(arrays.items()):
        counts, _ = np.histogram(np.clip(v, edges[0], edges[-1]), bins=edges)
        ax.stairs(counts, edges, linewidth=1.6, label=f"{k} (n={len(v)})", color=colour(i))
    if vline is not None:
        ax.axvline(vline, color="#333333", linewidth=0.8, linestyle="--")
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.legend(fontsize=7, frameon=False)
    return to_png(fig)


def heatmap(matrix: np.ndarray, xlabels: Sequence[str], ylabels: Sequence[str], title: str, xlabel: str = "",
            ylabel: str = "", w: float = 5.0, h: float = 4.2, normalise_cols: bool = False) -> bytes:
    """A matrix as a heat map with the counts written in the cells."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    m = np.asarray(matrix, dtype=float)
    shown = m
    if normalise_cols and m.size:
        s = m.sum(axis=0, keepdims=True)
        shown = np.divide(m, s, out=np.zeros_like(m), where=s > 0)
    im = ax.imshow(shown, cmap="Blues", aspect="auto")
    ax.grid(False)
    ax.set_xticks(range(len(xlabels)), xlabels, rotation=35, ha="right")
    ax.set_yticks(range(len(ylabels)), ylabels)
    vmax = shown.max() if shown.size else 0
    if m.size <= 400:
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                if m[i, j]:
                    ax.text(j, i, f"{int(m[i, j])}", ha="center", va="center", fontsize=7,
                            color="white" if shown[i, j] > 0.6 * vmax else "#222222")
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    fig.colorbar(im, ax=ax, shrink=0.8, label="share of column" if normalise_cols else "count")
    return to_png(fig)


def lines(x_labels: Sequence[str], series: Mapping[str, Sequence[float]], title: str, ylabel: str = "",
          ylim: tuple[float, float] | None = None, w: float = 6.5, h: float = 3.4, markers: bool = True) -> bytes:
    """One line per series over categorical x positions (NaN gaps allowed)."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    x = np.arange(len(x_labels))
    for i, (k, v) in enumerate(series.items()):
        ax.plot(x, np.asarray(v, dtype=float), marker="o" if markers else None, markersize=4, label=k, color=colour(i))
    ax.set_xticks(x, list(x_labels), rotation=30 if len(x_labels) > 3 else 0, ha="right" if len(x_labels) > 3 else "center")
    if ylim:
        ax.set_ylim(*ylim)
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    if len(series) > 1:
        ax.legend(fontsize=7, frameon=False, ncol=2)
    return to_png(fig)


def timeseries(t: Sequence, series: Mapping[str, Sequence[float]], title: str, ylabel: str = "",
               kind: str = "line", w: float = 6.5, h: float = 3.2) -> bytes:
    """Values over time (``t``: datetimes); ``kind`` ``line`` or ``stacked`` (stacked bars)."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    import pandas as pd

    tt = pd.to_datetime(pd.Series(list(t)))
    if kind == "stacked":
        from matplotlib.ticker import MaxNLocator

        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        width = (tt.diff().median() if len(tt) > 1 else pd.Timedelta(seconds=1)) * 0.9
        bottom = np.zeros(len(tt))
        for i, (k, v) in enumerate(series.items()):
            v = np.asarray(v, dtype=float)
            ax.bar(tt, v, width=width, bottom=bottom, label=k, color=colour(i), align="edge")
            bottom += v
    else:
        for i, (k, v) in enumerate(series.items()):
            ax.plot(tt, np.asarray(v, dtype=float), marker="o", markersize=3, label=k, color=colour(i))
    fig.autofmt_xdate()
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    if series and (len(series) > 1 or kind == "stacked"):
        ax.legend(fontsize=7, frameon=False)
    return to_png(fig)


def scatter_binned(x: Sequence[float], y: Sequence[float], title: str, xlabel: str, ylabel: str,
                   groups: Sequence[str] | None = None, bins: int = 12, log_x: bool = False, w: float = 6.0,
                   h: float = 3.4, max_points: int = 5000, hline: float | None = 0.0) -> bytes:
    """Scatter of ``y`` against ``x`` (subsampled to ``max_points``, deterministic) with the binned
    median of ``y`` drawn as a line."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    g = np.asarray(groups if groups is not None else ["all"] * len(x), dtype=object)
    ok = np.isfinite(x) & np.isfinite(y) & ((x > 0) if log_x else True)
    x, y, g = x[ok], y[ok], g[ok]
    if not len(x):
        ax.axis("off")
        ax.text(0.5, 0.5, "no data", ha="center", va="center", color="#666666")
        return to_png(fig)
    sel = np.arange(len(x))
    if len(x) > max_points:
        sel = np.linspace(0, len(x) - 1, max_points).astype(int)
    for i, name in enumerate(sorted(set(g.tolist()))):
        m = g[sel] == name
        ax.scatter(x[sel][m], y[sel][m], s=6, alpha=0.45, color=colour(i), label=str(name), linewidths=0)
    edges = (np.geomspace(x.min(), x.max() * 1.0001, bins + 1) if log_x else
             np.linspace(x.min(), x.max() + 1e-9, bins + 1))
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    cx, med = [], []
    for b in range(bins):
        v = y[idx == b]
        if len(v) >= 3:
            cx.append(np.sqrt(edges[b] * edges[b + 1]) if log_x else 0.5 * (edges[b] + edges[b + 1]))
            med.append(np.median(v))
    if cx:
        ax.plot(cx, med, color="#222222", linewidth=1.8, label="binned median")
    if hline is not None:
        ax.axhline(hline, color="#888888", linewidth=0.8, linestyle="--")
    if log_x:
        ax.set_xscale("log")
        _plain_log(ax.xaxis)
    lo, hi = np.percentile(y, [1, 99])
    pad = 0.1 * (hi - lo + 1e-9)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, frameon=False, markerscale=2)
    return to_png(fig)


def band(labels: Sequence[str], median: Sequence[float], lo: Sequence[float], hi: Sequence[float], title: str,
         ylabel: str, counts: Sequence[int] | None = None, w: float = 6.0, h: float = 3.2) -> bytes:
    """Median with a 10–90 % error bar per category (e.g. error per road class)."""
    fig = _fig(w, h)
    ax = fig.add_subplot()
    x = np.arange(len(labels))
    med = np.asarray(median, dtype=float)
    err = np.vstack([med - np.asarray(lo, dtype=float), np.asarray(hi, dtype=float) - med])
    ax.errorbar(x, med, yerr=np.clip(err, 0, None), fmt="o", color=colour(0), capsize=4, linewidth=1.4)
    names = [f"{l}\n(n={c})" for l, c in zip(labels, counts)] if counts is not None else list(labels)
    ax.set_xticks(x, names)
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    return to_png(fig)
