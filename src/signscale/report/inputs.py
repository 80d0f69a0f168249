"""Reading the dashboard's inputs: dataset folders, build run folders and a models folder.

Everything is read through :func:`signscale.schema.read_table` with the schema names, and every
path comes from :mod:`signscale.workspace`. A table that is absent is ``None``; a table that is
present but unreadable or of the wrong layout is also ``None`` and adds a line to ``problems``
(the dashboard shows those lines instead of failing).

Three loaders, each returning a plain dataclass of tables so that the section builders can be
fed synthetic tables in tests:

* :func:`load_dataset` → :class:`DatasetInputs` (``annotations``, ``invalid``, ``truth``,
  ``truth_parts``, ``detections``, ``convert_report`` and the split of every annotated image);
* :func:`load_run` → :class:`RunInputs` (``signs``, ``parts``, ``failures``, ``report.json``, the
  batch commit records and the per-batch failure stages with their commit time);
* :func:`load_models` → :class:`ModelsInputs` (``registry`` and every ``evaluation`` table).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import pandas as pd
import pyarrow as pa

from .. import schema
from ..hashing import sha256_file
from ..workspace import DatasetDir, ModelsDir, PathEscapeError, RunDir, safe_join

SPLITS: tuple[str, ...] = ("train", "val", "test")


def split_of(sha256_hex: str) -> str:
    """The dataset split of an image from the SHA-256 of its bytes.

    Same rule as the YOLO dataset writer (:func:`signscale.annotate.yolo.split_of`, used when it
    is importable): bucket ``int(sha[:8], 16) % 10`` → 0–7 train, 8 val, 9 test.
    """
    try:
        from ..annotate.yolo import split_of as _split_of
    except ImportError:  # pragma: no cover - the annotate package ships with signscale
        bucket = int(sha256_hex[:8], 16) % 10
        return "train" if bucket < 8 else ("val" if bucket == 8 else "test")
    return _split_of(sha256_hex)



def image_splits(images: Iterable[str], root: Path | None) -> tuple[dict[str, str], list[str]]:
    """Split of each image name (``image`` column values) found under ``root``.

    Returns:
        (``{image: split}`` for the readable images, problems for the others — path escapes
        and missing files — one line each naming the image).
    """
    out: dict[str, str] = {}
    problems: list[str] = []
    if root is None:
        return out, problems

    def one(name: str) -> tuple[str, str | None, str | None]:
        try:
            return name, split_of(sha256_file(safe_join(root, name))), None
        except PathEscapeError as exc:
            return name, None, f"image {name!r}: {exc}"
        except OSError as exc:
            return name, None, f"image {name!r}: cannot read under {root}: {exc.strerror or exc}"

    names = list(images)
    if len(names) > 64:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(4, os.cpu_count() or 1)) as pool:
            results = list(pool.map(one, names, chunksize=64))
    else:
        results = [one(n) for n in names]
    for name, split, problem in results:
        if split is not None:
            out[name] = split
        else:
            problems.append(problem)
    return out, problems


def _read(path: Path, name: str, problems: list[str]) -> pa.Table | None:
    if not path.is_file():
        return None
    try:
        return schema.read_table(path, name)
    except schema.SchemaError as exc:
        problems.append(str(exc))
        return None


def _read_json(path: Path, problems: list[str]) -> Any:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        problems.append(f"{path}: unreadable JSON: {exc}")
        return None


@dataclass
class DatasetInputs:
    """One dataset folder's tables.

    Attributes:
        name: label shown on the pages (the folder name).
        annotations: schema ``annotations`` (empty table when the folder has none).
        invalid: schema ``invalid`` or ``None``.
        truth, truth_parts: schemas ``truth`` / ``truth_parts`` (synthetic sets) or ``None``.
        detections: schema ``detections`` (image frame) or ``None``.
        convert_report: the ``convert_report.json`` dict or ``None``.
        images_root: folder the ``image`` names are relative to (``None``: no images to show).
        splits: ``{image: train|val|test}`` from the content hash of each image file.
        problems: human-readable lines about what could not be read.
    """

    name: str
    annotations: pa.Table
    invalid: pa.Table | None = None
    truth: pa.Table | None = None
    truth_parts: pa.Table | None = None
    detections: pa.Table | None = None
    convert_report: dict | None = None
    images_root: Path | None = None
    splits: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    root: Path | None = None


def load_dataset(path: str | Path, compute_splits: bool = True) -> DatasetInputs:
    """Read a dataset folder (:class:`signscale.workspace.DatasetDir`).

    Raises:
        FileNotFoundError: when ``path`` is not a folder.
    """
    ds = DatasetDir(Path(path))
    if not ds.root.is_dir():
        raise FileNotFoundError(f"dataset folder {ds.root} does not exist")
    problems: list[str] = []
    ann = _read(ds.annotations_table, "annotations", problems)
    if ann is None:
        if not ds.annotations_table.is_file():
            problems.append(f"{ds.root}: no annotations.parquet (run `signscale convert` or `signscale synth`)")
        ann = schema.empty("annotations")
    images_root = ds.images if ds.images.is_dir() else None
    splits: dict[str, str] = {}
    if compute_splits and images_root is not None and ann.num_rows:
        names = pd.unique(pd.Series(ann.column("image").to_pylist()))
        splits, p = image_splits(names, images_root)
        problems += p[:20] + ([f"... {len(p) - 20} more unreadable images"] if len(p) > 20 else [])
    return DatasetInputs(
        name=ds.root.resolve().name, annotations=ann, invalid=_read(ds.invalid, "invalid", problems),
        truth=_read(ds.truth, "truth", problems), truth_parts=_read(ds.truth_parts, "truth_parts", problems),
        detections=_read(ds.detections, "detections", problems),
        convert_report=_read_json(ds.report, problems), images_root=images_root, splits=splits,
        problems=problems, root=ds.root)


@dataclass
class RunInputs:
    """One ``signscale build`` run folder's tables.

    Attributes:
        signs, parts, failures: schemas ``signs`` / ``parts`` / ``failures`` (``None`` if absent).
        report: ``report.json`` dict or ``None``.
        batches: one dict per committed batch (``.batches/*.done.json``): ``batch_id``,
            ``committed_at`` (Unix seconds), ``seconds``, ``n``, ``stage_seconds`` ({stage: s}).
        batch_failures: DataFrame ``batch_id, committed_at, stage, error`` — the failure rows of
            each committed batch with the batch's commit time (empty when no batches).
    """

    name: str
    signs: pa.Table | None = None
    parts: pa.Table | None = None
    failures: pa.Table | None = None
    report: dict | None = None
    batches: list[dict] = field(default_factory=list)
    batch_failures: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(
        {"batch_id": [], "committed_at": [], "stage": [], "error": []}))
    problems: list[str] = field(default_factory=list)
    root: Path | None = None


def load_run(path: str | Path) -> RunInputs:
    """Read a run folder (:class:`signscale.workspace.RunDir`).

    Raises:
        FileNotFoundError: when ``path`` is not a folder.
    """
    run = RunDir(Path(path))
    if not run.root.is_dir():
        raise FileNotFoundError(f"run folder {run.root} does not exist")
    problems: list[str] = []
    batches, frames = [], []
    for m in run.batch_manifests():
        doc = _read_json(m, problems)
        if not isinstance(doc, dict) or "batch_id" not in doc:
            if doc is not None:
                problems.append(f"{m}: not a batch commit record")
            continue
        batches.append({"batch_id": doc["batch_id"], "committed_at": float(doc.get("committed_at") or 0.0),
                        "seconds": float(doc.get("seconds") or 0.0), "n": int(doc.get("n") or len(doc.get("keys", []))),
                        "stage_seconds": dict(doc.get("stage_seconds") or {})})
        fpath = run.batch_table(doc["batch_id"], "failures")
        if fpath.is_file():
            try:
                t = schema.read_table(fpath, "failures", columns=["stage", "error"])
            except schema.SchemaError as exc:
                problems.append(str(exc))
                continue
            if t.num_rows:
                df = t.to_pandas()
                df.insert(0, "committed_at", batches[-1]["committed_at"])
                df.insert(0, "batch_id", doc["batch_id"])
                frames.append(df)
    out = RunInputs(name=run.root.resolve().name, signs=_read(run.signs, "signs", problems),
                    parts=_read(run.parts, "parts", problems), failures=_read(run.failures, "failures", problems),
                    report=_read_json(run.report, problems), batches=sorted(batches, key=lambda b: b["committed_at"]),
                    problems=problems, root=run.root)
    if frames:
        out.batch_failures = pd.concat(frames, ignore_index=True)
    if out.signs is None and not batches:
        problems.append(f"{run.root}: no signs.parquet and no committed batches (not a `signscale build` output?)")
    return out


@dataclass
class ModelsInputs:
    """A models folder: ``registry`` table (``None`` if absent) and every ``evaluation`` table."""

    name: str
    registry: pa.Table | None = None
    evaluation: pa.Table | None = None
    problems: list[str] = field(default_factory=list)
    root: Path | None = None


def load_models(path: str | Path) -> ModelsInputs:
    """Read a models folder (:class:`signscale.workspace.ModelsDir`) or its ``registry.parquet``.

    Raises:
        FileNotFoundError: when neither a folder nor a registry file is at ``path``.
    """
    p = Path(path)
    md = ModelsDir(p.parent if p.suffix == ".parquet" else p)
    if not md.root.is_dir():
        raise FileNotFoundError(f"models folder {md.root} does not exist")
    problems: list[str] = []
    reg = _read(md.registry, "registry", problems)
    evals = [t for t in (_read(e, "evaluation", problems) for e in md.evaluation_tables()) if t is not None]
    evaluation = schema.concat(evals, "evaluation") if evals else None
    if reg is None and evaluation is None:
        problems.append(f"{md.root}: no registry.parquet and no evaluation.parquet")
    return ModelsInputs(name=md.root.resolve().name, registry=reg, evaluation=evaluation, problems=problems,
                        root=md.root)
