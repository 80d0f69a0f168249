"""Minimal HTML building blocks of the static site: escaping, page shell, tables, figures.

Pages are plain HTML5 with one inline stylesheet and no scripts, fonts or URLs outside the
site: every link and image is a relative path, so the folder works from ``file://`` offline.
"""

from __future__ import annotations

import html
import math
from typing import Any, Iterable, Sequence

SECTIONS: tuple[tuple[str, str], ...] = (
    ("index", "Summary"), ("annotations", "Annotations"), ("detectors", "Detectors"),
    ("mistakes", "Likely mistakes"), ("sizing", "Sizing"), ("runs", "Bulk runs"),
)

CSS = """
:root { --fg:#1d2330; --muted:#5b6577; --line:#dde2ea; --bg:#f6f7f9; --card:#fff; --accent:#3366aa;
        --bad:#c0392b; --good:#1e8449; --warn:#b9770e; }
* { box-sizing: border-box; }
body { margin:0; font:14px/1.45 "DejaVu Sans","IPAGothic",system-ui,sans-serif; color:var(--fg); background:var(--bg); }
header { background:#1d2330; color:#fff; padding:10px 24px; display:flex; align-items:center; gap:28px; flex-wrap:wrap; }
header .brand { font-weight:bold; font-size:16px; letter-spacing:.3px; }
header nav a { color:#c9d3e6; text-decoration:none; margin-right:16px; padding:4px 0; }
header nav a.active { color:#fff; border-bottom:2px solid #7fa7e6; }
main { max-width:1280px; margin:0 auto; padding:18px 24px 48px; }
h1 { font-size:22px; margin:6px 0 4px; } h2 { font-size:18px; margin:28px 0 8px; border-bottom:1px solid var(--line); padding-bottom:4px; }
h3 { font-size:15px; margin:18px 0 6px; }
p.lead, .muted { color:var(--muted); }
.cards { display:grid; grid-template-columns:repeat(auto-fill,minmax(190px,1fr)); gap:12px; margin:12px 0; }
.card { background:var(--card); border:1px solid var(--line); border-radius:8px; padding:10px 14px; text-decoration:none; color:inherit; display:block; }
a.card:hover { border-color:var(--accent); }
.card .v { font-size:22px; font-weight:bold; } .card .k { color:var(--muted); font-size:12px; }
.card .s { color:var(--muted); font-size:11px; margin-top:2px; }
.card.bad .v { color:var(--bad); } .card.good .v { color:var(--good); } .card.warn .v { color:var(--warn); }
.figs { display:flex; flex-wrap:wrap; gap:14px; }
figure { margin:0; background:var(--card); border:1px solid var(--line); border-radius:8px; padding:8px; }
figure img { display:block; max-width:100%; height:auto; }
figcaption { color:var(--muted); font-size:12px; margin-top:4px; max-width:620px; }
table { border-collapse:collapse; background:var(--card); margin:8px 0 4px; font-size:13px; }
th, td { border:1px solid var(--line); padding:4px 8px; text-align:left; vertical-align:top; }
th { background:#eef1f5; font-weight:600; } td.n { text-align:right; font-variant-numeric:tabular-nums; }
.scroll { max-height:520px; overflow:auto; display:inline-block; max-width:100%; }
.thumbs { display:grid; grid-template-columns:repeat(auto-fill,minmax(250px,1fr)); gap:12px; }
.thumb { background:var(--card); border:1px solid var(--line); border-radius:8px; padding:8px; font-size:12px; }
.thumb img { display:block; width:100%; height:auto; border-radius:4px; background:#eee; }
.thumb .t { font-weight:600; margin-top:4px; word-break:break-all; } .thumb .d { color:var(--muted); }
.tag { display:inline-block; padding:0 6px; border-radius:9px; font-size:11px; color:#fff; background:var(--muted); }
.tag.missing { background:#b9770e; } .tag.spurious { background:#8e44ad; } .tag.misplaced { background:#2471a3; }
.tag.mislabelled { background:#c0392b; }
.note { background:#fff8e1; border:1px solid #f0d48a; border-radius:6px; padding:8px 12px; margin:10px 0; }
.problems { background:#fdecea; border:1px solid #f5b7b1; border-radius:6px; padding:8px 12px; margin:10px 0; font-size:12px; }
.legend span { margin-right:14px; } .sw { display:inline-block; width:12px; height:12px; border-radius:2px; vertical-align:-1px; margin-right:4px; }
code { background:#eef1f5; padding:1px 4px; border-radius:3px; }
footer { color:var(--muted); font-size:12px; margin-top:40px; }
"""


def esc(value: Any) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def fmt(value: Any, digits: int = 3) -> str:
    """Numbers for display: ints as is, floats with ``digits`` significant digits, NaN/None '–'."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        if value.is_integer() and abs(value) < 1e9:
            return f"{int(value):,}"
        return f"{value:.{digits}g}"
    try:  # numpy scalars
        import numpy as np

        if isinstance(value, np.integer):
            return f"{int(value):,}"
        if isinstance(value, np.floating):
            return fmt(float(value), digits)
    except ImportError:  # pragma: no cover
        pass
    return str(value)


def pct(value: float | None, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{100.0 * value:.{digits}f} %"


def page(section: str, title: str, body: str, generated: str) -> str:
    """A whole page: header with navigation (``section`` highlighted), ``body``, footer."""
    active = ' class="active"'
    nav = "".join(f'<a href="{k}.html"{active if k == section else ""}>{esc(v)}</a>' for k, v in SECTIONS)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(title)} · signscale dashboard</title><style>{CSS}</style></head><body>"
            f"<header><span class=\"brand\">signscale · data quality</span><nav>{nav}</nav></header>"
            f"<main><h1>{esc(title)}</h1>{body}"
            f"<footer>Generated {esc(generated)} by <code>signscale dashboard</code>.</footer></main></body></html>\n")


def table(columns: Sequence[str], rows: Iterable[Sequence[Any]], numeric: Sequence[bool] | None = None,
          raw: Sequence[bool] | None = None, scroll: bool = False) -> str:
    """An HTML table; cells are escaped unless ``raw[i]`` (already HTML)."""
    num = list(numeric) if numeric is not None else [False] * len(columns)
    rw = list(raw) if raw is not None else [False] * len(columns)
    head = "".join(f"<th>{esc(c)}</th>" for c in columns)
    body = []
    for r in rows:
        cells = []
        for i, v in enumerate(r):
            text = v if rw[i] else esc(fmt(v) if num[i] else v)
            cells.append(f'<td class="n">{text}</td>' if num[i] else f"<td>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    t = f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
    return f'<div class="scroll">{t}</div>' if scroll else t


def figure(src: str, caption: str, alt: str | None = None, width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return (f'<figure><img src="{esc(src)}" alt="{esc(alt or caption)}"{w} loading="eager">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def card(label: str, value: str, sub: str = "", href: str | None = None, tone: str = "") -> str:
    cls = f"card {tone}".strip()
    inner = f'<div class="k">{esc(label)}</div><div class="v">{esc(value)}</div>' + \
            (f'<div class="s">{esc(sub)}</div>' if sub else "")
    return f'<a class="{cls}" href="{esc(href)}">{inner}</a>' if href else f'<div class="{cls}">{inner}</div>'


def note(text_html: str) -> str:
    return f'<div class="note">{text_html}</div>'


def problems(lines: Sequence[str], limit: int = 30) -> str:
    if not lines:
        return ""
    items = "".join(f"<li>{esc(x)}</li>" for x in lines[:limit])
    more = f"<li>… {len(lines) - limit} more</li>" if len(lines) > limit else ""
    return f'<div class="problems"><b>Input problems</b><ul>{items}{more}</ul></div>'


def thumb(src: str | None, title: str, detail_html: str, alt: str) -> str:
    img = f'<img src="{esc(src)}" alt="{esc(alt)}">' if src else '<div class="muted">(image not available)</div>'
    return f'<div class="thumb">{img}<div class="t">{esc(title)}</div><div class="d">{detail_html}</div></div>'


def legend(items: Sequence[tuple[str, str]]) -> str:
    return '<p class="legend">' + "".join(f'<span><i class="sw" style="background:{c}"></i>{esc(t)}</span>'
                                          for t, c in items) + "</p>"
