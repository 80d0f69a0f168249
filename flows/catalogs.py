"""``signscale catalog build`` / ``signscale catalog validate`` over :mod:`signscale.catalogs`.

``catalog_build_flow`` is a Prefect flow: validate every CSV source, then (only when all are
clean) compile each to Parquet with :func:`signscale.schema.write_table` (atomic). It
publishes its report as the markdown artifact ``catalog-build``. ``catalog_validate`` is a
plain function (no Prefect start-up cost) that returns one line per problem.
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema, workspace
from signscale.catalogs import CatalogError, compile_catalog
from signscale.catalogs.io import KINDS
from signscale.catalogs.validate import detect_kind, read_rows, validate_catalog, validate_design_catalog, \
    validate_parts_catalog

_ORDER = ("parts", "design")  # parts first: the design catalog is cross-checked against it


def plan_build(src: str | None, out: str | None) -> list[tuple[str, Path, Path]]:
    """The ``(kind, csv, parquet)`` jobs of a build.

    Args:
        src: a folder holding ``parts_catalog.csv`` and/or ``design_catalog.csv`` (default the
            bundled ``catalogs/``), or one catalog CSV (its kind is told by its columns).
        out: output folder (default: the source folder), or, for a single CSV, a ``.parquet``
            file path.

    Raises:
        CatalogError: no catalog CSV found, or the kind of a single CSV cannot be told.
    """
    src_p = Path(src) if src else workspace.catalogs_dir()
    jobs: list[tuple[str, Path, Path]] = []
    if src_p.is_dir():
        out_dir = Path(out) if out else src_p
        for kind in _ORDER:
            csv_path = src_p / f"{KINDS[kind]}.csv"
            if csv_path.is_file():
                jobs.append((kind, csv_path, out_dir / f"{KINDS[kind]}.parquet"))
        if not jobs:
            raise CatalogError(f"no parts_catalog.csv or design_catalog.csv in {src_p}")
        return jobs
    if not src_p.is_file():
        raise CatalogError(f"catalog source not found: {src_p}")
    _, _, cols, _, probs = read_rows(src_p)
    kind = detect_kind(cols)
    if kind is None:
        detail = "; ".join(map(str, probs)) or "its columns fit neither a parts nor a design catalog"
        raise CatalogError(f"cannot tell the catalog kind of {src_p}: {detail}")
    if out is None:
        dst = src_p.with_suffix(".parquet")
    elif Path(out).suffix.lower() == ".parquet":
        dst = Path(out)
    else:
        dst = Path(out) / f"{src_p.stem}.parquet"
    return [(kind, src_p, dst)]


@task(cache_policy=NO_CACHE)
def validate_task(kind: str, csv_path: str, parts_csv: str | None) -> list[str]:
    if kind == "parts":
        return [str(p) for p in validate_parts_catalog(csv_path)]
    return [str(p) for p in validate_design_catalog(csv_path, parts=parts_csv or "bundled")]


@task(cache_policy=NO_CACHE)
def compile_task(kind: str, csv_path: str):
    """The catalog's table, as validation read it (written by the flow once all are compiled)."""
    return compile_catalog(csv_path, None, KINDS[kind])


@flow(name="catalog-build", log_prints=False)
def catalog_build_flow(src: str | None = None, out: str | None = None) -> dict:
    """Validate the catalog CSV sources and compile them to Parquet.

    Args:
        src: see :func:`plan_build` (default the bundled ``catalogs/`` folder).
        out: see :func:`plan_build`.

    Returns:
        ``{"catalogs": [{"kind", "src", "out", "rows"}], "problems": []}``.

    Raises:
        CatalogError: when any source has a problem; nothing is written then, and the
            message lists every problem (``file line N (id X): reason``).
    """
    logger = get_run_logger()
    jobs = plan_build(src, out)
    parts_csv = next((str(c) for k, c, _ in jobs if k == "parts"), None)
    problems: list[str] = []
    for kind, csv_path, _ in jobs:
        problems += validate_task(kind, str(csv_path), parts_csv)
    if problems:
        for p in problems:
            logger.error(p)
        raise CatalogError(f"catalog build refused, {len(problems)} problem(s): " + "; ".join(problems),
                           problems)
    report: dict = {"catalogs": [], "problems": []}
    tables = [compile_task(kind, str(csv_path)) for kind, csv_path, _ in jobs]  # all, before any is written
    for (kind, csv_path, pq_path), table in zip(jobs, tables):
        schema.write_table(table, pq_path, KINDS[kind])
        report["catalogs"].append({"kind": kind, "src": str(csv_path), "out": str(pq_path), "rows": table.num_rows})
        logger.info("compiled %s (%d rows) -> %s", csv_path, table.num_rows, pq_path)
    lines = ["# Catalog build", "", "| kind | source | output | rows |", "|---|---|---|---|"]
    lines += [f"| {c['kind']} | {c['src']} | {c['out']} | {c['rows']} |" for c in report["catalogs"]]
    create_markdown_artifact(key="catalog-build", markdown="\n".join(lines), description="signscale catalog build")
    return report


def catalog_validate(file: str, kind: str = "auto") -> list[str]:
    """Check a parts or design catalog file (CSV or Parquet).

    Args:
        file: the catalog file.
        kind: ``parts`` | ``design`` | ``auto`` (told by the columns).

    Returns:
        One line per problem, e.g. ``design_catalog.csv line 7 (id gantry-03): clearance_mm
        4200 < 4500 for an overhead structure``; empty when the file is valid.
    """
    return [str(p) for p in validate_catalog(file, kind=kind)]
