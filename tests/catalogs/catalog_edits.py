"""Editing one cell of a catalog CSV, as a user would in a spreadsheet."""

from __future__ import annotations

from pathlib import Path


def edit_cell(path: Path, line: int, column: str, value: str) -> None:
    """Set ``column`` of file line ``line`` (the header is line 1) to ``value``; the cells
    hold no quoted commas (the bundled catalogs')."""
    lines = path.read_text().rstrip("\n").split("\n")  # not splitlines(): it splits at U+2028 too
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
