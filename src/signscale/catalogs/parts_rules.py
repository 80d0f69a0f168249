"""Rules that generate the parts catalog (paper §3.1): standard dimensions of reference parts.

The parts catalog lists, for every road class and character-height **size class**, the
standard dimensions of the parts whose size the standards fix (``vocab.REFERENCE_PARTS``).
One row = one dimension of one part in one size class. The rows are produced here by
documented rules so that ``catalogs/make_parts_catalog.py`` can regenerate
``catalogs/parts_catalog.csv`` reproducibly; the CSV stays the editable source.

Size classes (``H<mm>``, H = height of the Japanese characters)::

    road class  class  when                                          confirmed  source
    general     H100   design speed <= 30 km/h, 1 lane per direction  yes  MLIT Shikoku 標識の豆知識
    general     H150   <= 30 km/h, >= 2 lanes per direction           yes  MLIT hqa04 (via gazoo)
    general     H200   design speed 40-60 km/h                        yes  MLIT Shikoku 標識の豆知識
    general     H300   >= 70 km/h, or >= 40 km/h with >= 2 lanes       yes  MLIT Shikoku 標識の豆知識
    expressway  H300   smaller expressway-type boards (ramps)         no   assumption
    expressway  H400   pre-2010 / motor-only roads                    no   assumption (NEXCO: +5 cm in 2010)
    expressway  H500   usual expressway guide signs                   yes  gazoo; aym.pekori (secondary)

Dimensions per size class (H in mm)::

    part          dimension           general        expressway     confirmed
    text_line     char_height         H              H              as the size class
    text_line     latin_cap_height    H/2            H/2            general only (NEXCO: > H/2)
    text_line     latin_lower_height  3/8 H          3/8 H          general only
    border        line_width          H/20 (min)     H/20 (min)     yes (Ayase ordinance, lower bound)
    border        rim_width           H/20 (min)     H/20 (min)     yes (Ayase ordinance, lower bound)
    arrow         shaft_width         H/2            0.36 H         no  (paper: 150 @H300, 180 @H500)
    route_shield  width               4/3 H          H              no  (paper: 400 @H300, 500 @H500)
    route_shield  height              4/3 H          H              expressway H500 only (Shiga 110-A)

Tolerances (``tolerance_mm``, half-width): 3 % of the value for rows a standard confirms
and for ``char_height`` (it defines the class),
15 % for the paper's own values, 20 % for values scaled from the paper by H (standards.md §4
gives a plausible arrow range of about 0.3-0.6 H), 25 % for lower bounds (border widths;
real borders may be wider). Values are rounded to 0.1 mm.
"""

from __future__ import annotations

from typing import Any

#: Known part → dimensions of the parts catalog (validation vocabulary).
PART_DIMENSIONS: dict[str, tuple[str, ...]] = {
    "text_line": ("char_height", "latin_cap_height", "latin_lower_height"),
    "border": ("line_width", "rim_width"),
    "arrow": ("shaft_width", "head_width", "head_length"),
    "route_shield": ("width", "height"),
}

SRC_MLIT_SHIKOKU = "MLIT Shikoku 標識の豆知識 http://www.skr.mlit.go.jp/road/hyousiki/h_annai/trivia/ (standards.md §1.1)"
SRC_HQA04 = "MLIT hqa04 via http://gazoo.com/column/daily/15/05/05/ (standards.md §1.1, secondary)"
SRC_EXPWY = "gazoo; http://aym.pekori.to/koneta/archives/2004/09/post_51.html (standards.md §1.2, secondary)"
SRC_NEXCO = "http://www.nsplayer.net/kousokudouronokihonn/ (standards.md §1.2, secondary)"
SRC_AYASE = "Ayase-city ordinance https://www1.g-reiki.net/ayase/reiki_honbun/k700RG00000578.html (standards.md §2.2)"
SRC_SHIGA = "Shiga pref. 規則 110-A route-number symbol 50 cm (standards.md §1.2)"
SRC_PAPER = "paper §3.1 (knowledge-driven-dimension-estimation.md)"

#: (road_class, H mm) → (confirmed, source, notes) of the size class itself.
SIZE_CLASSES: dict[tuple[str, int], tuple[bool, str, str]] = {
    ("general", 100): (True, SRC_MLIT_SHIKOKU, "design speed <= 30 km/h, 1 lane per direction"),
    ("general", 150): (True, SRC_HQA04, "design speed <= 30 km/h, >= 2 lanes per direction"),
    ("general", 200): (True, SRC_MLIT_SHIKOKU, "design speed 40-60 km/h"),
    ("general", 300): (True, SRC_MLIT_SHIKOKU, "design speed >= 70 km/h, or >= 40 km/h with >= 2 lanes; paper's general value"),
    ("expressway", 300): (False, "assumption (no source): smaller expressway-type boards", "assumed class, not in a standard"),
    ("expressway", 400): (False, SRC_NEXCO + " — characters 5 cm larger since 2010, so older boards ~400-450",
                          "assumed pre-2010 / motor-only-road class"),
    ("expressway", 500): (True, SRC_EXPWY, "usual expressway size; paper's expressway value"),
}

TOL_CONFIRMED = 0.03
TOL_PAPER = 0.15
TOL_SCALED = 0.20
TOL_LOWER_BOUND = 0.25

#: The paper's reference values: (road_class, part, dimension) → (value mm, at H mm).
PAPER_VALUES: dict[tuple[str, str, str], tuple[float, int]] = {
    ("general", "arrow", "shaft_width"): (150.0, 300),
    ("expressway", "arrow", "shaft_width"): (180.0, 500),
    ("general", "route_shield", "width"): (400.0, 300),
    ("general", "route_shield", "height"): (400.0, 300),
    ("expressway", "route_shield", "width"): (500.0, 500),
    ("expressway", "route_shield", "height"): (500.0, 500),
    ("general", "text_line", "char_height"): (300.0, 300),
    ("expressway", "text_line", "char_height"): (500.0, 500),
}


def size_class_name(char_height_mm: float) -> str:
    """``300.0`` → ``"H300"``."""
    return f"H{int(round(char_height_mm))}"


def _row(road: str, h: int, part: str, dim: str, value: float, tol_frac: float, source: str,
         confirmed: bool, notes: str) -> dict[str, Any]:
    sc = size_class_name(h)
    value = round(value, 1)
    return {
        "id": f"{road}-{part}-{dim}-{sc}",
        "road_class": road,
        "part": part,
        "dimension": dim,
        "value_mm": value,
        "tolerance_mm": round(max(1.0, tol_frac * value), 1),
        "size_class": sc,
        "char_height_mm": float(h),
        "source": source,
        "confirmed": confirmed,
        "notes": notes,
    }


def _paper_scaled(road: str, h: int, part: str, dim: str, extra_confirm: tuple[bool, str] | None = None
                  ) -> dict[str, Any]:
    value, at_h = PAPER_VALUES[(road, part, dim)]
    if h == at_h:
        v, tol, src = value, TOL_PAPER, SRC_PAPER
        notes = f"paper's value for {road} roads ({value:g} mm at H{at_h})"
    else:
        v, tol = value * h / at_h, TOL_SCALED
        src = f"{SRC_PAPER}, scaled by H/{at_h}"
        notes = f"rule: {value:g} mm x H/{at_h} = {value / at_h:.4g} H (scaled from the paper's H{at_h} value)"
    confirmed = False
    if extra_confirm is not None and extra_confirm[0]:
        confirmed, src, tol = True, f"{extra_confirm[1]}; {src}", TOL_CONFIRMED
    return _row(road, h, part, dim, v, tol, src, confirmed, notes + ("" if confirmed else "; not confirmed by a standard"))


def generate_parts_rows() -> list[dict[str, Any]]:
    """All parts-catalog rows (schema ``parts_catalog``), in a stable order.

    Returns:
        A list of dicts with the columns of :data:`signscale.schema.PARTS_CATALOG`.
    """
    out: list[dict[str, Any]] = []
    for (road, h), (sc_conf, sc_src, sc_notes) in SIZE_CLASSES.items():
        general = road == "general"
        # characters
        out.append(_row(road, h, "text_line", "char_height", h, TOL_CONFIRMED,
                        sc_src, sc_conf, f"character (kanji) height H; {sc_notes}"))
        latin_src = SRC_MLIT_SHIKOKU if general else SRC_NEXCO
        latin_conf = general and sc_conf
        latin_note = ("roman capitals = H/2" if general else
                      "rule H/2 taken from general roads; NEXCO (2010) makes Latin text more than H/2")
        out.append(_row(road, h, "text_line", "latin_cap_height", h / 2,
                        TOL_CONFIRMED if latin_conf else TOL_SCALED, latin_src, latin_conf, latin_note))
        out.append(_row(road, h, "text_line", "latin_lower_height", h * 3 / 8,
                        TOL_CONFIRMED if latin_conf else TOL_SCALED, latin_src, latin_conf,
                        "lowercase = 3/4 of the capitals = 3/8 H" + ("" if general else "; general-road rule")))
        # borders (lower bounds)
        for dim, what in (("line_width", "縁線 / 区分線"), ("rim_width", "縁 (outer rim)")):
            out.append(_row(road, h, "border", dim, h / 20, TOL_LOWER_BOUND, SRC_AYASE, True,
                            f"{what} >= H/20: value is the lower bound, real borders may be wider"))
        # arrow shaft
        out.append(_paper_scaled(road, h, "arrow", "shaft_width"))
        # route shield
        out.append(_paper_scaled(road, h, "route_shield", "width"))
        confirm = (road == "expressway" and h == 500, SRC_SHIGA)
        out.append(_paper_scaled(road, h, "route_shield", "height", extra_confirm=confirm))
    return out
