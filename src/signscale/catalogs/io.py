"""Loading, writing and compiling the parts and design catalogs.

File formats:

* ``catalogs/parts_catalog.csv`` / ``.parquet`` — schema ``parts_catalog``
  (:data:`signscale.schema.PARTS_CATALOG`): one row per (road class, part, dimension,
  size class), millimetres.
* ``catalogs/design_catalog.csv`` / ``.parquet`` — schema ``design_catalog``
  (:data:`signscale.schema.DESIGN_CATALOG`): one row per structure record, millimetres;
  empty cells are nulls (optional columns such as ``arm_length_mm`` of a roadside post).

CSV files are UTF-8 with a header row, comma-separated, ``true``/``false`` for booleans.
The CSV is the editable source; the Parquet is compiled from it (:func:`compile_catalog`)
and is what the other stages load by default.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any, Iterable

import pyarrow as pa

from signscale import schema, workspace

from .records import DesignRecord

KINDS = {"parts": "parts_catalog", "design": "design_catalog"}


class CatalogError(ValueError):
    """A catalog file is unusable; the message lists every problem (row and reason)."""

    def __init__(self, message: str, problems: list | None = None):
        super().__init__(message)
        self.problems = list(problems or [])


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != v:  # NaN
            return ""
        return f"{v:.10g}"
    return str(v)


def rows_to_csv_text(rows: Iterable[dict[str, Any]], name: str) -> str:
    """Render rows as CSV text with the column order of schema ``name`` (extras appended)."""
    rows = list(rows)
    cols = list(schema.schema_of(name).names)
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in cols])
    return buf.getvalue()


def write_catalog_csv(rows: Iterable[dict[str, Any]], path: str | os.PathLike, name: str) -> Path:
    """Write catalog rows as CSV (atomically). ``name``: ``parts_catalog`` | ``design_catalog``."""
    return schema.atomic_write_text(path, rows_to_csv_text(rows, name))


def compile_catalog(src: str | os.PathLike, out: str | os.PathLike | None, name: str) -> pa.Table:
    """The valid catalog CSV ``src`` as a table of schema ``name``, read as its validation
    reads it (:func:`~signscale.catalogs.validate.typed_rows`: cells stripped, ``yes`` true,
    ``1.0`` an integer), written to Parquet ``out`` unless ``out`` is None.

    Raises:
        ValueError: the catalog has problems (call :mod:`signscale.catalogs.validate` first).
    """
    from .validate import typed_rows

    table = schema.to_table(typed_rows(src, "parts" if name == "parts_catalog" else "design"), name)
    if out is not None:
        schema.write_table(table, out, name)
    return table


def default_catalog_path(kind: str) -> Path:
    """The bundled catalog file that loading reads (``kind`` = ``parts`` | ``design``)."""
    return _default(kind)


def _default(kind: str) -> Path:
    pq_path = workspace.parts_catalog_parquet() if kind == "parts" else workspace.design_catalog_parquet()
    if pq_path.is_file():
        return pq_path
    return workspace.parts_catalog_csv() if kind == "parts" else workspace.design_catalog_csv()


def _read_catalog(p: Path, name: str, validate: bool) -> pa.Table:
    """A catalog file as a table of schema ``name``, its content checked when ``validate``
    (:mod:`.validate`; the design catalog without the cross-check against the parts catalog).
    A CSV is read as its validation reads it (:func:`compile_catalog`: cells stripped, ``yes``
    true, ``1.0`` an integer), so it is validated whatever ``validate`` says: pyarrow's CSV
    reader stored `` general `` padded, which no lookup matched.

    Raises:
        SchemaError: a Parquet file of wrong columns / types. CatalogError: content problems (listed).
    """
    from .validate import validate_design_catalog, validate_parts_catalog

    def check(src) -> None:
        problems = (validate_parts_catalog(src, label=p.name) if name == "parts_catalog"
                    else validate_design_catalog(src, label=p.name, parts=None))
        if problems:
            raise CatalogError(f"{p}: {len(problems)} problem(s):\n" + "\n".join(map(str, problems)), problems)

    if p.suffix.lower() == ".csv":
        check(p)
        return compile_catalog(p, None, name)
    table = schema.read_table(p, name)
    if validate:
        check(table)
    return table


def load_parts_catalog(path: str | os.PathLike | None = None, validate: bool = True) -> pa.Table:
    """The parts catalog as a pyarrow Table of schema ``parts_catalog``.

    Args:
        path: Parquet or CSV file; default the bundled ``catalogs/parts_catalog.parquet``
            (the CSV when the Parquet has not been compiled).
        validate: also check the content (:func:`validate_parts_catalog`; a CSV always is).

    Raises:
        SchemaError: wrong columns / types. CatalogError: content problems (listed).
    """
    return _read_catalog(Path(path) if path is not None else _default("parts"), "parts_catalog", validate)


def load_design_catalog(path: str | os.PathLike | None = None, validate: bool = True) -> list[DesignRecord]:
    """The design catalog as :class:`DesignRecord` objects, in file order.

    Args:
        path: Parquet or CSV file; default the bundled ``catalogs/design_catalog.parquet``.
        validate: also check the content (:func:`validate_design_catalog`, without the
            cross-check against the parts catalog; a CSV always is).

    Raises:
        SchemaError: wrong columns / types. CatalogError: content problems (listed).
    """
    table = _read_catalog(Path(path) if path is not None else _default("design"), "design_catalog", validate)
    return [DesignRecord.from_row(r) for r in table.to_pylist()]


def load_design_table(path: str | os.PathLike | None = None) -> pa.Table:
    """The design catalog as a pyarrow Table of schema ``design_catalog`` (schema-checked only;
    a CSV is validated, :func:`_read_catalog`)."""
    return _read_catalog(Path(path) if path is not None else _default("design"), "design_catalog", False)
