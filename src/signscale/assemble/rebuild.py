"""Regenerate a run's assets from its (edited) tables — the tables are the editable source.

:func:`rebuild_from_tables` is pure: rows in (``signs`` and ``parts``), GLB bytes, signal
rows, failure rows and notes out. ``flows/assets.py`` reads and writes the run folder.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from ..catalogs.records import DesignRecord
from .gltf import asset_glb
from .signals import SignalError, signal_record
from .spec import SpecError, spec_from_rows


_SAFE_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,199}$")


def check_sign_id(sid: Any) -> str:
    """``sid`` if it is safe as a file name (``assets/<sign_id>.glb``), else :class:`SpecError`."""
    if not isinstance(sid, str) or not _SAFE_ID.match(sid):
        raise SpecError(f"sign id {sid!r} cannot name an asset file: use letters, digits, '.', '_' and '-' "
                        "(not starting with '.' or '-')")
    return sid


@dataclass
class RebuildResult:
    """What a rebuild produced.

    Attributes:
        assets: sign_id → GLB bytes.
        signals: rows of schema ``signals`` (one per rebuilt sign).
        failures: rows of schema ``failures`` (``image, stage='assemble', error, message``).
        skipped: ``{"sign_id", "reason"}`` for rows with nothing to build (status failed,
            no board size).
        conflicts: messages where ``signs`` and ``parts`` disagree (the ``signs`` value wins).
        failed_ids: sign ids whose asset could not be built.
    """

    assets: dict[str, bytes] = field(default_factory=dict)
    signals: list[dict[str, Any]] = field(default_factory=list)
    failures: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)
    conflicts: list[str] = field(default_factory=list)
    failed_ids: list[str] = field(default_factory=list)


def rebuild_from_tables(sign_rows: Iterable[Mapping[str, Any]], part_rows: Iterable[Mapping[str, Any]],
                        designs: Mapping[str, DesignRecord], *,
                        texture_for: Callable[[Mapping[str, Any], Any], np.ndarray | None] | None = None
                        ) -> RebuildResult:
    """Build every buildable sign of a run's tables.

    Args:
        sign_rows: rows of schema ``signs``.
        part_rows: rows of schema ``parts``.
        designs: design_id → record (the design catalog).
        texture_for: optional ``(sign_row, spec) -> RGB texture | None``; an exception it
            raises becomes that sign's failure (``error='texture'``).

    Returns:
        A :class:`RebuildResult`. A bad sign never stops the others.
    """
    parts_by_sign: dict[str, list[Mapping[str, Any]]] = {}
    for r in part_rows:
        parts_by_sign.setdefault(str(r.get("sign_id")), []).append(r)
    out = RebuildResult()
    seen: set[str] = set()
    for row in sign_rows:
        sid = row.get("sign_id")
        image = str(row.get("image") or "")

        def fail(error: str, message: str) -> None:
            out.failures.append({"image": image, "stage": "assemble", "error": error, "message": message,
                                 "input_sha256": row.get("input_sha256")})
            if sid and sid not in out.failed_ids:
                out.failed_ids.append(str(sid))

        if not sid:
            fail("no_sign_id", f"{image}: signs row without a sign_id")
            continue
        try:
            check_sign_id(sid)
        except SpecError as exc:
            out.failures.append({"image": image, "stage": "assemble", "error": "bad_sign_id", "message": str(exc),
                                 "input_sha256": row.get("input_sha256")})
            continue
        if sid in seen:
            fail("duplicate_sign_id", f"sign {sid!r}: more than one signs row; only the first is built")
            continue
        seen.add(sid)
        if row.get("status") == "failed":
            out.skipped.append({"sign_id": sid, "reason": "status failed"})
            continue
        if row.get("board_width_m") is None or row.get("board_height_m") is None:
            out.skipped.append({"sign_id": sid, "reason": "no board size"})
            continue
        did = row.get("design_id")
        rec = None
        if did:
            rec = designs.get(did)
            if rec is None:
                fail("unknown_design", f"sign {sid!r}: design_id {did!r} is not in the design catalog")
                continue
        try:
            spec = spec_from_rows(row, parts_by_sign.get(str(sid), []), design=rec, conflicts=out.conflicts)
        except SpecError as exc:
            fail("bad_spec", str(exc))
            continue
        tex = None
        if texture_for is not None:
            try:
                tex = texture_for(row, spec)
            except Exception as exc:  # a missing photo must not stop the batch
                fail("texture", f"sign {sid!r}: {type(exc).__name__}: {exc}")
                continue
        try:
            glb = asset_glb(spec, texture=tex)
            sig = signal_record(spec, sign_code=row.get("sign_code"))
        except (ValueError, SignalError) as exc:
            fail("export", f"sign {sid!r}: {exc}")
            continue
        out.assets[str(sid)] = glb
        out.signals.append(sig)
    return out
