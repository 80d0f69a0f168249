"""Content validation of the parts and design catalogs, one :class:`Problem` per broken cell/row.

The readers here are lenient on purpose: a CSV is read as text (Python's :mod:`csv`), so a
non-number in a numeric column, a missing value or an unknown class becomes a problem of
*that* row and every other row is still checked. Parquet files and pyarrow Tables are
checked the same way (``row N`` instead of ``line N``).

Row numbering: CSV ``line N`` is the physical line where the record starts (header = line
1); Parquet / Table ``row N`` is 1-based.

Checks, parts catalog (schema ``parts_catalog``):
    missing columns; missing required values; non-numbers / non-booleans; duplicate ``id``;
    duplicate (road_class, part, dimension, size_class); unknown road class, part, or
    dimension of that part (:data:`signscale.catalogs.parts_rules.PART_DIMENSIONS`);
    ``value_mm`` and ``char_height_mm`` <= 0; ``tolerance_mm`` < 0 or >= ``value_mm``;
    ``size_class`` not ``H<mm>`` or not equal to ``char_height_mm``; a ``char_height`` row
    whose value is not the class's character height.

Checks, design catalog (schema ``design_catalog``):
    missing columns / values, non-numbers, duplicate ``design_id``, unknown structure type or
    road class; sizes <= 0; column/arm counts that do not fit the structure type (roadside
    1-2 columns and 0 arms, cantilever_l 1/1, cantilever_f 1/2, gantry 2/2); optional fields
    required by the counts (arm diameter/length with arms, arm spacing with two arms, column
    spacing with two columns) or given where they cannot apply; clearance < 4500 mm for an
    overhead structure or < 1000 mm for a roadside one; a board wider than the arm reach
    (``edge_to_column + board_width > arm_length``), gantry legs closer than the board is
    wide, roadside posts outside the board; a column shorter than clearance + board height;
    an arm thicker than its column; arm spacing larger than the board height; characters
    taller than the board; ``char_height_mm`` that is no size class of the parts catalog for
    the row's road class (when a parts catalog is given).
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import pyarrow as pa

from signscale import schema, vocab

from .parts_rules import PART_DIMENSIONS

MIN_OVERHEAD_CLEARANCE_MM = 4500.0
MIN_ROADSIDE_CLEARANCE_MM = 1000.0
#: structure type → (allowed column counts, allowed arm counts)
STRUCTURE_COUNTS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "roadside": ((1, 2), (0,)),
    "cantilever_l": ((1,), (1,)),
    "cantilever_f": ((1,), (2,)),
    "gantry": ((2,), (2,)),
}
#: Values below these (mm) are almost certainly metres typed into a millimetre column.
MIN_PLAUSIBLE_MM = {"board_width_mm": 100.0, "board_height_mm": 100.0, "column_length_mm": 500.0}
_SIZE_CLASS = re.compile(r"^H(\d+(?:\.\d+)?)$")
_TRUE = {"true", "1", "yes", "t", "y"}
_FALSE = {"false", "0", "no", "f", "n"}


@dataclass(frozen=True)
class Problem:
    """One problem of one catalog row (or of the whole file when ``line`` is None).

    Attributes:
        file: file name (or the label given for an in-memory table).
        line: CSV line number (header = 1) or 1-based table row; None for file-level problems.
        row_id: the row's ``id`` / ``design_id`` when it has one.
        column: the column at fault, when one is.
        reason: human-readable reason, e.g. ``clearance_mm 4200 < 4500 for an overhead structure``.
        unit: ``line`` (CSV) or ``row`` (Parquet / Table).
    """

    file: str
    line: int | None
    row_id: str | None
    column: str | None
    reason: str
    unit: str = "line"

    def __str__(self) -> str:
        loc = self.file
        if self.line is not None:
            loc += f" {self.unit} {self.line}"
        if self.row_id:
            loc += f" (id {self.row_id})"
        return f"{loc}: {self.reason}"


class _Bad:
    """Marker of an unparsable cell (the problem is already recorded)."""


BAD = _Bad()


def _g(v: float) -> str:
    return f"{v:.10g}"


# ------------------------------------------------------------------ lenient readers
def read_rows(src: Any, label: str | None = None) -> tuple[str, str, list[str], list[tuple[int, dict]], list[Problem]]:
    """Read a catalog leniently.

    Args:
        src: CSV or Parquet path, a pyarrow Table, or a list of row dicts.
        label: name used in problems (default the file name, or ``<table>``).

    Returns:
        ``(label, unit, columns, [(line_or_row, row_dict)], file_problems)``; CSV cells are
        stripped strings, Parquet / Table cells keep their Python values.
    """
    if isinstance(src, pa.Table):
        lab = label or "<table>"
        return lab, "row", list(src.column_names), [(i + 1, r) for i, r in enumerate(src.to_pylist())], []
    if isinstance(src, list):
        lab = label or "<rows>"
        cols = list(dict.fromkeys(k for r in src for k in r))
        return lab, "row", cols, [(i + 1, r) for i, r in enumerate(src)], []
    path = Path(src)
    lab = label or path.name
    if path.is_dir():
        return lab, "line", [], [], [Problem(lab, None, None, None, f"{path} is a folder, not a catalog file "
                                                                    "(give its parts_catalog.csv or design_catalog.csv)")]
    if not path.is_file():
        return lab, "line", [], [], [Problem(lab, None, None, None, f"file not found: {path}")]
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq
        try:
            table = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as exc:
            return lab, "row", [], [], [Problem(lab, None, None, None, f"not a readable Parquet file: {exc}")]
        return read_rows(table, lab)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        return lab, "line", [], [], [Problem(lab, None, None, None, f"not UTF-8 text: {exc}")]
    return _read_csv_text(text, lab)


def _read_csv_text(text: str, lab: str) -> tuple[str, str, list[str], list[tuple[int, dict]], list[Problem]]:
    problems: list[Problem] = []
    # lines end at \n, \r\n or \r only (str.splitlines also splits at U+2028, \x0c ... inside a cell)
    reader = csv.reader(io.StringIO(text, newline=""))
    out: list[tuple[int, dict]] = []
    header: list[str] | None = None
    prev_end = 0
    try:
        for cells in reader:
            start, prev_end = prev_end + 1, reader.line_num
            if not cells or all(not c.strip() for c in cells):
                continue
            if header is None:
                header = [c.strip() for c in cells]
                dups = sorted({c for c in header if header.count(c) > 1})
                if dups:
                    problems.append(Problem(lab, start, None, None, f"duplicate column(s) in the header: {', '.join(dups)}"))
                continue
            if len(cells) != len(header):
                problems.append(Problem(lab, start, None, None,
                                        f"{len(cells)} field(s), the header has {len(header)}"))
                if len(cells) < len(header):
                    cells = cells + [""] * (len(header) - len(cells))
                else:
                    cells = cells[: len(header)]
            out.append((start, {h: c.strip() for h, c in zip(header, cells)}))
    except csv.Error as exc:
        problems.append(Problem(lab, prev_end + 1, None, None, f"malformed CSV: {exc}"))
    if header is None:
        problems.append(Problem(lab, None, None, None, "empty file (no header row)"))
        header = []
    return lab, "line", header, out, problems


# ------------------------------------------------------------------ cell parsers
def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, str) and not v.strip()) or (isinstance(v, float) and math.isnan(v))


def _num(v: Any) -> float | None | _Bad:
    if _missing(v):
        return None
    if isinstance(v, bool):
        return BAD
    if isinstance(v, (int, float)):
        f = float(v)
    else:
        try:
            f = float(str(v).strip())
        except ValueError:
            return BAD
    return f if math.isfinite(f) else BAD


def _int(v: Any) -> int | None | _Bad:
    f = _num(v)
    if f is None or f is BAD:
        return f
    return int(f) if float(f).is_integer() else BAD


def _bool(v: Any) -> bool | None | _Bad:
    if _missing(v):
        return None
    if isinstance(v, bool):
        return v
    s = str(v).strip().lower()
    return True if s in _TRUE else False if s in _FALSE else BAD


class _RowChecker:
    """Parses the typed cells of one row against a schema, recording problems."""

    def __init__(self, lab: str, unit: str, line: int, row: dict, sch: pa.Schema, absent: set[str],
                 id_col: str, problems: list[Problem]):
        self.lab, self.unit, self.line, self.row, self.problems = lab, unit, line, row, problems
        self.absent = absent
        rid = row.get(id_col)
        self.row_id = None if _missing(rid) else str(rid).strip()
        self.values: dict[str, Any] = {}
        for field in sch:
            if field.name in absent:
                self.values[field.name] = None
                continue
            raw = row.get(field.name)
            t = field.type
            if pa.types.is_floating(t):
                v, what = _num(raw), "a number"
            elif pa.types.is_integer(t):
                v, what = _int(raw), "an integer"
            elif pa.types.is_boolean(t):
                v, what = _bool(raw), "true or false"
            else:
                v, what = (None if _missing(raw) else str(raw).strip()), "text"
            if v is BAD:
                self.add(f"{field.name} {raw!r} is not {what}", field.name)
            elif v is None and not field.nullable:
                self.add(f"{field.name}: missing value in a required column", field.name)
            self.values[field.name] = v

    def add(self, reason: str, column: str | None = None) -> None:
        self.problems.append(Problem(self.lab, self.line, self.row_id, column, reason, self.unit))

    def get(self, name: str) -> Any:
        v = self.values.get(name)
        return None if v is BAD else v

    def positive(self, names: Iterable[str]) -> None:
        for n in names:
            v = self.get(n)
            if v is not None and v <= 0:
                self.add(f"{n} {_g(v)} must be > 0", n)


def _header_problems(lab: str, cols: Sequence[str], sch: pa.Schema) -> tuple[list[Problem], set[str]]:
    absent = {f.name for f in sch if f.name not in cols}
    probs = []
    if absent:
        names = [f.name for f in sch if f.name in absent]
        probs.append(Problem(lab, 1 if cols else None, None, None, f"missing column(s): {', '.join(names)}"))
    return probs, absent


def _check_duplicates(lab: str, unit: str, seen: dict, key: Any, line: int, row_id: str | None,
                      what: str, problems: list[Problem]) -> None:
    if key is None:
        return
    if key in seen:
        problems.append(Problem(lab, line, row_id, None, f"duplicate {what} (first at {unit} {seen[key]})", unit))
    else:
        seen[key] = line


# ------------------------------------------------------------------ parts catalog
def _arrow_schema(src: Any) -> pa.Schema | None:
    """The column types of a Parquet or Table source (None for CSV and row dicts, whose cells
    the row checks type)."""
    if isinstance(src, pa.Table):
        return src.schema
    if isinstance(src, (str, Path)) and Path(src).suffix.lower() == ".parquet" and Path(src).is_file():
        import pyarrow.parquet as pq
        try:
            return pq.read_schema(src)
        except (pa.ArrowInvalid, OSError):
            return None  # read_rows says why
    return None


def _read_checked(src: Any, label: str | None, sch: pa.Schema
                  ) -> tuple[str, str, list[tuple[int, dict]], set[str], list[Problem]] | list[Problem]:
    """What both catalogs check before their rows: the file reads, has columns (the schema's,
    of its types where the file has types: Parquet, a Table) and rows. Returns ``(label,
    unit, rows, absent columns, problems so far)``, or the problems alone when there are no
    columns to check rows by."""
    lab, unit, cols, rows, problems = read_rows(src, label)
    if not cols:
        return problems or [Problem(lab, None, None, None, "no columns")]
    head, absent = _header_problems(lab, cols, sch)
    problems += head
    typed = _arrow_schema(src)
    for field in sch if typed is not None else ():
        if field.name in typed.names:
            why = schema.type_problem(typed.field(field.name).type, field.type)
            if why:
                problems.append(Problem(lab, None, None, field.name, f"column {field.name}: {why}"))
                absent.add(field.name)  # its cells are not read as that type
    if not rows and not problems:
        problems.append(Problem(lab, None, None, None, "the catalog has no rows"))
    return lab, unit, rows, absent, problems


def typed_rows(src: Any, kind: str) -> list[dict[str, Any]]:
    """The rows of a valid catalog as its validation reads them (CSV cells stripped, typed as
    the schema says: ``yes`` is true, ``1.0`` the integer 1): what ``catalog build`` compiles,
    so the compiled catalog holds what was validated.

    Raises:
        ValueError: the catalog has problems (validate it first).
    """
    sch = schema.PARTS_CATALOG if kind == "parts" else schema.DESIGN_CATALOG
    got = _read_checked(src, None, sch)
    if isinstance(got, list) or got[4]:
        raise ValueError(f"{src}: not a valid {kind} catalog (validate it first)")
    lab, unit, rows, absent, problems = got
    id_col = "id" if kind == "parts" else "design_id"
    out = [_RowChecker(lab, unit, line, row, sch, absent, id_col, problems).values for line, row in rows]
    if problems:
        raise ValueError(f"{src}: not a valid {kind} catalog (validate it first): {problems[0]}")
    return out


def validate_parts_catalog(src: Any, label: str | None = None) -> list[Problem]:
    """Check a parts catalog (CSV / Parquet path, pyarrow Table or row dicts).

    Returns:
        Every problem found, in row order; empty when the catalog is valid.
    """
    sch = schema.PARTS_CATALOG
    got = _read_checked(src, label, sch)
    if isinstance(got, list):
        return got
    lab, unit, rows, absent, problems = got
    seen_id: dict = {}
    seen_key: dict = {}
    for line, row in rows:
        c = _RowChecker(lab, unit, line, row, sch, absent, "id", problems)
        _check_duplicates(lab, unit, seen_id, c.row_id, line, c.row_id, "id", problems)
        road, part, dim, sc = c.get("road_class"), c.get("part"), c.get("dimension"), c.get("size_class")
        if road is not None and road not in vocab.ROAD_CLASSES:
            c.add(f"unknown road class {road!r} (known: {', '.join(vocab.ROAD_CLASSES)})", "road_class")
        if part is not None and part not in PART_DIMENSIONS:
            c.add(f"unknown part {part!r} (known: {', '.join(PART_DIMENSIONS)})", "part")
        elif part is not None and dim is not None and dim not in PART_DIMENSIONS[part]:
            c.add(f"unknown dimension {dim!r} for part {part!r} (known: {', '.join(PART_DIMENSIONS[part])})",
                  "dimension")
        c.positive(["value_mm", "char_height_mm"])
        value, tol, h = c.get("value_mm"), c.get("tolerance_mm"), c.get("char_height_mm")
        if tol is not None and tol < 0:
            c.add(f"tolerance_mm {_g(tol)} must be >= 0", "tolerance_mm")
        elif tol is not None and value is not None and value > 0 and tol >= value:
            c.add(f"tolerance_mm {_g(tol)} >= value_mm {_g(value)}", "tolerance_mm")
        if sc is not None:
            m = _SIZE_CLASS.match(sc)
            if not m:
                c.add(f"size_class {sc!r} is not of the form H<character height mm>, e.g. H300", "size_class")
            elif h is not None and abs(float(m.group(1)) - h) > 0.5:
                c.add(f"size_class {sc} does not match char_height_mm {_g(h)}", "size_class")
        if part == "text_line" and dim == "char_height" and value is not None and h is not None \
                and abs(value - h) > 0.5:
            c.add(f"char_height row: value_mm {_g(value)} differs from char_height_mm {_g(h)}", "value_mm")
        if None not in (road, part, dim, sc):
            _check_duplicates(lab, unit, seen_key, (road, part, dim, sc), line, c.row_id,
                              f"entry for ({road}, {part}, {dim}, {sc})", problems)
    return problems


# ------------------------------------------------------------------ design catalog
def _size_classes_of(parts: Any) -> dict[str, set[float]] | None:
    if parts is None:
        return None
    if parts == "bundled":
        from signscale import workspace
        p = workspace.parts_catalog_parquet()
        if not p.is_file():
            p = workspace.parts_catalog_csv()
        if not p.is_file():
            return None
        parts = p
    if not isinstance(parts, pa.Table):
        try:
            parts = schema.read_table(parts, "parts_catalog")
        except schema.SchemaError:
            return None
    out: dict[str, set[float]] = {}
    for road, h in zip(parts.column("road_class").to_pylist(), parts.column("char_height_mm").to_pylist()):
        if road is not None and h is not None:
            out.setdefault(road, set()).add(float(h))
    return out


def validate_design_catalog(src: Any, label: str | None = None, parts: Any = "bundled") -> list[Problem]:
    """Check a design catalog (CSV / Parquet path, pyarrow Table or row dicts).

    Args:
        src: the catalog.
        label: name used in problems.
        parts: parts catalog to cross-check ``char_height_mm`` against (its size classes per
            road class): ``"bundled"`` (default; skipped when not present), a path, a Table,
            or None to skip the cross-check.

    Returns:
        Every problem found, in row order; empty when the catalog is valid.
    """
    sch = schema.DESIGN_CATALOG
    got = _read_checked(src, label, sch)
    if isinstance(got, list):
        return got
    lab, unit, rows, absent, problems = got
    classes = _size_classes_of(parts)
    seen_id: dict = {}
    mm_cols = [f.name for f in sch if f.name.endswith("_mm")]
    for line, row in rows:
        c = _RowChecker(lab, unit, line, row, sch, absent, "design_id", problems)
        _check_duplicates(lab, unit, seen_id, c.row_id, line, c.row_id, "design_id", problems)
        st, road = c.get("structure_type"), c.get("road_class")
        if st is not None and st not in vocab.STRUCTURE_TYPES:
            c.add(f"unknown structure type {st!r} (known: {', '.join(vocab.STRUCTURE_TYPES)})", "structure_type")
            st = None
        if road is not None and road not in vocab.ROAD_CLASSES:
            c.add(f"unknown road class {road!r} (known: {', '.join(vocab.ROAD_CLASSES)})", "road_class")
            road = None
        c.positive(mm_cols)
        v = {n: c.get(n) for n in sch.names}
        pos = {n: (x if isinstance(x, (int, float)) and x > 0 else None) for n, x in v.items()}
        for n, lo in MIN_PLAUSIBLE_MM.items():
            if pos[n] is not None and pos[n] < lo:
                c.add(f"{n} {_g(pos[n])} < {_g(lo)}: implausibly small (the catalog is in millimetres)", n)
        ncol, narm = v["column_count"], v["arm_count"]
        for n, x in (("column_count", ncol), ("arm_count", narm)):
            if x is not None and x < 0:
                c.add(f"{n} {x} must be >= 0", n)
        if st is not None:
            ok_cols, ok_arms = STRUCTURE_COUNTS[st]
            if ncol is not None and ncol not in ok_cols:
                c.add(f"column_count {ncol} inconsistent with structure_type {st} "
                      f"(expected {' or '.join(map(str, ok_cols))})", "column_count")
            if narm is not None and narm not in ok_arms:
                c.add(f"arm_count {narm} inconsistent with structure_type {st} "
                      f"(expected {' or '.join(map(str, ok_arms))})", "arm_count")
        _check_optional_fields(c, v, ncol, narm)
        clearance = pos["clearance_mm"]
        if st is not None and clearance is not None:
            if st in vocab.OVERHEAD_STRUCTURES and clearance < MIN_OVERHEAD_CLEARANCE_MM:
                c.add(f"clearance_mm {_g(clearance)} < {_g(MIN_OVERHEAD_CLEARANCE_MM)} for an overhead structure",
                      "clearance_mm")
            elif st == "roadside" and clearance < MIN_ROADSIDE_CLEARANCE_MM:
                c.add(f"clearance_mm {_g(clearance)} < {_g(MIN_ROADSIDE_CLEARANCE_MM)} for a roadside structure",
                      "clearance_mm")
        _check_geometry(c, st, pos)
        h = pos["char_height_mm"]
        if h is not None and pos["board_height_mm"] is not None and h >= pos["board_height_mm"]:
            c.add(f"char_height_mm {_g(h)} >= board_height_mm {_g(pos['board_height_mm'])}: "
                  "the characters do not fit the board", "char_height_mm")
        if classes is not None and h is not None and road is not None:
            known = classes.get(road, set())
            if not any(abs(h - k) <= 0.5 for k in known):
                c.add(f"char_height_mm {_g(h)} is no size class of the parts catalog for road class {road} "
                      f"(known: {', '.join(_g(k) for k in sorted(known)) or 'none'})", "char_height_mm")
    return problems


def _check_optional_fields(c: _RowChecker, v: dict, ncol: Any, narm: Any) -> None:
    def need(name: str, why: str) -> None:
        if v[name] is None and c.values.get(name) is not BAD and name not in c.absent:
            c.add(f"{name} missing: required {why}", name)

    def forbid(name: str, why: str) -> None:
        if v[name] is not None:
            c.add(f"{name} {_g(v[name])} given {why}", name)

    if isinstance(narm, int) and narm >= 0:
        if narm >= 1:
            need("arm_diameter_mm", f"with {narm} arm(s)")
            need("arm_length_mm", f"with {narm} arm(s)")
        else:
            forbid("arm_diameter_mm", "for a structure without arms")
            forbid("arm_length_mm", "for a structure without arms")
        if narm >= 2:
            need("arm_spacing_mm", "with two arms")
        else:
            forbid("arm_spacing_mm", f"for a structure with {narm} arm(s)")
    if isinstance(ncol, int) and ncol >= 0:
        if ncol >= 2:
            need("column_spacing_mm", "with two columns")
        else:
            forbid("column_spacing_mm", f"for a structure with {ncol} column(s)")


def _check_geometry(c: _RowChecker, st: str | None, p: dict) -> None:
    w, bh = p["board_width_mm"], p["board_height_mm"]
    edge, arm_len = p["edge_to_column_mm"], p["arm_length_mm"]
    if st in ("cantilever_l", "cantilever_f", "gantry") and None not in (w, edge, arm_len) and edge + w > arm_len:
        c.add(f"board wider than the arm reach allows: edge_to_column_mm {_g(edge)} + board_width_mm {_g(w)} "
              f"= {_g(edge + w)} > arm_length_mm {_g(arm_len)}", "arm_length_mm")
    sp = p["column_spacing_mm"]
    if st == "gantry" and None not in (w, sp) and w > sp:
        c.add(f"board_width_mm {_g(w)} > column_spacing_mm {_g(sp)}: the board does not fit between the legs",
              "column_spacing_mm")
    if st == "gantry" and None not in (sp, arm_len) and arm_len < sp:
        c.add(f"arm_length_mm {_g(arm_len)} < column_spacing_mm {_g(sp)}: the beam does not reach both legs",
              "arm_length_mm")
    if st == "roadside" and w is not None:
        if sp is not None and sp > w:
            c.add(f"column_spacing_mm {_g(sp)} > board_width_mm {_g(w)}: posts outside the board", "column_spacing_mm")
        if edge is not None and edge + (sp or 0.0) > w + 0.5:
            c.add(f"edge_to_column_mm {_g(edge)} + column_spacing_mm {_g(sp or 0.0)} > board_width_mm {_g(w)}: "
                  "a post stands outside the board", "edge_to_column_mm")
    cl, cole = p["clearance_mm"], p["column_length_mm"]
    if None not in (cl, bh, cole) and cole < cl + bh:
        c.add(f"column_length_mm {_g(cole)} < clearance_mm + board_height_mm = {_g(cl + bh)}: "
              "the board does not fit on the column", "column_length_mm")
    ad, cd = p["arm_diameter_mm"], p["column_diameter_mm"]
    if None not in (ad, cd) and ad > cd:
        c.add(f"arm_diameter_mm {_g(ad)} > column_diameter_mm {_g(cd)}", "arm_diameter_mm")
    asp = p["arm_spacing_mm"]
    if None not in (asp, bh) and asp > bh:
        c.add(f"arm_spacing_mm {_g(asp)} > board_height_mm {_g(bh)}: the arms do not both hold the board",
              "arm_spacing_mm")


# ------------------------------------------------------------------ dispatch
def detect_kind(columns: Iterable[str]) -> str | None:
    """``"design"`` / ``"parts"`` from a catalog's column names, None when neither fits."""
    cols = set(columns)
    if "design_id" in cols or "structure_type" in cols:
        return "design"
    if "dimension" in cols or "value_mm" in cols or "part" in cols:
        return "parts"
    return None


def validate_catalog(src: Any, kind: str = "auto", label: str | None = None) -> list[Problem]:
    """Validate a parts or design catalog; ``kind``: ``parts`` | ``design`` | ``auto`` (by columns)."""
    if kind not in ("parts", "design", "auto"):
        raise ValueError(f"kind must be parts, design or auto, not {kind!r}")
    if kind == "auto":
        lab, _, cols, _, probs = read_rows(src, label)
        if probs and not cols:
            return probs
        kind = detect_kind(cols) or ""
        if not kind:
            return [Problem(lab, 1, None, None, "cannot tell a parts catalog (id, part, dimension, value_mm ...) "
                            "from a design catalog (design_id, structure_type ...) by its columns; use --kind")]
    if kind == "parts":
        return validate_parts_catalog(src, label)
    return validate_design_catalog(src, label)


def problems_text(problems: Iterable[Problem]) -> list[str]:
    return [str(p) for p in problems]


__all__ = ["Problem", "validate_parts_catalog", "validate_design_catalog", "validate_catalog", "detect_kind",
           "read_rows", "STRUCTURE_COUNTS", "MIN_OVERHEAD_CLEARANCE_MM", "MIN_ROADSIDE_CLEARANCE_MM"]
