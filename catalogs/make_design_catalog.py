"""Regenerate catalogs/design_catalog.csv (and its Parquet) from signscale.catalogs.design_rules.

Usage::

    python catalogs/make_design_catalog.py [--csv PATH] [--parquet PATH] [--no-parquet]

The records are reproducible: the same rules version always gives the same file. The rules
and the record list are documented in ``src/signscale/catalogs/design_rules.py``. Edit the
CSV by hand only for records that do not come from the rules (and say so in ``source``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from signscale import workspace
from signscale.catalogs import compile_catalog, validate_design_catalog, write_catalog_csv
from signscale.catalogs.design_rules import generate_design_rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", type=Path, default=workspace.design_catalog_csv())
    ap.add_argument("--parquet", type=Path, default=workspace.design_catalog_parquet())
    ap.add_argument("--no-parquet", action="store_true")
    a = ap.parse_args(argv)
    rows = generate_design_rows()
    problems = validate_design_catalog(rows, label="generated design rows")
    if problems:
        print("\n".join(map(str, problems)), file=sys.stderr)
        return 1
    write_catalog_csv(rows, a.csv, "design_catalog")
    print(f"wrote {len(rows)} records to {a.csv}")
    if not a.no_parquet:
        compile_catalog(a.csv, a.parquet, "design_catalog")
        print(f"compiled {a.parquet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
