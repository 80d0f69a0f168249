"""Shared fixtures of the assemble tests: design records per structure type, estimates, run folders."""

from __future__ import annotations

import pytest

from signscale.catalogs import load_design_catalog
from signscale.catalogs.records import DesignRecord


@pytest.fixture(scope="session")
def designs() -> dict[str, DesignRecord]:
    """design_id → record of the bundled design catalog."""
    return {r.design_id: r for r in load_design_catalog()}


@pytest.fixture(scope="session")
def design_by_type(designs) -> dict[str, DesignRecord]:
    """One record per structure type (the first in catalog order; roadside: a two-post one too)."""
    out: dict[str, DesignRecord] = {}
    for r in designs.values():
        key = r.structure_type if not (r.structure_type == "roadside" and r.column_count == 2) else "roadside2"
        out.setdefault(key, r)
    return out
