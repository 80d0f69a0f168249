"""Build outputs on object storage (``--out`` as an fsspec URL).

The build always writes into a local *staging* run folder (``$SIGNSCALE_HOME/staging/<hash of
the URL>``), which keeps the lock, the crash safety and the resume logic local, and mirrors it
to the URL:

* at the start, committed batch records and part files are pulled from the URL, so a run on a
  new machine resumes from what is already there, and upload temporaries a killed run left
  there are removed;
* after each committed batch, its part files, assets and commit record are pushed (commit
  record last);
* at the end, the compacted tables and the report are pushed.

Every object is uploaded to a temporary name and then moved into place, so readers of the
bucket never see a partial file (on stores without atomic rename, ``mv`` is copy + delete and
the temporary name still keeps partial uploads out of the final names).
"""

from __future__ import annotations

import hashlib

from ..env import state_dir
from ..workspace import RunDir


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
        """Copy committed batches from the URL into the staging folder (missing ones only)."""
        self.local.batches.mkdir(parents=True, exist_ok=True)
        remote_batches = self._remote(".batches")
        if not self.fs.exists(remote_batches):
            return 0
        n = 0
        for path in sorted(self.fs.find(remote_batches)):
            name = path.rsplit("/", 1)[-1]
            if name.startswith("."):
                continue
            target = self.local.batches / name
            if not target.exists():
                tmp = target.with_name(f".{name}.pull")
                self.fs.get_file(path, str(tmp))
                tmp.replace(target)
                n += 1
        return n

    def clean_uploads(self) -> int:
        """Remove the temporaries (``.<name>.upload``) of uploads a killed run left on the URL,
        in its root and ``.batches`` (stray ones in ``assets/`` go with :meth:`prune_assets`)."""
        n = 0
        for folder in (self.base, self._remote(".batches")):
            if not self.fs.isdir(folder):
                continue
            for path in self.fs.ls(folder, detail=False):
                name = path.rstrip("/").rsplit("/", 1)[-1]
                if name.startswith(".") and name.endswith(".upload"):
                    self.fs.rm(path)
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

    def push_batch(self, batch_id: str, assets: list[str], tables: tuple[str, ...]) -> None:
        self.push(assets + [f".batches/{batch_id}.{t}.parquet" for t in tables])
        self.push([f".batches/{batch_id}.done.json"])

    def push_outputs(self, names: list[str]) -> None:
        self.push([n for n in names if (self.local.root / n).exists()])

    def prune_assets(self, keep: set[str]) -> None:
        remote_assets = self._remote("assets")
        if not self.fs.exists(remote_assets):
            return
        for path in self.fs.find(remote_assets):
            rel = "assets/" + path.rsplit("/", 1)[-1]
            if rel not in keep:
                self.fs.rm(path)


def local_assets(run: RunDir) -> set[str]:
    return {f"assets/{p.name}" for p in run.assets.glob("*.glb")} if run.assets.is_dir() else set()
