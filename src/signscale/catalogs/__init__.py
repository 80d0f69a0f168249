"""Parts catalog and design catalog: generation rules, loading, compiling, validation.

Public API (other stages import from here):

* :func:`load_parts_catalog` → pyarrow Table (schema ``parts_catalog``)
* :func:`load_design_catalog` → list of :class:`DesignRecord`
* :func:`validate_parts_catalog`, :func:`validate_design_catalog`, :func:`validate_catalog`
  → list of :class:`Problem`
* :func:`compile_catalog` (CSV → Parquet), :func:`write_catalog_csv`
* lookups: :func:`size_classes`, :func:`parts_rows`, :func:`part_dimension`,
  :func:`design_ratios`, :func:`records_of`
"""

from .io import (CatalogError, compile_catalog, load_design_catalog, load_design_table, load_parts_catalog,
                 write_catalog_csv)
from .lookup import design_ratios, part_dimension, parts_rows, records_of, size_classes
from .records import DesignRecord, PartsCatalogRow
from .validate import Problem, validate_catalog, validate_design_catalog, validate_parts_catalog

__all__ = [
    "CatalogError", "DesignRecord", "PartsCatalogRow", "Problem", "compile_catalog", "load_design_catalog",
    "load_design_table", "load_parts_catalog", "validate_catalog", "validate_design_catalog",
    "validate_parts_catalog", "write_catalog_csv", "design_ratios", "part_dimension", "parts_rows", "records_of",
    "size_classes",
]
