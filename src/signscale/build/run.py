"""Batch logic of ``signscale build``: plan, resume, commit per batch, compact, lock, report.

Layout of a run folder (``signscale.workspace.RunDir``)::

    DIR/signs.parquet parts.parquet failures.parquet signals.parquet signals.xodr.xml report.json
    DIR/assets/<sign_id>.glb
    DIR/.batches/<batch_id>.<table>.parquet   one part file per batch and table
    DIR/.batches/<batch_id>.done.json         written last: the batch's commit record
    DIR/.lock                                 held (flock) while a build writes
    DIR/.input_stamps.parquet                 each input's listing stamp and sha256, for the next plan
    DIR/.compacted.json                       what the top-level tables were compacted from

Crash safety: a batch counts only once its ``done.json`` exists (written atomically after
its part files and assets). A run killed at any point leaves at most an uncommitted batch,
whose part files are removed and redone on the next run, and possibly atomic-write
temporaries (``.<name>.*.tmp``), which the next run removes too. The top-level tables are derived
from the committed batches by :func:`compact`, filtered to the inputs present now, so a
resumed run ends with exactly the rows of an uninterrupted run.

Inputs are keyed by content: key = sha256(relative path, sha256(bytes)). A rerun skips keys
already committed; ``force`` clears the batches and assets first. A rerun does not read an
input whose listing stamp is the one recorded when it was hashed (:func:`read_stamps`).
"""

from __future__ import annotations

import collections
import errno
import fcntl
import hashlib
import itertools
import json
import os
import re
import shutil
import time
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

import pyarrow as pa
import pyarrow.parquet as pq

from .. import hashing, schema
from ..workspace import RunDir
from .inputs import InputItem, item_key, list_images, read_failure, read_failure_kind, root_id, sha256_input
from .load import MAX_BYTES
from .pipeline import BuildContext, ImageResult, pin_threads_on_dask_worker, process_image

TABLES = ("signs", "parts", "failures", "signals")
KEY_COL = "_key"


class BuildLockedError(RuntimeError):
    """Another build holds the run folder's lock."""


class EmptyImageRootError(FileNotFoundError):
    """The image root lists no image while the run folder holds committed results."""


#: tries of a build to take a held lock, and the wait between them (seconds)
LOCK_TRIES, LOCK_RETRY_S = 5, 0.1


class BuildLock:
    """An exclusive advisory lock on the run folder (released automatically if the holder dies)."""

    def __init__(self, run: RunDir):
        self.run = run
        self._fh = None

    def __enter__(self) -> "BuildLock":
        self.run.root.mkdir(parents=True, exist_ok=True)
        fh = open(self.run.lock, "a+")
        for attempt in range(LOCK_TRIES):
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                if attempt == LOCK_TRIES - 1:
                    raise self._held(fh) from None
                # another command's check holds it shared for an instant (check_free): a build
                # holds it for its whole run, so a short wait tells the two apart
                time.sleep(LOCK_RETRY_S)
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} since {time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
        fh.flush()
        self._fh = fh
        return self

    def _held(self, fh) -> BuildLockedError:
        """The error for a lock another build holds (``fh``: the lock file, closed here)."""
        fh.seek(0)
        holder = fh.read().strip() or "unknown"
        fh.close()
        return BuildLockedError(f"another build is writing to {self.run.root} (holder: {holder}); "
                                "wait for it to finish")

    def check_free(self) -> None:
        """Raise :class:`BuildLockedError` if another build holds the lock now, creating and
        taking nothing (a check before a slow start; taking the lock decides)."""
        try:
            fh = open(self.run.lock)
        except OSError:  # no lock file (no build wrote here), or not readable: taking it decides
            return
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                fh.close()
                return
            raise self._held(fh) from None
        fh.close()  # closing releases the shared lock

    def __exit__(self, *exc) -> None:
        if self._fh is not None:
            fcntl.flock(self._fh.fileno(), fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None


def preflight(images: str, out: str, camera: str | None = None, model: str | None = None) -> None:
    """The whole-run checks of ``signscale build``, made before anything slow starts (Prefect,
    the worker processes, the detectors), so that a wrong argument fails in a second or two,
    not after the half minute a start takes: IMAGES is a folder, ``out`` is not a file nor
    below one and no other build holds its lock (a local ``out``; a URL's staging folder is
    checked by the build), the camera file's header (:func:`~.cameras.check_camera_file`:
    its rows are read once, by the build), the models folder has ``scene.onnx``.
    Nothing is created or written. The build makes each check again where it decides (a lock
    free now may be taken before the build takes it).

    Raises:
        FileNotFoundError, NotADirectoryError, BuildLockedError, CameraFileError, ModelError.
    """
    from ..detect.onnx import check_models_dir
    from ..workspace import check_output_folder, models_dir
    from .cameras import check_camera_file
    from .inputs import check_image_root, is_url, local_path

    check_image_root(images)
    if not is_url(out):
        BuildLock(RunDir(check_output_folder(local_path(out)))).check_free()
    check_camera_file(camera)
    check_models_dir(model or models_dir())


@dataclass(frozen=True)
class PlannedItem:
    rel: str
    url: str
    key: str
    sha256: str | None
    problem: str | None = None
    work: str = ""  # the work key (work_key): the input and the settings it is processed with
    #: the listing's stamp of the input when ``sha256`` may be reused for it on a later build
    #: (:func:`keyed_inputs`), else None; cleared in the plan :func:`plan_build` returns, once
    #: :func:`write_stamps` has recorded it
    stamp: str | None = None
    hashed: bool = False  # its bytes were read and hashed by this plan (not taken from a stamp)
    read_failed: bool = False  # listed, but reading it failed (problem says why)

    @property
    def work_id(self) -> str:
        return self.work or self.key


@dataclass
class Plan:
    items: list[PlannedItem]  # every input present now, in path order
    pending: list[PlannedItem]  # those not yet committed with the current settings
    #: inputs committed with other settings (models, catalogs, calibration, texture, camera row)
    #: than this build's: redone (and their earlier batches retired) unless keep_changed
    changed: list[PlannedItem] = field(default_factory=list)
    keep_changed: bool = False
    #: ids of the batches whose commit records this plan removed: retired for the changed
    #: inputs, or replaced by a batch without the inputs no longer listed (:func:`forget_inputs`)
    retired: list[str] = field(default_factory=list)
    #: committed results forgotten because no listed input has their key any more: the input
    #: removed, renamed or changed (its old key), or read again after a failed read (the
    #: failure's key)
    removed_inputs: int = 0
    #: ids of the batches made by :func:`forget_inputs` to replace retired ones (their records
    #: may have been retired in turn, for changed settings)
    replacements: list[str] = field(default_factory=list)
    #: (key, index in ``items``) of the committed results of inputs listed but unreadable this
    #: time (an outage of the store, a permission): kept in the tables, with their GLBs, beside
    #: the input's failure row, instead of being forgotten
    kept: list[tuple[str, int]] = field(default_factory=list)

    @property
    def hashed(self) -> int:
        """Inputs whose bytes this plan read and hashed."""
        return sum(it.hashed for it in self.items)

    @property
    def stamp_reused(self) -> int:
        """Inputs keyed from an earlier build's hash, their stamps unchanged (not read)."""
        return sum(it.sha256 is not None and not it.hashed for it in self.items)

    def batches(self, size: int, tail: int = 0) -> Iterator[list[PlannedItem]]:
        """The pending items in batches of ``size`` (see :func:`batch_sizes` for ``tail``)."""
        i = 0
        for n in batch_sizes(len(self.pending), size, tail):
            yield self.pending[i:i + n]
            i += n


def batch_sizes(n: int, size: int, tail: int = 0) -> list[int]:
    """Sizes of the batches of ``n`` items: ``size`` each; with ``tail`` > 0 the last
    ``2 × size`` items are split in halves until at most ``2 × tail`` are left, the last batch
    (64, 64, 64, 54, 27, 14, 7, 6 for 300 items, size 64, tail 4).

    Why: the build commits a batch when its last image is done, and the commit of the run's
    last batch (its GLBs, four part files, fsyncs) and the last chunks the workers finish one
    after the other are time the cores sit idle; with a shrinking tail the last commit is that
    of a few images and every batch before it is committed while the next one runs."""
    size = max(1, int(size))
    out: list[int] = []
    while n > 0:
        if tail <= 0 or n > 2 * size:
            take = min(size, n)
        elif n > 2 * tail:
            take = min(size, (n + 1) // 2)
        else:
            take = min(size, n)
        out.append(take)
        n -= take
    return out


#: the clock of the racy window (tests move it): a file whose stamp shows a change less than
#: :data:`signscale.hashing.RACY_S` before it was hashed is hashed again on the next build (a
#: rewrite right after the hash could leave a stamp whose times did not tick)
_now = time.time


def _item_key(item: InputItem) -> PlannedItem:
    if item.problem:
        key = hashlib.sha256(f"{item.rel}\0problem\0{item.problem}".encode()).hexdigest()
        return PlannedItem(item.rel, item.url, key, None, item.problem)
    hashed_at = _now()
    try:
        sha = sha256_input(item, MAX_BYTES)  # = sha256(read_bytes(item, MAX_BYTES)), in pieces
    except Exception as exc:
        why = read_failure(item, exc)
        if why is None:
            raise
        problem = f"cannot read: {why}"
        # keyed by what identifies the failure, not its whole message (read_failure_kind; for a
        # local file the same key as before session 25, when the key held the whole problem)
        kind = read_failure_kind(item, exc)
        key = hashlib.sha256(f"{item.rel}\0problem\0cannot read: {kind}".encode()).hexdigest()
        return PlannedItem(item.rel, item.url, key, None, problem, read_failed=True)
    trusted = item.stamp is not None and (item.modified is None or hashed_at - item.modified >= hashing.RACY_S)
    return PlannedItem(item.rel, item.url, item_key(item.rel, sha), sha, stamp=item.stamp if trusted else None,
                       hashed=True)


#: threads that read and hash the inputs while planning; at most that many × 4 items are in
#: flight (a listing of millions is never all submitted at once)
PLAN_THREADS = 4


def keyed_inputs(items: Iterable[InputItem], threads: int = PLAN_THREADS,
                 known: dict[str, tuple[str, str]] | None = None) -> list[PlannedItem]:
    """:func:`_item_key` of every item, in order, on ``threads`` threads: reading and sha256
    release the GIL, and on an fsspec URL each read is a request whose latency the threads
    overlap (sequential reads of 10,000 objects at 50 ms would take over 8 minutes). A sliding
    window: one item is submitted as each result is taken, so a slow read holds up only its
    own slot; on an error (or Ctrl-C) the items not yet started are cancelled.

    ``known``: path → (stamp, sha256) of earlier builds (:func:`read_stamps`); an item listed
    with the same stamp is keyed from that sha256 without reading it."""
    threads = max(1, int(threads))
    known = known or {}
    it = iter(items)
    out: list[PlannedItem] = []

    def reused(x: InputItem) -> PlannedItem | None:
        hit = known.get(x.rel) if x.stamp is not None and not x.problem else None
        if hit is None or hit[0] != x.stamp:
            return None
        return PlannedItem(x.rel, x.url, item_key(x.rel, hit[1]), hit[1], stamp=x.stamp)

    def submit(x: InputItem):
        got = reused(x)
        if got is None:
            return ex.submit(_item_key, x)
        done: Future = Future()
        done.set_result(got)
        return done

    with ThreadPoolExecutor(threads, thread_name_prefix="signscale-plan") as ex:
        window = collections.deque(submit(x) for x in itertools.islice(it, 4 * threads))
        try:
            while window:
                out.append(window.popleft().result())
                nxt = next(it, None)
                if nxt is not None:
                    window.append(submit(nxt))
        except BaseException:
            for f in window:
                f.cancel()
            raise
    return out


_SHA256_HEX = re.compile(r"^[0-9a-f]{64}$")


def read_stamps(run: RunDir, root: str) -> dict[str, tuple[str, str]]:
    """path → (stamp, sha256) of the inputs under image root ``root`` (:func:`inputs.root_id`)
    that the run folder's earlier builds hashed (``.input_stamps.parquet``, :func:`write_stamps`),
    read in record batches. A missing file gives nothing; a damaged one (unreadable, another
    schema, undecodable) is removed with a warning, so every input is hashed again and the
    file written anew; rows of another root and rows whose hash is not 64 lowercase hex digits
    are left out."""
    path = run.input_stamps
    if not path.exists():
        return {}
    out: dict[str, tuple[str, str]] = {}
    try:
        with pq.ParquetFile(path) as pf:
            schema.validate(pf.schema_arrow.empty_table(), "input_stamps")
            names = ["image_root", "image", "stamp", "input_sha256"]
            for batch in pf.iter_batches(batch_size=READ_BATCH_ROWS, columns=names):
                cols = batch.to_pydict()
                for r, rel, stamp, sha in zip(*(cols[n] for n in names)):
                    if r == root and rel is not None and stamp is not None and sha is not None \
                            and _SHA256_HEX.match(sha) and rel not in out:
                        out[rel] = (stamp, sha)
    except Exception as exc:  # whatever is wrong with it, a rehash is the answer
        warnings.warn(f"ignoring the damaged input stamps of {run.root} (every input is hashed again): "
                      f"{type(exc).__name__}: {exc}", stacklevel=2)
        try:
            path.unlink(missing_ok=True)
        except OSError:  # the write that follows the plan says what is wrong with the folder
            pass
        return {}
    return out


def write_stamps(run: RunDir, root: str, items: list[PlannedItem], known: dict[str, tuple[str, str]]) -> bool:
    """Record (atomically) the stamp and sha256 of every input in ``items`` (under image root
    ``root``) that has a stamp to reuse, for the next build; inputs no longer listed drop out.
    Not rewritten when it would hold what ``known`` (what was read) holds: every stamped item
    was keyed from ``known`` (so matches its entry; listed paths are unique) and there are as
    many, and the file holds no other root's rows (:func:`read_stamps` then reads all of it).
    Returns whether it was written."""
    stamped = [it for it in items if it.stamp is not None and it.sha256]
    if run.input_stamps.exists() and len(stamped) == len(known) and not any(it.hashed for it in stamped) \
            and pq.read_metadata(run.input_stamps).num_rows == len(known):
        return False
    table = pa.table({"image_root": pa.array([root] * len(stamped), pa.string()),
                      "image": pa.array([it.rel for it in stamped], pa.string()),
                      "stamp": pa.array([it.stamp for it in stamped], pa.string()),
                      "input_sha256": pa.array([it.sha256 for it in stamped], pa.string())})
    schema.write_table(table, run.input_stamps, "input_stamps")
    return True


def work_key(key: str, settings: str, camera_row: str) -> str:
    """What decides an input's results: its content key, the build's settings digest
    (:func:`~signscale.build.pipeline.settings_digest`) and its camera row."""
    return hashlib.sha256(f"{key}\0{settings}\0{camera_row}".encode()).hexdigest()


def _manifest_work(doc: dict) -> list[str]:
    """The work keys of a commit record, in key order (records written before work keys
    existed have the content keys there, so they match only builds without settings)."""
    return list(doc.get("work") or doc["keys"])


class DamagedRecordWarning(UserWarning):
    """A commit record that could not be parsed was removed (its batch is redone)."""


def parse_record(data: bytes, name: str) -> tuple[dict | None, str | None]:
    """(the commit record, None) from the bytes of the file ``name`` (``<batch_id>.done.json``),
    or (None, why it is not a commit record this module wrote): the one check of a record, here
    and for a URL's copies (:mod:`.remote`)."""
    try:
        doc = json.loads(data)
    except ValueError as exc:  # JSON, UTF-8 (UnicodeDecodeError is a ValueError)
        return None, f"{type(exc).__name__}: {exc}"
    problem = _record_problem(doc, name)
    return (doc, None) if problem is None else (None, problem)


def _record_problem(doc, name: str) -> str | None:
    """Why ``doc`` (parsed from the file ``name``) is not a commit record this module wrote, or None."""
    if not isinstance(doc, dict):
        return "not a JSON object"
    if doc.get("batch_id") != name[: -len(".done.json")]:
        return "its batch_id is not its file name's"
    keys, work = doc.get("keys"), doc.get("work")
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        return "no list of keys"
    if work is not None and (not isinstance(work, list) or len(work) != len(keys)
                             or not all(isinstance(w, str) for w in work)):
        return "its work keys do not match its keys"
    return None


def read_record(manifest: Path) -> dict | None:
    """A local commit record, None when it is missing or is not one (:func:`parse_record`;
    :func:`commit_records` removes such a file at the next plan, and its batch is redone)."""
    try:
        return parse_record(manifest.read_bytes(), manifest.name)[0]
    except OSError:
        return None


def commit_records(run: RunDir) -> Iterator[dict]:
    """The batches' commit records (``.batches/<batch_id>.done.json``), in batch-id order.

    A record is written atomically and fsynced, but a power loss or a disk fault can still leave
    one that does not parse or is not a commit record; it is removed with a
    :class:`DamagedRecordWarning`, so its batch counts as uncommitted (its part files go with
    :func:`clean_uncommitted`, its inputs are redone) and no later build stops on it. A record
    that cannot be read at all (permissions, an I/O error) raises :class:`OSError`."""
    for manifest in sorted(run.batches.glob("*.done.json")):
        doc, problem = parse_record(manifest.read_bytes(), manifest.name)
        if problem is not None:
            warnings.warn(f"removed a damaged commit record {manifest} ({problem}); its batch is redone",
                          DamagedRecordWarning, stacklevel=2)
            manifest.unlink(missing_ok=True)
            continue
        yield doc


def _aligned(doc: dict, name: str) -> list | None:
    """The record's list ``name`` (``images``, ``read``) when it lines up with its keys, else
    None (a record written before it existed)."""
    values = doc.get(name)
    return values if isinstance(values, list) and len(values) == len(doc["keys"]) else None


def committed_work(run: RunDir, unread: set[str] | None = None) -> dict[str, set[str]]:
    """Content key → the work keys it is committed with, over every commit record; ``unread``
    (when given) gets the keys a record holds as not read (the worker could not read the
    input: its result is a failure row, worth a retry)."""
    out: dict[str, set[str]] = {}
    for doc in commit_records(run):
        read = _aligned(doc, "read")
        for i, (k, w) in enumerate(zip(doc["keys"], _manifest_work(doc))):
            out.setdefault(k, set()).add(w)
            if unread is not None and read is not None and read[i] is False:
                unread.add(k)
    return out


def retire_batches(run: RunDir, keys: set[str], keep: frozenset[str] = frozenset()) -> tuple[list[str], list[str]]:
    """Retire the batches holding any of ``keys`` (results made with other settings, about to
    be redone): their commit records removed, their part files going with
    :func:`clean_uncommitted`, so an image's assets are written by one settings' batch only. A
    batch that also holds keys of ``keep`` (the earlier results of inputs unreadable this time,
    ``Plan.kept``) is replaced by a batch of those (:func:`_replace_batch`) instead of losing
    them. Returns (the ids of the batches made, the retired ids)."""
    made, retired = [], []
    for doc in commit_records(run):
        if keys.intersection(doc["keys"]):
            stay = [i for i, k in enumerate(doc["keys"]) if k in keep and k not in keys]
            new = _replace_batch(run, doc, stay)
            made += [new] if new else []
            retired.append(doc["batch_id"])
    return made, retired


def forget_inputs(run: RunDir, keys: set[str]) -> tuple[list[str], list[str]]:
    """Drop ``keys`` (inputs no longer listed) from the committed batches that hold them: each
    such batch is replaced by a batch of its other inputs (:func:`_replace_batch`). The dropped
    inputs' rows then leave the tables, their GLBs go with :func:`prune_assets`, and an input
    that comes back later is processed again, with its GLBs, instead of taking back rows whose
    GLBs were pruned. Returns (the ids of the batches made, the replaced ids)."""
    made, removed = [], []
    for doc in commit_records(run):
        stay = [i for i, k in enumerate(doc["keys"]) if k not in keys]
        if len(stay) == len(doc["keys"]):
            continue
        new = _replace_batch(run, doc, stay)
        made += [new] if new else []
        removed.append(doc["batch_id"])
    return made, removed


def _replace_batch(run: RunDir, doc: dict, stay: list[int]) -> str | None:
    """Replace the committed batch ``doc`` by a batch of its inputs at the indices ``stay`` (none:
    it is only removed); returns the new batch's id, or None.

    A commit record never changes once written (a URL's copies on other machines stay right):
    the new batch gets a new id, derived from the old one and the inputs it keeps, its part
    files are the old ones linked under that id (compaction takes only the rows of the keys a
    record holds), its commit time and stats are the old ones, and its record, written after
    its files (their folder fsynced), says which batch it ``replaces``; then the old record is
    removed (its part files go with :func:`clean_uncommitted`). A build killed in between
    leaves the old record beside the new one, which hold the same rows for the inputs they
    share, or the old one alone; the next plan replaces again, the same way."""
    old = doc["batch_id"]
    new = None
    if stay:
        work = _manifest_work(doc)
        kept_work = [work[i] for i in stay]
        new = "b-" + hashlib.sha256("\0".join([old, *kept_work]).encode()).hexdigest()[:24]
        for name in TABLES:
            _link_or_copy(run.batches / f"{old}.{name}.parquet", run.batches / f"{new}.{name}.parquet")
        # every batch it stands for, oldest first: a URL may hold any one of them (a build
        # killed before its upload leaves the one it replaced there, a replacement made from a
        # replacement never uploaded leaves the one before)
        rec = {**doc, "batch_id": new, "keys": [doc["keys"][i] for i in stay], "work": kept_work,
               "n": len(stay), "replaces": old, "ancestors": [*replaced_batches(doc), old]}
        for field_name in ("images", "read"):  # the lists that line up with the keys
            values = _aligned(doc, field_name)
            if values is not None:
                rec[field_name] = [values[i] for i in stay]
            else:
                rec.pop(field_name, None)
        schema.fsync_dir(run.batches)
        schema.atomic_write_json(run.batches / f"{new}.done.json", rec)
    (run.batches / f"{old}.done.json").unlink()
    return new


def replaced_batches(doc: dict) -> list[str]:
    """The batch ids a replacement stands for, oldest first (none for a batch as committed)."""
    got = doc.get("ancestors")
    if isinstance(got, list) and all(isinstance(a, str) for a in got):
        return got
    return [doc["replaces"]] if isinstance(doc.get("replaces"), str) else []


def _link_or_copy(src, dst) -> None:
    """``dst`` as a hard link to ``src`` (part files never change), else a copy (fsynced)."""
    if dst.exists():
        return
    try:
        os.link(src, dst)
    except OSError:
        schema.atomic_copy(src, dst)
        schema.sync_files([dst])


def committed_keys_of(run: RunDir, images: set[str]) -> dict[str, list[str]]:
    """Input path → the keys committed for it from its bytes, for the paths ``images`` (from
    the commit records' ``images`` and ``read``, which line up with their keys: the results
    of an earlier failed read are not among them)."""
    out: dict[str, list[str]] = {}
    for doc in commit_records(run):
        names, read = _aligned(doc, "images"), _aligned(doc, "read")
        if names is None:
            continue
        if read is None:
            read = [True] * len(names)  # a record from before ``read``: all taken as read
        for name, key, was_read in zip(names, doc["keys"], read):
            if name in images and was_read is True:
                out.setdefault(name, []).append(key)
    return out


def clean_uncommitted(run: RunDir) -> int:
    """Remove part files of batches without a commit record (left by a killed run)."""
    if not run.batches.is_dir():
        return 0
    done = {p.name[: -len(".done.json")] for p in run.batches.glob("*.done.json")}
    n = 0
    for p in run.batches.iterdir():
        bid = p.name.split(".", 1)[0]
        if p.name.startswith(".") or bid not in done:
            p.unlink(missing_ok=True)
            n += 1
    return n


def clean_temporaries(run: RunDir) -> int:
    """Remove atomic-write temporaries (``.<name>.*.tmp``) of the build's own outputs that a
    killed run left in the run folder and its assets (a writer killed between creating its
    temporary and the rename). Other files, other programs' temporaries among them, stay."""
    stale = [p for f in (*run.outputs(), *run.bookkeeping()) for p in run.root.glob(f".{f.name}.*.tmp")]
    if run.assets.is_dir():
        stale += run.assets.glob(".*.glb.*.tmp")
    n = 0
    for p in stale:
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def reset(run: RunDir) -> None:
    """``--force``: forget every committed batch and asset, and the top-level outputs first (with
    the compaction record), so that no table is left naming GLBs that are gone while the run
    makes them again (a reader sees no tables until the new ones are written)."""
    run.compacted.unlink(missing_ok=True)
    for f in run.outputs():
        f.unlink(missing_ok=True)
    for d in (run.batches, run.assets):
        if d.is_dir():
            shutil.rmtree(d)


def plan_build(images: str, run: RunDir, force: bool = False,
               work: Callable[[PlannedItem], str] | None = None, keep_changed: bool = False,
               rehash: bool = False, listing: Iterable[InputItem] | None = None) -> Plan:
    """List and key every input; decide which still need processing.

    An input listed with the stamp it had when an earlier build of this run folder hashed it
    (its size, times and inode, or an object's version: :mod:`signscale.build.inputs`) is keyed
    from that hash without being read (:func:`read_stamps`); ``rehash`` (and ``force``) read
    and hash every input.

    ``work(item)`` gives an item's work key (:func:`work_key`); an input committed under
    another work key was processed with other settings: it is redone, its earlier batches
    retired first, unless ``keep_changed`` (then its earlier results stay and it is counted in
    ``Plan.changed``). Without ``work`` the content key is the work key.

    An input listed but unreadable this time keeps its committed results (``Plan.kept``);
    one no longer listed is forgotten (:func:`forget_inputs`). ``listing``: the inputs, when
    the caller listed them already (default :func:`list_images`); with ``force`` the listing
    is made whole before anything is reset, so one that fails leaves the run folder as it was.
    """
    if listing is None:
        listing = list_images(images)
    if force:
        listing = list(listing)  # a folder that cannot be listed stops the build here, before the reset
        reset(run)
    run.batches.mkdir(parents=True, exist_ok=True)
    clean_uncommitted(run)
    clean_temporaries(run)
    root = root_id(images)
    known = {} if force or rehash else read_stamps(run, root)
    items = keyed_inputs(listing, known=known)
    if not items and any(run.batches.glob("*.done.json")):
        raise EmptyImageRootError(
            f"no image under {images}, but {run.root} holds committed results: nothing was changed "
            "(an unmounted volume or a wrong path would otherwise drop every row and GLB); to empty "
            "the run folder, build with --force")
    write_stamps(run, root, items, known)
    del known  # a million inputs' entries: not kept through the build, nor their stamps
    items = [replace(it, stamp=None, work=work(it) if work is not None else it.work) for it in items]
    failed_reads: set[str] = set()
    committed = committed_work(run, failed_reads)
    unread = {it.rel: i for i, it in enumerate(items) if it.read_failed}
    kept = [(k, unread[rel]) for rel, keys in (committed_keys_of(run, set(unread)) if unread else {}).items()
            for k in keys if k in committed]
    listed = {it.key for it in items} | {k for k, _ in kept}
    # no listed input has them any more; or a worker could not read the input that does (its
    # key is its content's, read fine by this plan or stamped): forgotten, and so redone
    gone = {k for k in committed if k not in listed} | \
        {it.key for it in items if it.key in failed_reads and not it.problem}
    del listed, unread, failed_reads
    replacements: list[str] = []
    retired: list[str] = []
    if gone:
        replacements, retired = forget_inputs(run, gone)
        clean_uncommitted(run)
        for k in gone:
            del committed[k]
    changed = [it for it in items if it.key in committed and it.work_id not in committed[it.key]]
    if changed and not keep_changed:
        made, gone_too = retire_batches(run, {it.key for it in changed}, keep=frozenset(k for k, _ in kept))
        replacements, retired = replacements + made, retired + gone_too
        clean_uncommitted(run)
        committed = committed_work(run)
    seen: set[str] = set()
    pending = []
    for it in items:
        done = it.key in committed and (it.work_id in committed[it.key] or keep_changed)
        if not done and it.key not in seen:
            pending.append(it)
        seen.add(it.key)
    return Plan(items=items, pending=pending, changed=changed, keep_changed=keep_changed, retired=retired,
                removed_inputs=len(gone), replacements=replacements, kept=kept)


def batch_id(batch: Iterable[PlannedItem]) -> str:
    h = hashlib.sha256()
    for it in batch:
        h.update(it.work_id.encode())
    return "b-" + h.hexdigest()[:24]


@dataclass
class BatchResult:
    batch_id: str
    keys: list[str]
    results: list[ImageResult]
    seconds: float
    work: list[str] = field(default_factory=list)  # the items' work keys, in key order


def batch_result(batch: list[PlannedItem], results: list[ImageResult], seconds: float) -> BatchResult:
    """The result of ``batch``: its id, its items' keys and work keys, ``results`` in item order."""
    return BatchResult(batch_id(batch), [it.key for it in batch], results, seconds, [it.work_id for it in batch])


def process_batch(batch: list[PlannedItem], ctx: BuildContext) -> BatchResult:
    """Process a batch of inputs (runs on a worker: thread, process or Dask worker), with this
    worker's detectors and catalogs made current first (:meth:`BuildContext.check_resources`)."""
    pin_threads_on_dask_worker()
    ctx.check_resources()
    t0 = time.perf_counter()
    results = []
    for it in batch:
        res = process_image(InputItem(it.rel, it.url, it.problem), ctx)
        res.key = it.key  # the planned key (same as computed from the bytes read)
        results.append(res)
    return batch_result(batch, results, time.perf_counter() - t0)


def _rows_with_key(results: list[ImageResult], attr: str) -> list[dict]:
    out = []
    for r in results:
        for row in getattr(r, attr):
            out.append({**row, KEY_COL: r.key})
    return out


def commit_batch(run: RunDir, br: BatchResult) -> None:
    """Write a batch's assets and part files, then its commit record (atomic, in that order;
    their folders fsynced before the record is written, so after a power loss the record never
    stands without its files' renames)."""
    assets = schema.atomic_write_files((run.root / rel, glb) for r in br.results for rel, glb in r.assets.items())
    for name in TABLES:
        rows = _rows_with_key(br.results, name)
        table = schema.to_table(rows, name) if rows else _empty_with_key(name)
        schema.write_table(table, run.batches / f"{br.batch_id}.{name}.parquet", name)
    for folder in {p.parent for p in assets} | {run.batches}:
        schema.fsync_dir(folder)
    # images and read line up with the keys: read False where the input could not be read
    stats = {"seconds": br.seconds, "n": len(br.results), "stage_seconds": _sum_seconds(br.results),
             "images": [r.image for r in br.results], "read": [r.sha256 is not None for r in br.results]}
    schema.atomic_write_json(run.batches / f"{br.batch_id}.done.json",
                             {"batch_id": br.batch_id, "keys": br.keys, "work": br.work or br.keys,
                              "committed_at": time.time(), **stats})


def _empty_with_key(name: str) -> pa.Table:
    t = schema.empty(name)
    return t.append_column(pa.field(KEY_COL, pa.string()), pa.array([], pa.string()))


def _sum_seconds(results: list[ImageResult]) -> dict[str, float]:
    out: dict[str, float] = {}
    for r in results:
        for k, v in r.seconds.items():
            out[k] = out.get(k, 0.0) + v
    return out


def compact(run: RunDir, plan: Plan) -> dict[str, int]:
    """Derive the top-level tables from the committed batches, for the inputs present now
    (and ``images.parquet`` from them: :func:`write_images_table`).

    Streams batch files into one Parquet writer per table (the four tables at once, on
    threads), so memory stays bounded by one batch and one row group (:data:`ROW_GROUP_BYTES`)
    per table. Rows are ordered by input path then by batch order; every key appears once.
    """
    owner, batch_order, order, _ = _owners(run, plan)
    return _compact_owned(run, plan, owner, batch_order, order)


#: Part of every compaction record's digest: bump it when the compacted tables' layout changes
#: (their rows are what the committed batches hold either way), and a run folder's next build
#: compacts its tables again instead of taking them as current.
COMPACTION_FORMAT = 2  # 2: images.parquet


def finish_tables(run: RunDir, plan: Plan) -> tuple[dict[str, int], bool]:
    """:func:`compact` and :func:`write_signals_xml`, unless the top-level tables are already
    what they would write: (row counts per table, whether they were written).

    What a compaction writes is decided by which committed batch owns each present input, in
    input order, and by those batches' commit records; their digest (:func:`_compaction_digest`)
    is recorded in ``.compacted.json`` with the tables' and the signals file's identity
    (:func:`~signscale.hashing.stat_stamp`) once they are written. A rerun that finds the same digest and
    the same files (nothing new, changed, removed or retired; the outputs not touched since)
    keeps them: a scheduled build over a million images with nothing new does not rewrite
    them. Any difference, a missing or damaged record included, compacts again; the record is
    removed before the tables are replaced and written after, so a build killed in between
    leaves none."""
    owner, batch_order, order, committed_at = _owners(run, plan)
    digest = _compaction_digest(owner, batch_order, order, committed_at)
    counts = _recorded_counts(run, digest)
    if counts is not None:
        return counts, False
    run.compacted.unlink(missing_ok=True)
    counts = _compact_owned(run, plan, owner, batch_order, order)
    write_signals_xml(run)
    schema.atomic_write_json(run.compacted, {"format": COMPACTION_FORMAT, "digest": digest, "counts": counts,
                                             "files": _output_stats(run)})
    return counts, True


def _compaction_digest(owner: dict[str, str], batch_order: list[str], order: dict[str, int],
                       committed_at: dict[str, float | None]) -> str:
    h = hashlib.sha256(f"compaction {COMPACTION_FORMAT}\0schema {schema.SCHEMA_VERSION}\n".encode())
    for b in batch_order:  # a batch committed again (retired, then redone) has a new record
        h.update(f"{b}\0{committed_at[b]!r}\n".encode())
    for k in sorted(owner, key=order.__getitem__):
        h.update(f"{k}\0{owner[k]}\n".encode())
    return h.hexdigest()


def _output_stats(run: RunDir) -> dict[str, list[int]] | None:
    """:func:`~signscale.hashing.stat_stamp` of each table and the signals file (a list, as the
    record's JSON holds it); None when one is missing."""
    out = {}
    for p in (*(getattr(run, name) for name in TABLES), run.images, run.signals_xml):
        try:
            out[p.name] = list(hashing.stat_stamp(p.stat()))
        except OSError:
            return None
    return out


def _recorded_counts(run: RunDir, digest: str) -> dict[str, int] | None:
    """The row counts of the compaction record when it is for ``digest`` and the outputs are
    still the files it describes; else None (no record, an unreadable one, another digest,
    outputs missing or changed)."""
    try:
        rec = json.loads(run.compacted.read_text())
        if rec.get("format") != COMPACTION_FORMAT or rec.get("digest") != digest:
            return None
        counts = {name: rec["counts"][name] for name in (*TABLES, "images")}
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    if not all(type(v) is int and v >= 0 for v in counts.values()):
        return None
    stats = _output_stats(run)
    return counts if stats is not None and stats == rec.get("files") else None


def _owners(run: RunDir, plan: Plan) -> tuple[dict[str, str], list[str], dict[str, int], dict[str, float | None]]:
    """(owning batch of each present input's key, the batches in input order of their first
    key, input order of the keys, commit time of each batch id). The commit records are
    dropped on return: a million inputs' records are not held through the compaction."""
    order = {it.key: i for i, it in enumerate(plan.items)}
    want: dict[str, str | None] = {it.key: it.work_id for it in plan.items}
    for k, i in plan.kept:  # an unreadable input's earlier results, with whatever settings made them
        order.setdefault(k, i)
        want.setdefault(k, None)
    docs = list(commit_records(run))
    owner: dict[str, str] = {}
    for doc in docs:  # the batch made with this build's settings
        for k, w in zip(doc["keys"], _manifest_work(doc)):
            if k in order and k not in owner and w == want[k]:
                owner[k] = doc["batch_id"]
    for doc in docs:  # else (keep_changed) the one made with other settings
        for k in doc["keys"]:
            if k in order and k not in owner:
                owner[k] = doc["batch_id"]
    # batches in input order of their first key → row order follows the input order (one pass
    # over the keys: a million inputs in 15,000 batches must not cost batches × keys)
    first: dict[str, int] = {}
    for k, b in owner.items():
        first[b] = min(first.get(b, order[k]), order[k])
    batch_order = sorted(first, key=first.__getitem__)
    return owner, batch_order, order, {doc["batch_id"]: doc.get("committed_at") for doc in docs}


def _compact_owned(run: RunDir, plan: Plan, owner: dict[str, str], batch_order: list[str],
                   order: dict[str, int]) -> dict[str, int]:
    """Write the four tables from the rows ``owner`` assigns to each batch of ``batch_order``,
    then ``images.parquet`` from them (:func:`write_images_table`); their row counts."""
    # one thread per table: Parquet reads, zstd writes and fsyncs release the GIL, and the
    # workers are idle while the build compacts (the tables are independent files). The
    # threads write temporaries only; the tables replace the old ones once all four are
    # written, so a failure leaves the previous tables as they were (and no temporaries)
    tmps = {name: getattr(run, name).with_name(f".{getattr(run, name).name}.{os.getpid()}.tmp") for name in TABLES}
    with ThreadPoolExecutor(len(TABLES), thread_name_prefix="signscale-compact") as ex:
        futs = {name: ex.submit(_compact_table, run, name, tmps[name], batch_order, owner, order)
                for name in TABLES}
        errors = [fut.exception() for fut in futs.values()]
    failed = [e for e in errors if e is not None]
    if failed:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
        for other in failed[1:]:  # the first one is raised, the others are told
            failed[0].add_note(f"compacting another table failed too: {type(other).__name__}: {other}")
        raise failed[0]
    for name in TABLES:
        os.replace(tmps[name], getattr(run, name))
    counts = {name: fut.result() for name, fut in futs.items()}
    counts["images"] = write_images_table(run, plan)
    return counts


#: the compacted tables are written in row groups of about this many bytes of Arrow data
#: (a row group per batch cost ≈ 3 ms of writing each and made small groups for readers; the
#: buffer, at most this much per table, keeps compaction's memory bounded)
ROW_GROUP_BYTES = 8 << 20


def _compact_table(run: RunDir, name: str, tmp, batch_order: list[str], owner: dict[str, str],
                   order: dict[str, int]) -> int:
    """Write the top-level table ``name`` to ``tmp`` (fsynced) from the part files of
    ``batch_order`` (the rows of the keys each batch owns, in input order); returns its row count."""
    sch = schema.schema_of(name)
    n = 0
    buffered: list[pa.Table] = []  # batches' rows not yet written: one row group per flush
    buffered_bytes = 0  # their Arrow bytes
    writer = pq.ParquetWriter(tmp, _with_meta(sch, name), compression="zstd")

    def flush() -> None:
        nonlocal buffered_bytes
        if buffered:
            writer.write_table(pa.concat_tables(buffered))
            buffered.clear()
            buffered_bytes = 0

    try:
        for b in batch_order:
            part = run.batches / f"{b}.{name}.parquet"
            with pq.ParquetFile(part) as pf:  # the file reader: no dataset discovery per part
                t = pf.read()
            if t.num_rows == 0:
                continue
            keys = t.column(KEY_COL).to_pylist()
            mask = pa.array([owner.get(k) == b for k in keys])
            t = t.filter(mask)
            if t.num_rows == 0:
                continue
            # sort rows of this batch by input order (stable within an image)
            kept = t.column(KEY_COL).to_pylist()
            idx = sorted(range(t.num_rows), key=lambda i: order[kept[i]])
            t = t.take(pa.array(idx, pa.int64())).drop_columns([KEY_COL])
            t = schema.validate(t, name).select(sch.names)
            buffered.append(t.cast(sch))
            buffered_bytes += buffered[-1].nbytes
            n += t.num_rows
            if buffered_bytes >= ROW_GROUP_BYTES:
                flush()
        flush()
    finally:
        writer.close()
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    return n


def write_images_table(run: RunDir, plan: Plan) -> int:
    """``images.parquet``: a row per input of ``plan`` (every one listed, in path order) with its
    counts of sign and failure rows in the compacted tables, its outcome (``signs``, ``no_sign``:
    read and looked at, nothing found, which no other table shows, ``failed``) and its first
    failure; written atomically. Returns its row count. The tables are read in record batches
    (:data:`READ_BATCH_ROWS`), as the report reads them."""
    n_signs: collections.Counter = collections.Counter()
    for batch in pq.ParquetFile(run.signs).iter_batches(columns=["image"], batch_size=READ_BATCH_ROWS):
        n_signs.update(batch.column(0).to_pylist())
    n_fails: collections.Counter = collections.Counter()
    first: dict[str, str] = {}
    for batch in pq.ParquetFile(run.failures).iter_batches(columns=["image", "stage", "error"],
                                                          batch_size=READ_BATCH_ROWS):
        for im, st, er in zip(*(batch.column(c).to_pylist() for c in range(3))):
            n_fails[im] += 1
            first.setdefault(im, f"{st}: {er}")
    rels = [it.rel for it in plan.items]
    signs = [n_signs.get(r, 0) for r in rels]
    failures = [n_fails.get(r, 0) for r in rels]
    table = pa.table({
        "image": pa.array(rels, pa.string()),
        "input_sha256": pa.array([it.sha256 for it in plan.items], pa.string()),
        "signs": pa.array(signs, pa.int64()), "failures": pa.array(failures, pa.int64()),
        "outcome": pa.array(["signs" if s else "failed" if f else "no_sign" for s, f in zip(signs, failures)],
                            pa.string()),
        "error": pa.array([first.get(r) for r in rels], pa.string()),
    })
    schema.write_table(table, run.images, "images")
    return table.num_rows


def _with_meta(sch: pa.Schema, name: str) -> pa.Schema:
    return schema.validate(sch.empty_table(), name).schema


def referenced_assets(run: RunDir) -> set[str]:
    """The ``assets/<sign_id>.glb`` paths the compacted ``signs.parquet`` refers to."""
    return {a for a in pq.read_table(run.signs, columns=["asset"]).column("asset").to_pylist() if a}


def prune_assets(run: RunDir) -> int:
    """Remove GLBs no row of ``signs.parquet`` refers to (stale inputs, forced reruns)."""
    if not run.assets.is_dir():
        return 0
    keep = referenced_assets(run)
    n = 0
    for p in run.assets.glob("*.glb"):
        if f"assets/{p.name}" not in keep:
            p.unlink()
            n += 1
    return n


#: Rows per record batch where the build process reads a compacted table whole (the report's
#: counts, the signals file): its memory stays bounded by a batch, not by the run's size.
READ_BATCH_ROWS = 1024


def write_signals_xml(run: RunDir) -> None:
    """``signals.xodr.xml``: every sign's OpenDRIVE ``<signal>`` record of ``signals.parquet`` in
    one ``<signals>`` element, streamed batch by batch (atomic)."""
    def chunks():
        yield "<signals>\n"
        for batch in pq.ParquetFile(run.signals).iter_batches(columns=["xml"], batch_size=READ_BATCH_ROWS):
            xs = [x for x in batch.column(0).to_pylist() if x]
            if xs:
                yield "\n".join(xs) + "\n"
        yield "</signals>\n"
    schema.atomic_write_chunks(run.signals_xml, chunks())


#: How a sign's ``basis_detail`` (sorted-keys JSON) holds the cut edges of its board quad.
_BOARD_CUT_KEY = '"board_cut": '


def sign_counts(run: RunDir) -> tuple[dict[str, int], int]:
    """The signs table's counts for the report, in one pass over its record batches (a table of
    millions of signs is never held whole): signs per status, in order of first appearance, and
    the signs whose board quad has an edge cut by an occluder (``basis_detail.board_cut``,
    :mod:`signscale.size.extent`: their board may be larger than its quad)."""
    import pyarrow.compute as pc

    status: dict[str, int] = {}
    n_cut = 0
    for batch in pq.ParquetFile(run.signs).iter_batches(columns=["status", "basis_detail"],
                                                        batch_size=READ_BATCH_ROWS):
        for s in batch.column(0).to_pylist():
            status[s] = status.get(s, 0) + 1
        n_cut += int(pc.sum(pc.match_substring(batch.column(1), _BOARD_CUT_KEY)).as_py() or 0)
    return status, n_cut


def build_report(run: RunDir, plan: Plan, counts: dict[str, int], seconds: float,
                 processed: int, stage_seconds: dict[str, float]) -> dict:
    by_stage: dict[str, int] = {}
    for batch in pq.ParquetFile(run.failures).iter_batches(columns=["stage"], batch_size=READ_BATCH_ROWS):
        for stage in batch.column(0).to_pylist():
            by_stage[stage] = by_stage.get(stage, 0) + 1
    status, n_cut = sign_counts(run)
    outcomes: dict[str, int] = {}
    for batch in pq.ParquetFile(run.images).iter_batches(columns=["outcome"], batch_size=READ_BATCH_ROWS):
        for o in batch.column(0).to_pylist():
            outcomes[o] = outcomes.get(o, 0) + 1
    return {
        "images": len(plan.items), "processed": processed, "skipped": len(plan.items) - len(plan.pending),
        "inputs_hashed": plan.hashed, "inputs_stamp_reused": plan.stamp_reused,
        "inputs_removed": plan.removed_inputs,
        "inputs_unreadable_kept": len({i for _, i in plan.kept}),
        "changed_settings": len(plan.changed),
        "changed_settings_kept": len(plan.changed) if plan.keep_changed else 0,
        "signs": counts.get("signs", 0), "parts": counts.get("parts", 0), "failures": counts.get("failures", 0),
        "failures_by_stage": by_stage, "signs_by_status": status, "signs_board_cut": n_cut,
        "images_by_outcome": {k: outcomes.get(k, 0) for k in ("signs", "no_sign", "failed")},
        "seconds": round(seconds, 3),
        "images_per_s": round(processed / seconds, 3) if seconds > 0 and processed else None,
        "stage_seconds": {k: round(v, 3) for k, v in stage_seconds.items()},
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def plan_to_dicts(batch: list[PlannedItem]) -> list[dict]:
    return [asdict(it) for it in batch]
