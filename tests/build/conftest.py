"""Fixtures of the build tests."""

from __future__ import annotations

import pytest

from signscale.build import run as br


@pytest.fixture
def full_disk_on(monkeypatch):
    """``full_disk_on(table)``: compacting that table fails as on a full disk (ENOSPC) until
    ``full_disk_on(None)``."""
    real = br._compact_table

    def arm(table: str | None) -> None:
        def failing(run, name, *a):
            if name == table:
                raise OSError(28, "No space left on device")
            return real(run, name, *a)

        monkeypatch.setattr(br, "_compact_table", real if table is None else failing)

    return arm
