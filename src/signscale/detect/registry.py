"""The model registry: one Parquet row per trained detector (schema ``registry``).

The registry lives in a models folder (:class:`signscale.workspace.ModelsDir`): rows name the
model's ONNX file relative to that folder. Every change is a read-modify-write under an
exclusive lock file, written with :func:`signscale.schema.write_table` (temporary file +
rename), so a killed process leaves the previous registry intact and two writers never lose
each other's rows.

Promotion: at most one row per stage has ``promoted = true``; promoting a model sets the flag
(and ``promoted_at``), clears it on the stage's other rows (their files stay where they are),
and copies its ONNX file to ``<models>/<stage>.onnx`` (what ``signscale build`` loads).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from ..schema import atomic_write_bytes, read_table, write_table
from ..workspace import ModelsDir


class RegistryError(ValueError):
    """Unknown model id, duplicate id, or an unreadable registry file."""



def now_utc() -> datetime:
    return datetime.now(timezone.utc)


class Registry:
    """Read and update ``registry.parquet`` of a models folder.

    Args:
        location: the models folder, or the registry Parquet file itself (its folder is then
            the models folder).
    """

    def __init__(self, location: str | os.PathLike):
        p = Path(location)
        if p.suffix == ".parquet":
            self.path = p
            self.models = ModelsDir(p.parent)
        else:
            self.models = ModelsDir(p)
            self.path = self.models.registry

    @property
    def root(self) -> Path:
        return self.models.root

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".registry.lock", "a+") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def rows(self) -> list[dict[str, Any]]:
        """All rows, oldest first (empty when there is no registry file yet)."""
        if not self.path.exists():
            return []
        return read_table(self.path, "registry").to_pylist()

    def get(self, model_id: str) -> dict[str, Any]:
        for r in self.rows():
            if r["model_id"] == model_id:
                return r
        raise RegistryError(f"{self.path}: no model {model_id!r}")

    def promoted(self, stage: str) -> dict[str, Any] | None:
        """The promoted row of ``stage``, or None."""
        for r in self.rows():
            if r["stage"] == stage and r["promoted"]:
                return r
        return None

    def file(self, row: dict[str, Any]) -> Path:
        """Absolute path of a row's ONNX file.

        A registry is a manifest that may come from elsewhere, so its ``path`` is checked: it
        must be relative (to the registry's folder) and name a ``.onnx`` file. ``..`` is allowed,
        because ``signscale train --out DIR --registry OTHER`` keeps the registry in another
        folder than the models it lists.

        Raises:
            RegistryError: an absolute path, an empty one, or one that is no ``.onnx`` file name.
        """
        raw = str(row.get("path") or "")
        rel = raw.replace("\\", "/")
        where = f"{self.path}: model {row.get('model_id')!r}: file path {raw!r} refused"
        if not rel or "\x00" in rel or rel.startswith("/") or (len(rel) > 1 and rel[1] == ":"):
            raise RegistryError(f"{where}: it must be relative to {self.root}")
        target = (self.root / rel).resolve()
        if target.suffix.lower() != ".onnx":
            raise RegistryError(f"{where}: it does not name a .onnx file ({target})")
        return target

    def add(self, row: dict[str, Any]) -> dict[str, Any]:
        """Append one row (``created_at`` defaults to now, ``promoted`` to False).

        Raises:
            RegistryError: when the model id is already registered.
        """
        row = dict(row)
        row.setdefault("created_at", now_utc())
        row.setdefault("promoted", False)
        for key in ("params", "metrics", "files"):
            if not isinstance(row.get(key), str):
                row[key] = json.dumps(row.get(key) or {}, sort_keys=True, default=str)
        with self._locked():
            rows = self.rows()
            if any(r["model_id"] == row["model_id"] for r in rows):
                raise RegistryError(f"{self.path}: model {row['model_id']!r} already registered")
            rows.append(row)
            write_table(rows, self.path, "registry")
        return row

    def update(self, model_id: str, **changes: Any) -> dict[str, Any]:
        """Change fields of one row (e.g. ``metrics``, ``notes``); returns the new row."""
        with self._locked():
            rows = self.rows()
            hit = None
            for r in rows:
                if r["model_id"] == model_id:
                    for k, v in changes.items():
                        r[k] = json.dumps(v, sort_keys=True, default=str) if k in ("params", "metrics", "files") \
                            and not isinstance(v, str) else v
                    hit = r
            if hit is None:
                raise RegistryError(f"{self.path}: no model {model_id!r}")
            write_table(rows, self.path, "registry")
        return hit

    def promote(self, model_id: str, note: str | None = None) -> dict[str, Any]:
        """Make ``model_id`` its stage's promoted model (see module docstring)."""
        with self._locked():
            rows = self.rows()
            target = next((r for r in rows if r["model_id"] == model_id), None)
            if target is None:
                raise RegistryError(f"{self.path}: no model {model_id!r}")
            src = self.file(target)
            if not src.is_file():
                raise RegistryError(f"{self.path}: model {model_id!r}: file missing: {src}")
            atomic_write_bytes(self.models.current(target["stage"]), src.read_bytes())
            ts = now_utc()
            for r in rows:
                if r["stage"] == target["stage"]:
                    was = bool(r["promoted"])
                    r["promoted"] = r["model_id"] == model_id
                    if r["promoted"]:
                        r["promoted_at"] = ts
                        if note:
                            r["notes"] = f"{r['notes']}; {note}" if r.get("notes") else note
                    elif was:
                        msg = f"superseded by {model_id} at {ts.isoformat()}"
                        r["notes"] = f"{r['notes']}; {msg}" if r.get("notes") else msg
            write_table(rows, self.path, "registry")
        return next(r for r in rows if r["model_id"] == model_id)
