"""Board layouts of Japanese guide signs in millimetres, and their rasterisation to a texture.

A :class:`BoardLayout` is a list of drawing :class:`Shape` objects and of annotated
:class:`LayoutPart` objects, all in **board millimetres**: origin at the board's top-left
corner, x to the right, y down, the board spanning ``[0, width_mm] × [0, height_mm]``.

Sizes come from the parts catalog (:func:`part_sizes`) for the board's road class and
character height H, so every reference part's true size is known:

* ``arrow``: every stroke of an arrow glyph (stem, crossing bar, turn) is exactly
  ``shaft_width_mm`` wide; the head is 2.0–2.7 × that wide and 1.3–1.9 × long. The part box
  is the axis-aligned bounding box of the whole glyph; ``kind`` is ``straight``, ``turn``,
  ``crossroad`` or ``t_junction`` (``direction`` up/left/right for straight and turn).
* ``route_shield``: national route = blue inverted rounded triangle, prefectural route =
  blue hexagon (flat top and bottom, pointed sides); both with a white rim, whose outer
  bounding box is exactly ``shield_width_mm × shield_height_mm``.
* ``text_line``: Japanese names are drawn in a character frame exactly H high (the em box of
  IPAGothic; the ink lies inside it); the romaji line below is a ``text_line`` whose box runs
  from the capital height to the baseline and is exactly H/2 high (descenders of g, j, p, y
  reach below the box by up to 0.27 × H/2). Lines may be condensed horizontally (長体) to fit;
  the box width is the condensed line width.
* ``sub_panel``: rectangular expressway sub-panels (white ground, green text, or a green
  panel framed by a white line); the box is the panel rectangle.

Borders: an outer rim in the ground colour and a white border line, each ≥ H/20 (Ayase
rule), white dividers of the border-line width between rows.
"""

from __future__ import annotations

import colorsys
import functools
import math
from dataclasses import dataclass, field
from typing import Any, Iterable

import cv2
import numpy as np

from . import fonts
from .names import EXPRESSWAYS, PANEL_TEXTS, PLACES, PREFECTURES
from .raster import polygon_coverage

#: Fallback ratios to H when the parts catalog has no row (paper §3.1 values: general H300 →
#: arrow 150 mm, shield 400 mm; expressway H500 → arrow 180 mm, shield 500 mm).
FALLBACK_RATIOS: dict[tuple[str, str], float] = {
    ("general", "shaft_width"): 0.5, ("expressway", "shaft_width"): 0.36,
    ("general", "shield_width"): 4 / 3, ("general", "shield_height"): 4 / 3,
    ("expressway", "shield_width"): 1.0, ("expressway", "shield_height"): 1.0,
    ("general", "border"): 1 / 20, ("expressway", "border"): 1 / 20,
    ("general", "rim"): 1 / 20, ("expressway", "rim"): 1 / 20,
}
#: Which (part, dimension) pairs of the parts catalog give each size, in order of preference.
_CATALOG_KEYS: dict[str, tuple[tuple[str, str], ...]] = {
    "shaft_width": (("arrow", "shaft_width"), ("arrow", "stroke_width"), ("arrow", "width")),
    "shield_width": (("route_shield", "width"),),
    "shield_height": (("route_shield", "height"),),
    "border": (("border", "line_width"), ("border", "width")),
    "rim": (("border", "rim_width"), ("border", "line_width")),
}

BLUE_BGR = (156, 79, 29)    # #1d4f9c
GREEN_BGR = (79, 125, 10)   # #0a7d4f
WHITE_BGR = (245, 245, 245)


class LayoutError(ValueError):
    """A board cannot carry any content (names the board size and character height)."""


@dataclass(frozen=True)
class PartSizes:
    """Standard part sizes (mm) of one road class and size class, with their provenance.

    ``sources`` maps ``shaft_width`` / ``shield_width`` / ``shield_height`` / ``border`` to
    ``catalog:<row id>`` or ``ratio:<r>×H`` (fallback when the catalog has no row).
    """

    road_class: str
    size_class: str
    char_height_mm: float
    shaft_width_mm: float
    shield_width_mm: float
    shield_height_mm: float
    border_mm: float
    rim_mm: float
    sources: dict[str, str] = field(default_factory=dict)


def _rows(parts: Any) -> list[dict[str, Any]]:
    if parts is None:
        return []
    if hasattr(parts, "to_pylist"):
        return parts.to_pylist()
    return list(parts)


def part_sizes(parts: Any, road_class: str, char_height_mm: float) -> PartSizes:
    """Look up the standard sizes for ``road_class`` and character height H in the parts catalog.

    Args:
        parts: the parts catalog (pyarrow Table of schema ``parts_catalog`` or its row dicts).
        road_class: ``general`` or ``expressway``.
        char_height_mm: H of the board (the design record's ``char_height_mm``).

    Rows match on ``road_class`` and ``char_height_mm`` (±0.5 mm). A size without a matching
    row falls back to :data:`FALLBACK_RATIOS` × H, recorded in ``sources``.
    """
    if road_class not in ("general", "expressway"):
        raise ValueError(f"unknown road class {road_class!r} (expected general or expressway)")
    if not (char_height_mm and char_height_mm > 0):
        raise ValueError(f"character height must be positive, got {char_height_mm!r}")
    rows = [r for r in _rows(parts) if r.get("road_class") == road_class
            and abs(float(r.get("char_height_mm") or 0) - char_height_mm) < 0.5]
    size_class = next((str(r["size_class"]) for r in rows if r.get("size_class")), f"H{int(round(char_height_mm))}")
    values: dict[str, float] = {}
    sources: dict[str, str] = {}
    for name, keys in _CATALOG_KEYS.items():
        for part, dim in keys:
            hit = next((r for r in rows if r.get("part") == part and r.get("dimension") == dim), None)
            if hit is not None and hit.get("value_mm"):
                values[name] = float(hit["value_mm"])
                sources[name] = f"catalog:{hit.get('id')}"
                break
        else:
            ratio = FALLBACK_RATIOS[(road_class, name)]
            values[name] = ratio * char_height_mm
            sources[name] = f"ratio:{ratio:.4g}×H"
    return PartSizes(road_class, size_class, float(char_height_mm), values["shaft_width"],
                     values["shield_width"], values["shield_height"], values["border"], values["rim"], sources)


@dataclass
class Shape:
    """One drawing primitive in board mm.

    ``kind`` ``poly``: ``polys`` filled with palette colour ``colour`` (even-odd rule not used:
    every polygon is filled). ``kind`` ``text``: ``text`` drawn with font ``font``
    (``kanji`` | ``latin``) in ``box`` (x1, y1, x2, y2): kanji box = character frame (em),
    latin box = capital height .. baseline.
    """

    kind: str
    colour: str
    polys: list[np.ndarray] = field(default_factory=list)
    text: str = ""
    font: str = "kanji"
    box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    bold: float = 0.03


@dataclass
class LayoutPart:
    """An annotated board part: class, box in board mm, attributes, arrow stroke width."""

    part: str
    box: tuple[float, float, float, float]
    attributes: dict[str, Any] = field(default_factory=dict)
    stroke_mm: float | None = None

    @property
    def width_mm(self) -> float: return self.box[2] - self.box[0]
    @property
    def height_mm(self) -> float: return self.box[3] - self.box[1]


@dataclass
class BoardLayout:
    """A board's content (see the module docstring for the coordinate frame)."""

    width_mm: float
    height_mm: float
    road_class: str
    template: str
    sizes: PartSizes
    palette: dict[str, tuple[int, int, int]]
    shapes: list[Shape] = field(default_factory=list)
    parts: list[LayoutPart] = field(default_factory=list)


# ---------------------------------------------------------------- font metrics
@functools.lru_cache(maxsize=None)
def _metrics(font: str) -> tuple[float, float]:
    """(baseline offset below the em top, capital height) as fractions of the em."""
    path = str(fonts.kanji_font_path() if font == "kanji" else fonts.latin_font_path())
    f = fonts.pil_font(path, 200)
    asc, desc = f.getmetrics()
    cap = -f.getbbox("H", anchor="ls")[1] / 200.0
    return asc / (asc + desc), cap


@functools.lru_cache(maxsize=4096)
def _advance_em(text: str, font: str) -> float:
    path = str(fonts.kanji_font_path() if font == "kanji" else fonts.latin_font_path())
    return fonts.pil_font(path, 200).getlength(text) / 200.0


def _font_path(font: str) -> str:
    return str(fonts.kanji_font_path() if font == "kanji" else fonts.latin_font_path())


# ---------------------------------------------------------------- geometry helpers
Box = tuple[float, float, float, float]


def _overlaps(a: Box, b: Box, gap: float = 0.0) -> bool:
    return not (a[2] + gap <= b[0] or b[2] + gap <= a[0] or a[3] + gap <= b[1] or b[3] + gap <= a[1])


def _rect(x1: float, y1: float, x2: float, y2: float) -> np.ndarray:
    return np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=float)


def _bbox(polys: Iterable[np.ndarray]) -> Box:
    p = np.vstack(list(polys))
    return float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max())


def _rotate(polys: list[np.ndarray], centre: tuple[float, float], quarter_turns: int) -> list[np.ndarray]:
    """Rotate polygons by 90° steps (clockwise on screen) about ``centre``."""
    out = []
    cx, cy = centre
    for p in polys:
        q = p - (cx, cy)
        for _ in range(quarter_turns % 4):
            q = np.column_stack([-q[:, 1], q[:, 0]])
        out.append(q + (cx, cy))
    return out


def arrow_polys(kind: str, box: Box, stroke: float, head_w: float, head_l: float,
                bar_frac: float = 0.5, turn_dir: str = "right") -> list[np.ndarray]:
    """Polygons of an arrow glyph pointing up, filling ``box`` (x1, y1, x2, y2) mm.

    ``straight``: a stem of width ``stroke`` from the box bottom to a head at the top.
    ``turn``: stem up to ``bar_frac`` of the height, then a horizontal stroke to the
    ``turn_dir`` box edge ending in a head. ``crossroad``: stem to a top head plus a crossing
    bar at ``bar_frac`` with heads at both side edges. ``t_junction``: as crossroad without
    the straight continuation. Every stroke is exactly ``stroke`` wide.
    """
    x1, y1, x2, y2 = box
    s = stroke
    if kind == "straight":
        cx = (x1 + x2) / 2
        return [_rect(cx - s / 2, y1 + head_l, cx + s / 2, y2),
                np.array([[cx - head_w / 2, y1 + head_l], [cx, y1], [cx + head_w / 2, y1 + head_l]])]
    yb = y1 + bar_frac * (y2 - y1)
    polys: list[np.ndarray] = []
    if kind == "turn":
        if turn_dir == "right":
            cx = x1 + head_w / 2
            polys.append(_rect(cx - s / 2, yb - s / 2, cx + s / 2, y2))
            polys.append(_rect(cx - s / 2, yb - s / 2, x2 - head_l, yb + s / 2))
            polys.append(np.array([[x2 - head_l, yb - head_w / 2], [x2, yb], [x2 - head_l, yb + head_w / 2]]))
        else:
            cx = x2 - head_w / 2
            polys.append(_rect(cx - s / 2, yb - s / 2, cx + s / 2, y2))
            polys.append(_rect(x1 + head_l, yb - s / 2, cx + s / 2, yb + s / 2))
            polys.append(np.array([[x1 + head_l, yb - head_w / 2], [x1, yb], [x1 + head_l, yb + head_w / 2]]))
        return polys
    cx = (x1 + x2) / 2
    if kind == "crossroad":
        polys.append(_rect(cx - s / 2, y1 + head_l, cx + s / 2, y2))
        polys.append(np.array([[cx - head_w / 2, y1 + head_l], [cx, y1], [cx + head_w / 2, y1 + head_l]]))
    elif kind == "t_junction":
        polys.append(_rect(cx - s / 2, yb - s / 2, cx + s / 2, y2))
    else:
        raise ValueError(f"unknown arrow kind {kind!r}")
    polys.append(_rect(x1 + head_l, yb - s / 2, x2 - head_l, yb + s / 2))
    polys.append(np.array([[x1 + head_l, yb - head_w / 2], [x1, yb], [x1 + head_l, yb + head_w / 2]]))
    polys.append(np.array([[x2 - head_l, yb - head_w / 2], [x2, yb], [x2 - head_l, yb + head_w / 2]]))
    return polys


def _rounded_triangle(n_arc: int = 10) -> np.ndarray:
    """Unit inverted rounded triangle (おにぎり) fitted to [0, 1]²."""
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.95]])
    r = 0.2
    centre = corners.mean(axis=0)
    inner = centre + (corners - centre) * 0.62
    pts = []
    for i, c in enumerate(inner):
        a_prev = inner[i - 1] - c
        a_next = inner[(i + 1) % 3] - c
        # outward normals of the two edges meeting at c
        n1 = np.array([a_prev[1], -a_prev[0]]); n1 /= np.linalg.norm(n1)
        n2 = np.array([-a_next[1], a_next[0]]); n2 /= np.linalg.norm(n2)
        if np.dot(n1, c - centre) < 0: n1 = -n1
        if np.dot(n2, c - centre) < 0: n2 = -n2
        t1, t2 = math.atan2(n1[1], n1[0]), math.atan2(n2[1], n2[0])
        if t2 < t1: t2 += 2 * math.pi
        if t2 - t1 > math.pi: t1, t2 = t2, t1 + 2 * math.pi
        for t in np.linspace(t1, t2, n_arc):
            pts.append(c + r * np.array([math.cos(t), math.sin(t)]))
    p = np.array(pts)
    p -= p.min(axis=0)
    return p / p.max(axis=0)


_ONIGIRI = _rounded_triangle()
_HEXAGON = np.array([[0.22, 0.0], [0.78, 0.0], [1.0, 0.5], [0.78, 1.0], [0.22, 1.0], [0.0, 0.5]])


def _shield_shapes(kind: str, box: Box, number: str, pref: tuple[str, str]) -> list[Shape]:
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    unit = _ONIGIRI if kind == "national" else _HEXAGON
    outer = unit * (w, h) + (x1, y1)
    rim = 0.07 * min(w, h)
    c = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
    inner = c + (outer - c) * ((min(w, h) - 2 * rim) / min(w, h))
    shapes = [Shape("poly", "white", [outer]), Shape("poly", "shield", [inner])]
    if kind == "national":
        top, num, bottom = "国道", number, "ROUTE"
        rows = ((top, "kanji", 0.10, 0.14), (num, "latin", 0.30, 0.28), (bottom, "latin", 0.70, 0.08))
    else:
        top, num, bottom = pref[1], number, pref[0]
        rows = ((top, "kanji", 0.12, 0.14), (num, "latin", 0.36, 0.26), (bottom, "kanji", 0.72, 0.13))
    for text, font, ytop, hfrac in rows:
        th = hfrac * h
        if font == "kanji":
            width = _advance_em(text, "kanji") * th
            max_w = (0.5 if kind == "national" and text == top else 0.62) * w
            cond = min(1.0, max_w / width)
            width *= cond
            tb = (c[0] - width / 2, y1 + ytop * h, c[0] + width / 2, y1 + ytop * h + th)
        else:
            base, cap = _metrics("latin")
            width = _advance_em(text, "latin") * th / cap
            max_w = 0.6 * w if kind == "national" else 0.5 * w
            cond = min(1.0, max_w / width)
            width *= cond
            tb = (c[0] - width / 2, y1 + ytop * h, c[0] + width / 2, y1 + ytop * h + th)
        shapes.append(Shape("text", "white", text=text, font=font, box=tb, bold=0.04))
    return shapes


# ---------------------------------------------------------------- palette
def _jitter_colour(bgr: tuple[int, int, int], rng: np.random.Generator, hue: float, sv: float,
                   fade: float) -> tuple[int, int, int]:
    b, g, r = (v / 255 for v in bgr)
    hh, ss, vv = colorsys.rgb_to_hsv(r, g, b)
    hh = (hh + rng.uniform(-hue, hue) * 0.15) % 1.0
    ss = float(np.clip(ss * (1 + rng.uniform(-sv, sv)) * (1 - fade), 0, 1))
    vv = float(np.clip(vv * (1 + rng.uniform(-sv, sv)) + fade * 0.25, 0, 1))
    r, g, b = colorsys.hsv_to_rgb(hh, ss, vv)
    return int(round(b * 255)), int(round(g * 255)), int(round(r * 255))


def make_palette(road_class: str, rng: np.random.Generator, hue: float = 0.06, sv: float = 0.12,
                 fade: float = 0.0) -> dict[str, tuple[int, int, int]]:
    """Colours (BGR) of one board: ground, white, shield blue, panel ground and text."""
    ground = BLUE_BGR if road_class == "general" else GREEN_BGR
    white = int(rng.uniform(228, 252))
    wt = (white + int(rng.integers(-4, 5)), white + int(rng.integers(-4, 5)), white)
    pal = {"ground": _jitter_colour(ground, rng, hue, sv, fade),
           "white": tuple(int(np.clip(v, 0, 255)) for v in wt),
           "shield": _jitter_colour(BLUE_BGR, rng, hue, sv, fade)}
    pal["panel"] = pal["white"]
    pal["panel_text"] = pal["ground"]
    return pal  # type: ignore[return-value]


# ---------------------------------------------------------------- layout construction
class _Builder:
    def __init__(self, w: float, h: float, sizes: PartSizes, rng: np.random.Generator,
                 condense: tuple[float, float]):
        self.w, self.h, self.sz, self.rng = w, h, sizes, rng
        self.H = sizes.char_height_mm
        self.condense = condense
        self.shapes: list[Shape] = []
        self.parts: list[LayoutPart] = []
        self.used: list[Box] = []
        self.bold = float(rng.uniform(0.02, 0.05))
        self.rim = sizes.rim_mm * float(rng.uniform(1.0, 1.6))
        self.line = sizes.border_mm * float(rng.uniform(1.0, 1.4))
        pad = self.rim + self.line + self.H * float(rng.uniform(0.3, 0.45))
        self.inner: Box = (pad, pad, w - pad, h - pad)

    # text blocks ---------------------------------------------------------
    def block_height(self, romaji: bool = True) -> float:
        H = self.H
        return H + (0.15 * H + 0.5 * H + 0.14 * H if romaji else 0.0)

    def text_block(self, kanji: str, romaji: str | None, region: Box, align: str = "center",
                   colour: str = "white", valign: str = "top") -> Box | None:
        """Place a kanji line (H) and a romaji line (H/2) inside ``region``; None if it cannot fit."""
        H = self.H
        x1, y1, x2, y2 = region
        bh = self.block_height(romaji is not None)
        if y2 - y1 < bh - 1e-6 or x2 <= x1:
            return None
        max_w = x2 - x1
        lo = self.condense[0]
        kw = _advance_em(kanji, "kanji") * H
        ck = min(1.0, float(self.rng.uniform(max(lo, 0.8), 1.0)))
        if kw * ck > max_w:
            ck = max_w / kw
        if ck < lo:
            return None
        kw *= ck
        lw, cl = 0.0, 1.0
        if romaji is not None:
            _, cap = _metrics("latin")
            lw = _advance_em(romaji, "latin") * (0.5 * H) / cap
            cl = min(1.0, float(self.rng.uniform(0.85, 1.0)))
            if lw * cl > max_w:
                cl = max_w / lw
            if cl < lo:
                return None
            lw *= cl
        bw = max(kw, lw)
        if align == "left":
            bx = x1
        elif align == "right":
            bx = x2 - bw
        else:
            bx = (x1 + x2) / 2 - bw / 2
        by = y1 if valign == "top" else (y2 - bh if valign == "bottom" else (y1 + y2) / 2 - bh / 2)
        kx = bx + (bw - kw) / 2
        kbox = (kx, by, kx + kw, by + H)
        self.shapes.append(Shape("text", colour, text=kanji, font="kanji", box=kbox, bold=self.bold))
        self.parts.append(LayoutPart("text_line", kbox, {"script": "kanji", "text": kanji}))
        if romaji is not None:
            lx = bx + (bw - lw) / 2
            ly = by + H + 0.15 * H
            lbox = (lx, ly, lx + lw, ly + 0.5 * H)
            self.shapes.append(Shape("text", colour, text=romaji, font="latin", box=lbox, bold=self.bold * 0.8))
            self.parts.append(LayoutPart("text_line", lbox, {"script": "latin", "text": romaji}))
        blk = (bx, by, bx + bw, by + bh)
        self.used.append(blk)
        return blk

    def place_text(self, region: Box, align: str = "center", valign: str = "top", romaji: bool = True,
                   colour: str = "white", names=PLACES, tries: int = 6) -> Box | None:
        for _ in range(tries):
            k, r = names[int(self.rng.integers(len(names)))]
            got = self.text_block(k, r if romaji else None, region, align, colour, valign)
            if got is not None:
                return got
        return None

    # arrows and shields --------------------------------------------------
    def head(self) -> tuple[float, float]:
        s = self.sz.shaft_width_mm
        return s * float(self.rng.uniform(2.0, 2.7)), s * float(self.rng.uniform(1.3, 1.9))

    def arrow(self, kind: str, box: Box, direction: str = "up", bar_frac: float = 0.5,
              head: tuple[float, float] | None = None) -> None:
        s = self.sz.shaft_width_mm
        hw, hl = head or self.head()
        if kind == "straight" and direction in ("left", "right"):
            x1, y1, x2, y2 = box
            cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
            L, W_ = x2 - x1, y2 - y1  # box is landscape: rotate an upright arrow of size W_ × L
            up = arrow_polys("straight", (cx - W_ / 2, cy - L / 2, cx + W_ / 2, cy + L / 2), s, hw, hl)
            polys = _rotate(up, (cx, cy), 1 if direction == "right" else 3)
        else:
            polys = arrow_polys(kind, box, s, hw, hl, bar_frac, direction)
        bb = _bbox(polys)
        self.shapes.append(Shape("poly", "white", polys))
        attrs = {"kind": kind}
        if kind in ("straight", "turn"):
            attrs["direction"] = direction
        self.parts.append(LayoutPart("arrow", bb, attrs, stroke_mm=s))
        self.used.append(bb)

    def shield(self, x: float, y: float) -> Box:
        w, h = self.sz.shield_width_mm, self.sz.shield_height_mm
        kind = "national" if self.rng.random() < 0.6 else "prefectural"
        number = str(int(self.rng.choice([1, 4, 6, 14, 15, 16, 17, 20, 122, 246, 254, 298, 357, 411, 463])) if kind == "national"
                     else int(self.rng.integers(2, 480)))
        pref = PREFECTURES[int(self.rng.integers(len(PREFECTURES)))]
        box = (x, y, x + w, y + h)
        self.shapes.extend(_shield_shapes(kind, box, number, pref))
        self.parts.append(LayoutPart("route_shield", box, {"kind": kind, "number": number}))
        self.used.append(box)
        return box

    def free(self, box: Box, gap: float = 0.0) -> bool:
        x1, y1, x2, y2 = self.inner
        if box[0] < x1 - 1e-6 or box[1] < y1 - 1e-6 or box[2] > x2 + 1e-6 or box[3] > y2 + 1e-6:
            return False
        return not any(_overlaps(box, u, gap) for u in self.used)

    def try_shield_near(self, candidates: list[tuple[float, float]]) -> Box | None:
        gap = 0.15 * self.H
        for x, y in candidates:
            box = (x, y, x + self.sz.shield_width_mm, y + self.sz.shield_height_mm)
            if self.free(box, gap):
                return self.shield(x, y)
        return None

    def divider(self, y: float, x1: float | None = None, x2: float | None = None) -> None:
        x1 = self.rim if x1 is None else x1
        x2 = self.w - self.rim if x2 is None else x2
        self.shapes.append(Shape("poly", "white", [_rect(x1, y - self.line / 2, x2, y + self.line / 2)]))

    def frame_shapes(self) -> list[Shape]:
        r, l = self.rim, self.line
        outer = _rect(r, r, self.w - r, self.h - r)
        inner = _rect(r + l, r + l, self.w - r - l, self.h - r - l)
        return [Shape("poly", "ground", [_rect(0, 0, self.w, self.h)]),
                Shape("poly", "white", [outer]), Shape("poly", "ground", [inner])]


def _tpl_crossroad(b: _Builder) -> bool:
    """108-series diagram: straight destination on top, crossing road with side destinations."""
    H, s = b.H, b.sz.shaft_width_mm
    x1, y1, x2, y2 = b.inner
    if x2 - x1 < 7 * H or y2 - y1 < 4.5 * H:
        return False
    kind = str(b.rng.choice(["crossroad", "crossroad", "t_junction", "turn"]))
    turn_dir = "right" if b.rng.random() < 0.5 else "left"
    gap = 0.25 * H
    top_blk = None
    if kind == "crossroad":
        top_blk = b.place_text((x1 + 0.18 * (x2 - x1), y1, x2 - 0.18 * (x2 - x1), y2))
        if top_blk is None:
            return False
    hw, hl = b.head()
    ay1 = (top_blk[3] + gap) if top_blk else y1 + 1.9 * H
    cx = (x1 + x2) / 2 + float(b.rng.uniform(-0.06, 0.06)) * (x2 - x1)
    half = min(cx - x1, x2 - cx)
    span = half * float(b.rng.uniform(0.75, 1.0))
    if kind == "turn":
        ax = (cx - hw / 2, ay1, cx - hw / 2 + span, y2) if turn_dir == "right" else (cx + hw / 2 - span, ay1, cx + hw / 2, y2)
    else:
        ax = (cx - span, ay1, cx + span, y2)
    if ax[3] - ax[1] < 2.5 * H:
        return False
    bar_frac = float(b.rng.uniform(0.3, 0.55)) if kind != "t_junction" else float(b.rng.uniform(0.15, 0.4))
    # temporarily note the arrow so text avoids it; arrow bbox recomputed by arrow()
    b.arrow(kind, ax, turn_dir, bar_frac, (hw, hl))
    yb = ax[1] + bar_frac * (ax[3] - ax[1])
    sides = ["left", "right"] if kind != "turn" else [turn_dir]
    for side in sides:
        if side == "left":
            below = (x1, yb + s / 2 + gap, cx - max(s, hw) / 2 - gap, y2)
            above = (x1, ay1, cx - max(s, hw) / 2 - gap, yb - s / 2 - gap)
            align = "left"
        else:
            below = (cx + max(s, hw) / 2 + gap, yb + s / 2 + gap, x2, y2)
            above = (cx + max(s, hw) / 2 + gap, ay1, x2, yb - s / 2 - gap)
            align = "right"
        order = [below, above] if b.rng.random() < 0.6 else [above, below]
        for reg in order:
            if b.place_text(reg, align=align, valign="top" if reg is below else "bottom") is not None:
                break
    if b.rng.random() < 0.65:
        sw, sh = b.sz.shield_width_mm, b.sz.shield_height_mm
        cands = [(cx + max(s, hw) / 2 + gap, yb - s / 2 - gap - sh), (cx - max(s, hw) / 2 - gap - sw, yb - s / 2 - gap - sh),
                 (cx + max(s, hw) / 2 + gap, yb + s / 2 + gap), (cx - max(s, hw) / 2 - gap - sw, yb + s / 2 + gap)]
        if top_blk:
            cands += [(top_blk[2] + gap, top_blk[1]), (top_blk[0] - gap - sw, top_blk[1])]
        b.rng.shuffle(cands)
        b.try_shield_near([tuple(c) for c in cands])
    return True


def _tpl_direction(b: _Builder, max_rows: int = 3) -> bool:
    """105-series style: rows of (arrow, destination, optional shield) separated by dividers."""
    H, s = b.H, b.sz.shaft_width_mm
    x1, y1, x2, y2 = b.inner
    bh = b.block_height()
    row_h = max(bh, b.sz.shield_height_mm if b.rng.random() < 0.5 else bh)
    rgap = 0.5 * H + b.line
    n = int(min(max_rows, (y2 - y1 + rgap) // (row_h + rgap)))
    if n < 1 or x2 - x1 < 3.5 * H:
        return False
    n = int(b.rng.integers(1, n + 1))
    total = n * row_h + (n - 1) * rgap
    y = y1 + (y2 - y1 - total) / 2
    hw, hl = b.head()
    side = "left" if b.rng.random() < 0.7 else "right"
    for i in range(n):
        ry1, ry2 = y, y + row_h
        direction = str(b.rng.choice(["up", "left", "right"]))
        if direction == "up":
            aw, ah = hw, row_h
        else:
            aw, ah = min(2.2 * row_h, 0.3 * (x2 - x1)), hw
        if aw > 0.45 * (x2 - x1):
            return False
        ax1 = x1 if side == "left" else x2 - aw
        ay1 = ry1 + (row_h - ah) / 2
        b.arrow("straight", (ax1, ay1, ax1 + aw, ay1 + ah), direction, head=(hw, hl))
        tx1, tx2 = (ax1 + aw + 0.4 * H, x2) if side == "left" else (x1, ax1 - 0.4 * H)
        if b.rng.random() < 0.35:
            sw = b.sz.shield_width_mm
            if tx2 - tx1 > sw + 3 * H and b.sz.shield_height_mm <= row_h + 1e-6:
                sx = tx2 - sw if side == "left" else tx1
                b.shield(sx, ry1 + (row_h - b.sz.shield_height_mm) / 2)
                if side == "left":
                    tx2 = sx - 0.3 * H
                else:
                    tx1 = sx + sw + 0.3 * H
        b.place_text((tx1, ry1, tx2, ry2), align="center", valign="center")
        y = ry2 + rgap
        if i < n - 1:
            b.divider(ry2 + rgap / 2)
    return True


def _tpl_expressway(b: _Builder) -> bool:
    """Expressway direction board: optional route-name band, destination rows, a sub-panel."""
    H = b.H
    x1, y1, x2, y2 = b.inner
    bh = b.block_height()
    panel_h = bh + 0.6 * H
    if y2 - y1 < bh + panel_h + 0.8 * H or x2 - x1 < 4 * H:
        return _tpl_direction(b, 2)
    k, r = PANEL_TEXTS[int(b.rng.integers(len(PANEL_TEXTS)))]
    where = str(b.rng.choice(["bottom", "top", "right"]))
    if where == "right" and x2 - x1 > 9 * H:
        pw = min(max(_advance_em(k, "kanji") * H, 3 * H) + 0.8 * H, 0.4 * (x2 - x1))
        pbox = (x2 - pw, y1, x2, y2)
        rest = (x1, y1, x2 - pw - 0.5 * H, y2)
        div = ("v", x2 - pw - 0.25 * H)
    elif where == "top":
        pbox = (x1, y1, x2, y1 + panel_h)
        rest = (x1, y1 + panel_h + 0.5 * H, x2, y2)
        div = ("h", y1 + panel_h + 0.25 * H)
    else:
        pbox = (x1, y2 - panel_h, x2, y2)
        rest = (x1, y1, x2, y2 - panel_h - 0.5 * H)
        div = ("h", y2 - panel_h - 0.25 * H)
    white_panel = b.rng.random() < 0.6
    px1, py1, px2, py2 = pbox
    if white_panel:
        b.shapes.append(Shape("poly", "panel", [_rect(*pbox)]))
        colour = "panel_text"
    else:
        l = b.line
        b.shapes.append(Shape("poly", "white", [_rect(*pbox)]))
        b.shapes.append(Shape("poly", "ground", [_rect(px1 + l, py1 + l, px2 - l, py2 - l)]))
        colour = "white"
        if div[0] == "h":
            pass
    b.parts.append(LayoutPart("sub_panel", pbox, {"kind": "exit" if "EXIT" in r else "info",
                                                  "ground": "white" if white_panel else "green"}))
    b.used.append(pbox)
    pad = 0.3 * H
    ok = b.text_block(k, r, (px1 + pad, py1 + pad, px2 - pad, py2 - pad), "center", colour, "center")
    if ok is None:
        b.place_text((px1 + pad, py1 + pad, px2 - pad, py2 - pad), valign="center", colour=colour, names=PANEL_TEXTS)
    # destination area
    sub = _Builder.__new__(_Builder)
    sub.__dict__.update(b.__dict__)
    sub.inner = rest
    names = EXPRESSWAYS if b.rng.random() < 0.3 else PLACES
    rx1, ry1, rx2, ry2 = rest
    hw, hl = b.head()
    aw = hw
    if ry2 - ry1 >= bh and rx2 - rx1 > aw + 3 * H:
        arrow_left = b.rng.random() < 0.5
        ax1 = rx1 if arrow_left else rx2 - aw
        b.arrow("straight", (ax1, ry1, ax1 + aw, ry2), "up", head=(hw, hl))
        tx1, tx2 = (ax1 + aw + 0.5 * H, rx2) if arrow_left else (rx1, ax1 - 0.5 * H)
        if b.rng.random() < 0.5 and tx2 - tx1 > b.sz.shield_width_mm + 3 * H and ry2 - ry1 >= b.sz.shield_height_mm:
            sx = tx1
            b.shield(sx, ry1 + (ry2 - ry1 - b.sz.shield_height_mm) / 2)
            tx1 = sx + b.sz.shield_width_mm + 0.4 * H
        nrows = 2 if (ry2 - ry1) >= 2 * bh + 0.4 * H and b.rng.random() < 0.5 else 1
        rh = (ry2 - ry1) / nrows
        for i in range(nrows):
            b.place_text((tx1, ry1 + i * rh, tx2, ry1 + (i + 1) * rh), valign="center", names=names)
    b.shapes.append(Shape("poly", "white", [_rect(div[1] - b.line / 2, b.rim, div[1] + b.line / 2, b.h - b.rim)]
                          if div[0] == "v" else [_rect(b.rim, div[1] - b.line / 2, b.w - b.rim, div[1] + b.line / 2)]))
    return True


def _tpl_columns(b: _Builder) -> bool:
    """Wide boards (gantry / advance): 2–3 destination columns split by vertical dividers."""
    H = b.H
    x1, y1, x2, y2 = b.inner
    bh = b.block_height()
    gap = 0.6 * H + b.line
    n_max = int(min(3, (x2 - x1 + gap) // (4.5 * H + gap)))
    if n_max < 2 or y2 - y1 < bh:
        return False
    n = int(b.rng.integers(2, n_max + 1))
    cw = (x2 - x1 - (n - 1) * gap) / n
    hw, hl = b.head()
    names = EXPRESSWAYS + PLACES if b.sz.road_class == "expressway" else PLACES
    for i in range(n):
        cx1 = x1 + i * (cw + gap)
        cx2 = cx1 + cw
        direction = "up"
        if i == 0 and b.rng.random() < 0.5:
            direction = "left"
        elif i == n - 1 and b.rng.random() < 0.5:
            direction = "right"
        if direction == "up":
            ah = min(y2 - y1, max(bh, 2.2 * hw))
            ax1 = cx1 if b.rng.random() < 0.5 else cx2 - hw
            ay1 = y1 + (y2 - y1 - ah) / 2
            b.arrow("straight", (ax1, ay1, ax1 + hw, ay1 + ah), "up", head=(hw, hl))
            tx1, tx2 = (ax1 + hw + 0.4 * H, cx2) if ax1 == cx1 else (cx1, ax1 - 0.4 * H)
            ty1, ty2 = y1, y2
        else:
            aw = min(0.7 * cw, 2.4 * bh)
            if y2 - y1 < hw + 0.4 * H + bh:
                return False
            ax1 = cx1 if direction == "left" else cx2 - aw
            b.arrow("straight", (ax1, y1, ax1 + aw, y1 + hw), direction, head=(hw, hl))
            tx1, tx2, ty1, ty2 = cx1, cx2, y1 + hw + 0.4 * H, y2
        nrows = 2 if ty2 - ty1 >= 2 * bh + 0.3 * H and b.rng.random() < 0.6 else 1
        rh = (ty2 - ty1) / nrows
        for j in range(nrows):
            b.place_text((tx1, ty1 + j * rh, tx2, ty1 + (j + 1) * rh), valign="center", names=names)
        if i < n - 1:
            xd = cx2 + gap / 2
            b.shapes.append(Shape("poly", "white", [_rect(xd - b.line / 2, b.rim, xd + b.line / 2, b.h - b.rim)]))
    if b.rng.random() < 0.5:
        sw, sh = b.sz.shield_width_mm, b.sz.shield_height_mm
        cands = [(x1 + k * (cw + gap) + 0.1 * H, y1) for k in range(n)] + \
                [(x1 + k * (cw + gap) + cw - sw - 0.1 * H, y2 - sh) for k in range(n)]
        b.rng.shuffle(cands)
        b.try_shield_near([tuple(c) for c in cands])
    return True


def _tpl_single(b: _Builder) -> bool:
    """Fallback: one destination (and an arrow beside it when there is room)."""
    H = b.H
    x1, y1, x2, y2 = b.inner
    hw, hl = b.head()
    if x2 - x1 > hw + 3 * H and y2 - y1 >= b.block_height():
        b.arrow("straight", (x1, y1, x1 + hw, y2), "up", head=(hw, hl))
        x1 = x1 + hw + 0.4 * H
    if b.place_text((x1, y1, x2, y2), valign="center", tries=12) is None:
        b.place_text((x1, y1, x2, y2), valign="center", romaji=False, tries=12)
    return bool(b.parts)


TEMPLATES = {"crossroad": _tpl_crossroad, "direction": _tpl_direction, "expressway": _tpl_expressway,
             "columns": _tpl_columns, "single": _tpl_single}


def make_layout(width_mm: float, height_mm: float, sizes: PartSizes, rng: np.random.Generator,
                condense: tuple[float, float] = (0.62, 1.0), palette: dict | None = None) -> BoardLayout:
    """Lay out a board of ``width_mm × height_mm`` for ``sizes`` (road class, H, part sizes).

    Templates are tried in a random order suited to the road class (general: crossroad
    diagram or direction rows; expressway: panel board or direction rows; boards wider than
    2 × their height: destination columns first); ``single`` is the last resort. A board too small even for that gets only its border (no parts).

    Raises:
        LayoutError: for a non-positive board size.
    """
    if not (width_mm > 0 and height_mm > 0):
        raise LayoutError(f"board size must be positive, got {width_mm} × {height_mm} mm")
    if sizes.road_class == "general":
        order = ["crossroad", "direction"] if rng.random() < 0.6 else ["direction", "crossroad"]
    else:
        order = ["expressway", "direction"] if rng.random() < 0.75 else ["direction", "expressway"]
    if width_mm > 2.0 * height_mm and rng.random() < 0.7:
        order.insert(0, "columns")
    order.append("single")
    b = None
    used = "empty"
    for name in order:
        b = _Builder(width_mm, height_mm, sizes, rng, condense)
        if TEMPLATES[name](b) and b.parts:
            used = name
            break
    assert b is not None
    if used == "empty":
        b = _Builder(width_mm, height_mm, sizes, rng, condense)
    pal = palette or make_palette(sizes.road_class, rng)
    shapes = b.frame_shapes() + b.shapes
    return BoardLayout(width_mm, height_mm, sizes.road_class, used, sizes, pal, shapes, b.parts)


# ---------------------------------------------------------------- rasterisation
_SHIFT = 4
_ONE = 1 << _SHIFT


def _fill(img: np.ndarray, polys: list[np.ndarray], colour, s: float, aa: bool = True, k: int = 4) -> None:
    """Fill polygons (board mm × ``s`` = texture px). ``aa``: exact-area anti-aliasing.

    Coverage by :func:`signscale.synth.raster.polygon_coverage` (``LINE_AA`` fills grew strokes
    by ~1.4 px), so the ink covers exactly the polygon's area.
    """
    h, w = img.shape[:2]
    for p in polys:  # one call per polygon: a multi-contour fillPoly leaves overlaps unfilled
        q = np.asarray(p, dtype=np.float64) * s - 0.5  # pixel-centre coordinates
        if not aa:
            pts = np.round(q * _ONE).astype(np.int32).reshape(1, -1, 2)
            cv2.fillPoly(img, pts, colour, cv2.LINE_8, _SHIFT)
            continue
        x0, y0 = max(int(np.floor(q[:, 0].min())) - 1, 0), max(int(np.floor(q[:, 1].min())) - 1, 0)
        x1, y1 = min(int(np.ceil(q[:, 0].max())) + 2, w), min(int(np.ceil(q[:, 1].max())) + 2, h)
        if x1 <= x0 or y1 <= y0:
            continue
        a = polygon_coverage(y1 - y0, x1 - x0, q - [x0, y0], k)
        region = img[y0:y1, x0:x1]
        col = np.asarray(colour, dtype=np.float32).reshape((1, 1, -1)) if region.ndim == 3 else float(colour)
        a3 = a[:, :, None] if region.ndim == 3 else a
        img[y0:y1, x0:x1] = np.clip(region.astype(np.float32) * (1 - a3) + col * a3 + 0.5, 0, 255).astype(img.dtype)


def _text_mask(text: str, font: str, em_px: float, bold: float) -> tuple[np.ndarray, float, float]:
    """Grey mask of ``text`` at em size ``em_px``; returns (mask, pen x, baseline y) in mask px."""
    from PIL import Image, ImageDraw

    size = max(2, int(round(em_px)))
    f = fonts.pil_font(_font_path(font), size)
    stroke = int(round(bold * size))
    l, t, r, btm = f.getbbox(text, anchor="ls", stroke_width=stroke)
    w, h = max(1, r - l), max(1, btm - t)
    im = Image.new("L", (w, h), 0)
    ImageDraw.Draw(im).text((-l, -t), text, font=f, fill=255, anchor="ls", stroke_width=stroke, stroke_fill=255)
    scale = em_px / size
    return np.asarray(im, dtype=np.float32) / 255.0, -l * scale, -t * scale


def _draw_text(img: np.ndarray, sh: Shape, colour, s: float) -> None:
    x1, y1, x2, y2 = sh.box
    base_frac, cap = _metrics(sh.font)
    if sh.font == "kanji":
        em = (y2 - y1) * s
        baseline = y1 * s + base_frac * em
    else:
        em = (y2 - y1) * s / cap
        baseline = y2 * s
    if em < 1.0:
        return
    mask, pen_x, base_y = _text_mask(sh.text, sh.font, em, sh.bold)
    size = max(2, int(round(em)))
    natural = _advance_em(sh.text, sh.font) * em
    cond = (x2 - x1) * s / natural if natural > 0 else 1.0
    sy = em / size
    new_w = max(1, int(round(mask.shape[1] * cond * sy)))
    new_h = max(1, int(round(mask.shape[0] * sy)))
    if (new_w, new_h) != (mask.shape[1], mask.shape[0]):
        mask = cv2.resize(mask, (new_w, new_h), interpolation=cv2.INTER_AREA)
    ox = x1 * s - pen_x * cond - 0.5
    oy = baseline - base_y - 0.5
    ix, iy = int(round(ox)), int(round(oy))
    H, W = img.shape[:2]
    mx1, my1 = max(0, -ix), max(0, -iy)
    mx2, my2 = min(mask.shape[1], W - ix), min(mask.shape[0], H - iy)
    if mx2 <= mx1 or my2 <= my1:
        return
    m = mask[my1:my2, mx1:mx2, None]
    roi = img[iy + my1:iy + my2, ix + mx1:ix + mx2]
    roi[:] = (roi * (1 - m) + np.asarray(colour, dtype=np.float32) * m).astype(np.uint8)


def rasterize(layout: BoardLayout, px_per_mm: float, with_labels: bool = False
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """Draw the board into a BGR texture of ``ceil(width_mm·s) × ceil(height_mm·s)`` pixels.

    Texture pixel (i, j) covers board mm [i/s, (i+1)/s) × [j/s, (j+1)/s).

    Args:
        layout: the board content.
        px_per_mm: texture resolution s.
        with_labels: also return an int16 label map: ``k + 1`` where part ``k`` of
            ``layout.parts`` has ink (arrow strokes, shield shape, text glyphs, panel), 0 elsewhere.
    """
    s = float(px_per_mm)
    tw, th = max(2, int(math.ceil(layout.width_mm * s))), max(2, int(math.ceil(layout.height_mm * s)))
    img = np.empty((th, tw, 3), np.uint8)
    img[:] = layout.palette["ground"]
    labels = np.zeros((th, tw), np.int16) if with_labels else None
    part_of_shape = _shape_owners(layout) if with_labels else {}
    for i, sh in enumerate(layout.shapes):
        colour = layout.palette.get(sh.colour, layout.palette["white"])
        if sh.kind == "poly":
            _fill(img, sh.polys, colour, s)
        else:
            _draw_text(img, sh, colour, s)
        if labels is not None and i in part_of_shape:
            k = part_of_shape[i]
            if sh.kind == "poly":
                _fill(labels, sh.polys, int(k + 1), s, aa=False)
            else:
                tmp = np.zeros((th, tw, 3), np.uint8)
                _draw_text(tmp, sh, (255, 255, 255), s)
                labels[tmp[:, :, 0] > 96] = k + 1
    return img, labels


def _shape_owners(layout: BoardLayout) -> dict[int, int]:
    """Map shape index → index of the part whose box contains it (for test label maps)."""
    owners: dict[int, int] = {}
    for i, sh in enumerate(layout.shapes):
        if sh.kind == "poly":
            bb = _bbox(sh.polys)
        else:
            bb = sh.box
        cx, cy = (bb[0] + bb[2]) / 2, (bb[1] + bb[3]) / 2
        best, best_area = None, math.inf
        for k, p in enumerate(layout.parts):
            x1, y1, x2, y2 = p.box
            if x1 - 1e-6 <= bb[0] and bb[2] <= x2 + 1e-6 and y1 - 1e-6 <= cy <= y2 + 1e-6 and x1 <= cx <= x2:
                area = (x2 - x1) * (y2 - y1)
                if p.part == "sub_panel" and sh.kind == "text":
                    continue
                if area < best_area:
                    best, best_area = k, area
        if best is not None and (sh.kind == "text" or sh.colour != "ground"):
            owners[i] = best
    return owners
