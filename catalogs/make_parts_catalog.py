"""Regenerate catalogs/parts_catalog.csv (and its Parquet) from signscale.catalogs.parts_rules.

Usage::

    python catalogs/make_parts_catalog.py [--csv PATH] [--parquet PATH] [--no-parquet]

The size classes, dimension rules, sources and tolerances are documented in
``src/signscale/catalogs/parts_rules.py``. The CSV is the editable source: after a hand edit,
run ``signscale catalog build`` instead of this script (which would overwrite the edit).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from signscale import workspace
from signscale.catalogs import compile_catalog, validate_parts_catalog, write_catalog_csv
from signscale.catalogs.parts_rules import generate_parts_rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", type=Path, default=workspace.parts_catalog_csv())
    ap.add_argument("--parquet", type=Path, default=workspace.parts_catalog_parquet())
    ap.add_argument("--no-parquet", action="store_true")
    a = ap.parse_args(argv)
    rows = generate_parts_rows()
    problems = validate_parts_catalog(rows, label="generated parts rows")
    if problems:
        print("\n".join(map(str, problems)), file=sys.stderr)
        return 1
    write_catalog_csv(rows, a.csv, "parts_catalog")
    print(f"wrote {len(rows)} rows to {a.csv}")
    if not a.no_parquet:
        compile_catalog(a.csv, a.parquet, "parts_catalog")
        print(f"compiled {a.parquet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
