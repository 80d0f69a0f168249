"""Build outputs on object storage (``--out`` as an fsspec URL).

The build always writes into a local *staging* run folder (``$SIGNSCALE_HOME/staging/<hash of
the URL>``), which keeps the lock, the crash safety and the resume logic local, and mirrors it
to the URL:

* at the start, the staging folder's commit records are settled with the URL (:meth:`RemoteRun.reconcile`:
  unpushed ones pushed, ones retired there dropped), committed batch records and part files
  are pulled from the URL, so a run on a new machine resumes from what is already there, and
  what killed runs left there (upload temporaries, part files without a record) is removed;
* after each committed batch, its part files, assets and commit record are pushed (commit
  record last);
* at the end, the compacted tables and the report are pushed (a table that is the file
  uploaded last time, still on the URL, is not: :meth:`RemoteRun.push_outputs`), and GLBs on
  the URL that the compacted ``signs.parquet`` does not refer to are removed (not the ones
  merely missing from this machine's staging folder).

Every object is uploaded to a temporary name and then moved into place, so readers of the
bucket never see a partial file (on stores without atomic rename, ``mv`` is copy + delete and
the temporary name still keeps partial uploads out of the final names).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pyarrow.parquet as pq

from .. import schema
from ..hashing import stat_stamp
from ..env import state_dir
from ..workspace import RunDir
from .run import KEY_COL, parse_record, read_record, replaced_batches


class RemoteRun:
    def __init__(self, url: str):
        import fsspec

        self.url = url.rstrip("/")
        self.fs, self.base = fsspec.core.url_to_fs(self.url)
        self.base = self.base.rstrip("/")
        digest = hashlib.sha256(self.url.encode()).hexdigest()[:16]
        self.local = RunDir(state_dir() / "staging" / digest)

    def _remote(self, rel: str) -> str:
        return f"{self.base}/{rel}"

    def pull(self) -> int:
        """Copy committed batches from the URL into the staging folder (missing ones only): the
        part files first, made durable (one ``syncfs``) with their folder, then the commit
        records, so that a pull killed half way, or a power loss, never leaves a record here
        whose part files are not. A pulled record is marked as uploaded (it is on the URL: gone
        from there later means retired)."""
        self.local.batches.mkdir(parents=True, exist_ok=True)
        remote_batches = self._remote(".batches")
        if not self.fs.exists(remote_batches):
            return 0
        parts, records = [], []
        for path in sorted(self.fs.find(remote_batches)):
            name = path.rsplit("/", 1)[-1]
            if not name.startswith(".") and not (self.local.batches / name).exists():
                (records if name.endswith(".done.json") else parts).append((path, name))
        done = []
        for path, name in parts:  # a part file alone is removed as uncommitted, if need be
            tmp, target = self.local.batches / f".{name}.pull", self.local.batches / name
            self.fs.get_file(path, str(tmp))
            tmp.replace(target)
            done.append(target)
        schema.sync_files(done)
        schema.fsync_dir(self.local.batches)
        staged = []
        for path, name in records:  # whole and durable before they are renamed into place
            tmp = self.local.batches / f".{name}.pull"
            self.fs.get_file(path, str(tmp))
            staged.append((tmp, self.local.batches / name))
        schema.sync_files([tmp for tmp, _ in staged])
        for tmp, target in staged:
            self._pushed(target.name[: -len(".done.json")]).touch()  # first: a kill between leaves
            tmp.replace(target)  # a marker without a record, which clean_uncommitted removes
        schema.fsync_dir(self.local.batches)
        return len(parts) + len(records)

    def clean_uploads(self) -> int:
        """Remove what killed runs left on the URL: upload temporaries (``.<name>.upload``) in
        its root and ``.batches``, and part files of batches without a commit record there (a
        killed upload or retire); stray files in ``assets/`` go with :meth:`prune_assets`."""
        n = 0
        for folder in ("", ".batches"):
            names = self._remote_names(folder)
            done = {m[: -len(".done.json")] for m in names if m.endswith(".done.json")}
            for name in names:
                upload = name.startswith(".") and name.endswith(".upload")
                orphan = folder == ".batches" and name.endswith(".parquet") and name.split(".", 1)[0] not in done
                if upload or orphan:
                    self.fs.rm(self._remote(f"{folder}/{name}" if folder else name))
                    n += 1
        return n

    def retire(self, batch_ids: list[str], tables: tuple[str, ...]) -> None:
        """Remove retired batches from the URL too (commit record first), so a later run does
        not pull them back beside the batches that replaced them."""
        for bid in batch_ids:
            for rel in [f".batches/{bid}.done.json"] + [f".batches/{bid}.{t}.parquet" for t in tables]:
                path = self._remote(rel)
                if self.fs.exists(path):
                    self.fs.rm(path)

    def clear_batches(self) -> None:
        """``--force``: forget the committed batches on the URL too."""
        path = self._remote(".batches")
        if self.fs.exists(path):
            self.fs.rm(path, recursive=True)

    def push(self, rel_paths: list[str]) -> None:
        """Upload files of the staging folder (paths relative to it), each atomically."""
        for rel in rel_paths:
            src = self.local.root / rel
            dst = self._remote(rel)
            parent = dst.rsplit("/", 1)[0]
            self.fs.makedirs(parent, exist_ok=True)
            tmp = f"{parent}/.{dst.rsplit('/', 1)[1]}.upload"
            self.fs.put_file(str(src), tmp)
            self.fs.mv(tmp, dst)

    def _pushed(self, batch_id: str) -> Path:
        """Local marker: this committed batch is on the URL (written after its commit record)."""
        return self.local.batches / f"{batch_id}.pushed"

    def push_batch(self, batch_id: str, assets: list[str], tables: tuple[str, ...]) -> None:
        self.push(assets + [f".batches/{batch_id}.{t}.parquet" for t in tables])
        self.push([f".batches/{batch_id}.done.json"])
        self._pushed(batch_id).touch()

    def _remote_names(self, folder: str) -> set[str]:
        """Names of the entries of ``folder`` on the URL (``""``: its root)."""
        path = self._remote(folder) if folder else self.base
        if not self.fs.isdir(path):
            return set()
        return {p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(path, detail=False)}

    def reconcile(self, tables: tuple[str, ...]) -> tuple[int, int]:
        """Before :meth:`pull`: settle the staging folder's commit records that the URL lacks.

        One that was pushed (its marker exists, also for a record pulled from the URL) was
        retired on the URL by a run elsewhere: it is dropped here, so it cannot stand beside the
        batch that replaced it. One that was never pushed (a run killed between its local
        commit and the upload) is pushed now, with its assets, unless a commit record on the URL
        already holds one of its inputs (another machine processed them since, perhaps with
        other settings): then it is dropped with its GLBs here, so its GLBs never overwrite
        that machine's. A batch made to replace one that is still on the URL (a build killed
        between the two) is pushed and the one it replaces retired there, as that build would
        have done. Returns (dropped, pushed).
        """
        on_url = self._remote_names(".batches")
        url_keys: dict[str, list[str]] | None = None  # the URL's records' inputs, read when needed
        dropped = pushed = 0
        for manifest in sorted(self.local.batches.glob("*.done.json")):
            bid = manifest.name[: -len(".done.json")]
            marker = self._pushed(bid)
            if manifest.name in on_url:
                marker.touch()
                continue
            if marker.exists():
                manifest.unlink()
                marker.unlink()
                dropped += 1
                continue
            doc = read_record(manifest)
            if doc is None:  # damaged: never uploaded; the plan removes it and redoes its batch
                continue
            replaced = [a for a in replaced_batches(doc) if f"{a}.done.json" in on_url]  # what it stands for there
            if url_keys is None:
                url_keys = self._url_record_keys(on_url)
            ours = {f"{a}.done.json" for a in replaced}
            elsewhere = {k for name, keys in url_keys.items() if name not in ours for k in keys}
            if elsewhere.intersection(doc["keys"]):
                manifest.unlink()
                for a in self._batch_assets(bid, doc["keys"]):
                    (self.local.root / a).unlink(missing_ok=True)
                dropped += 1
                continue
            if replaced:
                self.push_replacement(bid, replaced, tables)
                self.retire(replaced, tables)
            else:
                self.push_batch(bid, [a for a in self._batch_assets(bid, doc["keys"]) if (self.local.root / a).is_file()],
                                tables)
            pushed += 1
        return dropped, pushed

    def _batch_assets(self, bid: str, keys: list[str]) -> list[str]:
        """The GLBs of the inputs ``keys`` in a staged batch's signs part file (a replacement's
        part files are those of the batch it replaced: they hold rows of other inputs too)."""
        signs = self.local.batches / f"{bid}.signs.parquet"
        if not signs.is_file():
            return []
        want = set(keys)
        t = pq.read_table(signs, columns=["asset", KEY_COL])
        return [a for a, k in zip(t.column("asset").to_pylist(), t.column(KEY_COL).to_pylist()) if a and k in want]

    def _url_record_keys(self, names: set[str]) -> dict[str, list[str]]:
        """Record name → its input keys, for the commit records ``names`` in the URL's
        ``.batches``. A record is never rewritten once committed (a batch that changes is
        replaced under a new id), so the staging folder's copy of a name is read where it has
        one that parses, and the others are fetched in one batched request (``fs.cat``;
        concurrent on async stores). A record gone meanwhile holds none, one that does not
        parse neither; any other error of the store is raised: reading a record as empty could
        let a stale batch overwrite another machine's GLBs."""
        out: dict[str, list[str]] = {}
        fetch = []
        for name in sorted(n for n in names if n.endswith(".done.json")):
            doc = read_record(self.local.batches / name)
            if doc is not None:
                out[name] = doc["keys"]
            else:
                fetch.append(self._remote(f".batches/{name}"))
        if fetch:
            for path, data in self.fs.cat(fetch, on_error="return").items():
                if isinstance(data, FileNotFoundError):
                    continue
                if isinstance(data, BaseException):
                    raise data
                name = path.rsplit("/", 1)[-1]
                doc = parse_record(data, name)[0]
                if doc is not None:
                    out[name] = doc["keys"]
        return out

    def push_replacement(self, batch_id: str, replaced: list[str], tables: tuple[str, ...]) -> None:
        """Upload a batch made to replace others (:func:`~signscale.build.run.forget_inputs`):
        its part files are those of the batches it stands for (``replaced``, any order), so they
        are copied on the URL from one whose are still there (no upload), else uploaded; its
        commit record last. It has no GLBs of its own: its inputs' GLBs are on the URL already."""
        for t in tables:
            rel = f".batches/{batch_id}.{t}.parquet"
            for src in replaced:
                try:
                    self.fs.copy(self._remote(f".batches/{src}.{t}.parquet"), self._remote(rel))
                    break
                except FileNotFoundError:
                    continue
            else:
                self.push([rel])
        self.push([f".batches/{batch_id}.done.json"])
        self._pushed(batch_id).touch()

    def push_outputs(self, names: list[str]) -> list[str]:
        """Upload the top-level outputs ``names`` of the staging folder, except those that are
        the very files uploaded last time (their :func:`~signscale.hashing.stat_stamp` here
        as recorded in ``.pushed_outputs.json`` after that upload) and that are still the
        objects that upload made (the same size and version fields, ETag or generation, and
        times on the URL): a build that kept its tables (nothing new) uploads its report only.
        Returns the names uploaded."""
        try:
            done = json.loads(self.local.pushed_outputs.read_text())
            if not isinstance(done, dict):
                done = {}
        except (OSError, ValueError):
            done = {}
        todo, record = [], {}
        for name in names:
            path = self.local.root / name
            try:
                ident = list(stat_stamp(path.stat()))
            except FileNotFoundError:
                continue
            last = done.get(name)
            if not isinstance(last, dict) or last.get("local") != ident or last.get("remote") is None \
                    or last["remote"] != self._remote_version(name):
                todo.append(name)
            record[name] = {"local": ident, "remote": None if name in todo else last["remote"]}
        self.push(todo)
        for name in todo:
            record[name]["remote"] = self._remote_version(name)
        schema.atomic_write_json(self.local.pushed_outputs, record)
        return todo

    def _remote_version(self, rel: str) -> str | None:
        """The object at ``rel`` as the URL lists it: its size with every version and time field
        present (:data:`~signscale.build.inputs.STORE_VERSION_FIELDS`, ``STORE_TIME_FIELDS``);
        None when it is not there."""
        from .inputs import STORE_TIME_FIELDS, STORE_VERSION_FIELDS

        try:
            info = self.fs.info(self._remote(rel))
        except FileNotFoundError:
            return None
        fields = [f"size={info.get('size')}"] + [f"{k}={info[k]}" for k in (*STORE_VERSION_FIELDS, *STORE_TIME_FIELDS)
                                                  if info.get(k) is not None]
        return ":".join(fields)

    def prune_assets(self, keep: set[str]) -> None:
        remote_assets = self._remote("assets")
        if not self.fs.exists(remote_assets):
            return
        for path in self.fs.find(remote_assets):
            rel = "assets/" + path.rsplit("/", 1)[-1]
            if rel not in keep:
                self.fs.rm(path)
