"""Randomized sequences of builds over a shared URL (2 machines) or a local run folder, with
the fake per-image pipeline of test_remote_turns.py. run_sequence(steps, mode) returns
None or a description of the first invariant violation."""

from __future__ import annotations

import hashlib
import io
import os
import random
import shutil
import tempfile
import traceback
from pathlib import Path

import fsspec
import pyarrow.parquet as pq
import pytest
from fsspec.implementations.memory import MemoryFileSystem

from flows import build_assets as fb
from signscale import schema
from signscale.build import run as br
from signscale.build.pipeline import BuildContext
from signscale.build.remote import RemoteRun
import test_remote_turns
from test_remote_turns import _BackendError, _submit

KILL_TARGETS = [("remote", "push_batch"), ("remote", "push_replacement"), ("remote", "retire"), ("remote", "pull"),
                ("schema", "atomic_write_json"), ("run", "commit_batch")]
LOCAL_KILL_TARGETS = [("schema", "atomic_write_json"), ("run", "commit_batch")]
if os.environ.get("EXTRA_KILLS") == "1":  # finer points: inside uploads, removals, pulls, replacements
    KILL_TARGETS = KILL_TARGETS + [("memfs", "rm"), ("memfs", "cp_file"), ("memfs", "get_file"),
                                   ("memfs", "put_file"), ("remote", "push"), ("run", "_replace_batch"),
                                   ("run", "_link_or_copy"), ("schema", "atomic_write_files")]
    LOCAL_KILL_TARGETS = LOCAL_KILL_TARGETS + [("run", "_replace_batch"), ("run", "_link_or_copy"),
                                               ("schema", "atomic_write_files"), ("schema", "write_table")]


def gen_steps(rng: random.Random, mode: str, n_images: int, n_steps: int) -> list[tuple]:
    steps = [("build", False, rng.randint(1, 3))]
    for _ in range(n_steps):
        kinds = ["build", "build_tex", "remove", "restore", "change", "unreadable", "readable", "kill", "flaky"]
        weights = [3, 2, 2, 2, 1, 2, 2, 3, 2]
        if mode == "url":
            kinds.append("switch")
            weights.append(2)
        k = rng.choices(kinds, weights)[0]
        i = rng.randrange(n_images)
        bs = rng.randint(1, 3)
        if k == "build":
            steps.append(("build", None, bs))
        elif k == "build_tex":
            steps.append(("build", rng.random() < 0.5, bs))
        elif k == "kill":
            targets = KILL_TARGETS if mode == "url" else LOCAL_KILL_TARGETS
            steps.append(("kill", rng.choice(targets), rng.randint(1, 12 if os.environ.get("EXTRA_KILLS") == "1" else 6), rng.choice([None, True, False]), bs))
        elif k == "switch":
            steps.append(("switch",))
        else:
            steps.append((k, i))
    steps.append(("build", None, 2))
    steps.append(("build", None, 2))
    return steps


class World:
    def __init__(self, mode: str, n_images: int, tmp: Path):
        self.mode, self.n, self.tmp = mode, n_images, tmp
        self.mp = pytest.MonkeyPatch()
        self.mp.setattr(BuildContext, "resources", lambda self, refresh=False: {})
        self.fs = fsspec.filesystem("memory")
        tag = f"{os.getpid()}-{tmp.name}"
        self.machine = "a"
        self.unreadable: set[str] = set()
        # inputs whose read in the worker fails in the next build only (listed and keyed fine
        # by the plan: gone or locked in between, a transient error of the store)
        self.flaky: set[str] = set()
        self.version = {f"im{i}.jpg": 0 for i in range(n_images)}
        self.present = {f"im{i}.jpg" for i in range(n_images)}
        if mode == "url":
            self.in_base = f"/in-{tag}"
            self.images, self.out = f"memory://in-{tag}", f"memory://out-{tag}"
            self.out_base = f"/out-{tag}"
            real_open = MemoryFileSystem._open
            world = self

            def flaky(fs, path, mode="rb", **kw):
                if mode.startswith("r") and path.startswith(world.in_base) and path.rsplit("/", 1)[-1] in world.unreadable:
                    # a new request id each time, as an object store's message has it
                    raise _BackendError(f"503 Slow Down (request id {os.urandom(6).hex()})")
                return real_open(fs, path, mode, **kw)

            self.mp.setattr(MemoryFileSystem, "_open", flaky)
        else:
            self.in_dir = tmp / "in"
            self.in_dir.mkdir()
            self.images, self.out = str(self.in_dir), str(tmp / "out")
            real_sha = br.sha256_input
            world = self

            def sha(item, *a, **kw):
                if item.rel in world.unreadable:
                    raise PermissionError(13, "Permission denied")
                return real_sha(item, *a, **kw)

            self.mp.setattr(br, "sha256_input", sha)
        for name in self.present:
            self._write(name)
        self.on(self.machine)
        self.texture = False
        # model: (image, "content", sha) or (image, "problem") -> texture, as of the last completed build
        self.committed: dict[tuple, bool] = {}
        self.possible: dict[str, set[str]] = {f"im{i}.jpg": set() for i in range(n_images)}
        self.exact: dict[str, bool] = {f"im{i}.jpg": True for i in range(n_images)}
        self.killed_since = False

    def data(self, name: str) -> bytes:
        return f"jpeg {name} v{self.version[name]}".encode()

    def sha(self, name: str) -> str:
        return hashlib.sha256(self.data(name)).hexdigest()

    def _write(self, name):
        if self.mode == "url":
            self.fs.pipe_file(f"{self.in_base}/{name}", self.data(name))
        else:
            (self.in_dir / name).write_bytes(self.data(name))

    def _rm(self, name):
        if self.mode == "url":
            self.fs.rm(f"{self.in_base}/{name}")
        else:
            (self.in_dir / name).unlink()

    def _touch(self, name):  # as a chmod would: the local stamp (ctime) changes
        if self.mode != "url":
            p = self.in_dir / name
            os.chmod(p, 0o600 if name in self.unreadable else 0o644)

    def on(self, machine):
        self.machine = machine
        self.mp.setenv("SIGNSCALE_HOME", str(self.tmp / f"home-{machine}"))

    def close(self):
        self.mp.undo()
        if self.mode == "url":
            for d in (self.in_base, self.out_base):
                if self.fs.exists(d):
                    self.fs.rm(d, recursive=True)

    # ---- reading what the build left
    def _read_out(self, name) -> list[dict]:
        if self.mode == "url":
            return pq.read_table(io.BytesIO(self.fs.cat_file(f"{self.out_base}/{name}"))).to_pylist()
        return pq.read_table(Path(self.out) / name).to_pylist()

    def _asset(self, rel) -> bytes | None:
        if self.mode == "url":
            p = f"{self.out_base}/{rel}"
            return self.fs.cat_file(p) if self.fs.exists(p) else None
        p = Path(self.out) / rel
        return p.read_bytes() if p.is_file() else None

    def expected_processed(self, tex) -> int:
        n = 0
        for name in sorted(self.present):
            k = (name, "problem") if name in self.unreadable else (name, "content", self.sha(name))
            if self.committed.get(k) != tex:
                n += 1
        return n

    def check(self, report, tex, expect_processed, flaky=frozenset()) -> list[str]:
        errs = []
        worker_failed: set[str] = set()
        signs = self._read_out("signs.parquet")
        fails = self._read_out("failures.parquet")
        ids = [s["sign_id"] for s in signs]
        if len(ids) != len(set(ids)):
            errs.append(f"duplicate sign_id: {sorted(i for i in ids if ids.count(i) > 1)}")
        for s in signs:
            glb = self._asset(s["asset"])
            want = f"made with {s['basis']}".encode()
            if glb is None:
                errs.append(f"{s['image']}: GLB {s['asset']} missing")
            elif glb != want:
                errs.append(f"{s['image']}: row says {s['basis']}, GLB says {glb.decode()}")
        by_img: dict[str, list[dict]] = {}
        for s in signs:
            by_img.setdefault(s["image"], []).append(s)
        fby: dict[str, list[dict]] = {}
        for f in fails:
            fby.setdefault(f["image"], []).append(f)
        for name in sorted(self.version):
            rows, frows = by_img.get(name, []), fby.get(name, [])
            if name not in self.present:
                if rows or frows:
                    errs.append(f"{name} removed but has {len(rows)} sign rows, {len(frows)} failure rows")
            elif name in self.unreadable:
                if len(frows) != 1:
                    errs.append(f"{name} unreadable: {len(frows)} failure rows")
                if len(rows) > 1:
                    errs.append(f"{name} unreadable: {len(rows)} sign rows")
                for r in rows:
                    if r["input_sha256"] not in self.possible[name]:
                        errs.append(f"{name} unreadable: kept row of unexpected bytes")
                if self.exact[name] and self.possible[name] and len(rows) != 1:
                    errs.append(f"{name} unreadable: its committed results ({len(self.possible[name])}) "
                                f"not kept ({len(rows)} rows)")
            elif name in flaky and (frows or (expect_processed is not None and
                                              self.committed.get((name, "content", self.sha(name))) != tex)):
                # processed in this build (when the model knows it, it must have been): the worker's
                # failed read is its one row, its earlier results gone (other bytes, other
                # settings, or none), and the next build redoes it
                worker_failed.add(name)
                if len(frows) != 1 or "Error(" not in frows[0]["message"] or rows:
                    errs.append(f"{name} failed its read in the worker: rows {len(rows)}, failures "
                                f"{[f['message'] for f in frows]}")
            else:
                good = [r for r in rows if r["input_sha256"] == self.sha(name) and r["basis"] == f"texture={tex}"]
                if len(rows) != 1 or len(good) != 1 or frows:
                    errs.append(f"{name} readable: rows {[(r['input_sha256'][:6], r['basis']) for r in rows]} "
                                f"want ({self.sha(name)[:6]}, texture={tex}); failures {[f['message'] for f in frows]}")
        # images.parquet: one row per listed input, its counts and outcome those of the tables
        per_image = {r["image"]: r for r in self._read_out("images.parquet")}
        if sorted(per_image) != sorted(self.present):
            errs.append(f"images.parquet lists {sorted(per_image)}, present {sorted(self.present)}")
        for name, r in per_image.items():
            n_s, n_f = len(by_img.get(name, [])), len(fby.get(name, []))
            want = "signs" if n_s else "failed" if n_f else "no_sign"
            if (r["signs"], r["failures"], r["outcome"]) != (n_s, n_f, want):
                errs.append(f"images.parquet {name}: {r['signs']}, {r['failures']}, {r['outcome']}; tables {n_s}, {n_f}")
            if (r["input_sha256"] is None) != (name in self.unreadable):
                errs.append(f"images.parquet {name}: input_sha256 {r['input_sha256']}")
        if expect_processed is not None and report["processed"] != expect_processed:
            errs.append(f"processed {report['processed']}, expected {expect_processed}")
        # this machine's staging folder / run folder: its signs' GLBs are there
        # after a completed build, each input key is in one commit record (URL's and this machine's)
        import json as _json
        recs = []
        if self.mode == "url":
            for path in self.fs.find(f"{self.out_base}/.batches"):
                if path.endswith(".done.json") and not path.rsplit("/", 1)[-1].startswith("."):
                    recs.append(("url", _json.loads(self.fs.cat_file(path))))
        stg = RemoteRun(self.out).local if self.mode == "url" else None
        bdir = (stg.batches if stg else Path(self.out) / ".batches")
        for p in bdir.glob("*.done.json"):
            recs.append(("local", _json.loads(p.read_bytes())))
        for where in ("url", "local"):
            cnt = {}
            for w, d in recs:
                if w == where:
                    for k in d["keys"]:
                        cnt[k] = cnt.get(k, 0) + 1
            dup = [k for k, c in cnt.items() if c > 1]
            if dup:
                errs.append(f"{len(dup)} keys in several {where} commit records")
        if self.mode == "url":
            u = sorted(d["batch_id"] for w, d in recs if w == "url")
            l = sorted(d["batch_id"] for w, d in recs if w == "local")
            if u != l:
                errs.append(f"staging records differ from the URL's: only here {sorted(set(l)-set(u))}, only there {sorted(set(u)-set(l))}")
        # (a URL's machines pull records and part files, not GLBs: checked locally only)
        staged = Path(self.out)
        for s in (pq.read_table(staged / "signs.parquet").to_pylist() if self.mode != "url" else []):
            if s["asset"] and not (staged / s["asset"]).is_file():
                errs.append(f"staged GLB of {s['image']} missing on machine {self.machine}")
        # update the model from this (checked) outcome
        self.committed = {}
        for name in self.present:
            if name in self.unreadable:
                self.committed[(name, "problem")] = tex
                for r in by_img.get(name, []):
                    self.committed[(name, "content", r["input_sha256"])] = r["basis"] == "texture=True"
            elif name in worker_failed:  # nothing of it committed as read: redone next time
                self.possible[name] = set()
                self.exact[name] = True
            else:
                self.committed[(name, "content", self.sha(name))] = tex
                self.possible[name] = {self.sha(name)}
                self.exact[name] = True
        for name in self.version:
            if name not in self.present:
                self.possible[name] = set()
                self.exact[name] = True
        return errs

    def build(self, tex, bs, kill=None):
        if tex is None:
            tex = self.texture
        expect = None if self.killed_since else self.expected_processed(tex)
        mp2 = pytest.MonkeyPatch()
        calls = [0]
        if kill:
            (where, fn), nth = kill
            target = {"remote": RemoteRun, "schema": schema, "run": br, "memfs": MemoryFileSystem}[where]
            real = getattr(target, fn)

            def killed(*a, **kw):
                calls[0] += 1
                if calls[0] == nth:
                    raise KeyboardInterrupt(f"killed in {fn} #{nth}")
                return real(*a, **kw)

            mp2.setattr(target, fn, killed)
        flaky, self.flaky = self.flaky - self.unreadable, set()
        real_read = test_remote_turns.read_bytes

        def worker_read(it, limit):
            if it.rel in flaky:
                if self.mode == "url":
                    raise _BackendError(f"500 Internal Error (request id {os.urandom(6).hex()})")
                raise FileNotFoundError(2, "No such file or directory")
            return real_read(it, limit)

        mp2.setattr(test_remote_turns, "read_bytes", worker_read)
        try:
            report = fb.run_build(self.images, self.out, workers=1, executor="threads", batch_size=bs,
                                  submit=_submit, texture=tex)
        except KeyboardInterrupt:
            mp2.undo()
            self.texture = tex
            self.killed_since = True
            for name in self.present:
                if name not in self.unreadable:
                    self.possible[name].add(self.sha(name))
                    self.exact[name] = False
            for name in self.version:
                if name not in self.present:
                    self.exact[name] = False
            return "killed", []
        finally:
            mp2.undo()
        self.texture = tex
        errs = self.check(report, tex, expect, flaky)
        self.killed_since = False
        return report, errs

    def apply(self, step):
        k = step[0]
        if k == "build":
            return self.build(step[1], step[2])
        if k == "kill":
            _, target, nth, tex, bs = step
            return self.build(tex, bs, kill=(target, nth))
        if k == "switch":
            self.on("b" if self.machine == "a" else "a")
            return None, []
        name = f"im{step[1]}.jpg"
        if k == "remove":
            if name in self.present and len(self.present) > 1:
                self._rm(name)
                self.present.discard(name)
        elif k == "restore":
            if name not in self.present:
                self.present.add(name)
                self._write(name)
        elif k == "change":
            if name in self.present:
                self.version[name] += 1
                self._write(name)
        elif k == "unreadable":
            if name in self.present and name not in self.unreadable:
                self.unreadable.add(name)
                self._touch(name)
        elif k == "flaky":
            if name in self.present and name not in self.unreadable:
                self.flaky.add(name)
        elif k == "readable":
            if name in self.unreadable:
                self.unreadable.discard(name)
                if name in self.present:
                    self._touch(name)
        return None, []


def run_sequence(steps, mode, n_images, keep_tmp=False):
    tmp = Path(tempfile.mkdtemp(prefix="rs-"))
    w = World(mode, n_images, tmp)
    try:
        for i, step in enumerate(steps):
            try:
                _, errs = w.apply(step)
            except Exception as exc:  # noqa: BLE001
                return i, [f"exception {type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}"]
            if errs:
                return i, errs
        return None
    finally:
        w.close()
        if not keep_tmp:
            shutil.rmtree(tmp, ignore_errors=True)


def shrink(steps, mode, n_images, pred):
    """Greedy: drop steps (not the first build) while pred(result) keeps holding."""
    cur = list(steps)
    changed = True
    while changed:
        changed = False
        i = 0
        while i < len(cur):
            cand = cur[:i] + cur[i + 1:]
            res = run_sequence(cand, mode, n_images)
            if res is not None and pred(res):
                cur = cand[: res[0] + 1]
                changed = True
            else:
                i += 1
    return cur
