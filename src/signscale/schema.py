"""Every table signscale reads or writes, as pyarrow schemas, plus validated, atomic I/O.

This module is the single owner of table layouts. Each table has a name (``"signs"``,
``"parts_catalog"``...) registered in :data:`SCHEMAS`; :func:`read_table` and
:func:`write_table` take that name, check the table against the schema and refuse a wrong
one with a :class:`SchemaError` that names the column and the problem.

Rules applied by :func:`validate`:

* every schema column must be present (extra columns are kept, after the schema's own);
* a column whose type differs is cast when the cast is lossless (``int64`` → ``float64``,
  ``large_string`` → ``string``, ...); otherwise it is refused;
* a non-nullable column must not contain nulls.

Writes go to a temporary file in the destination folder and are renamed into place, so a
reader sees the old file or the new one, never half a file. The temporary's name carries the
writer's process id (``.<name>.<pid>.<random>.tmp``), so a later run can tell the leftovers of a
killed writer from a live writer's file (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import contextlib
import errno
import functools
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import pyarrow as pa
import pyarrow.parquet as pq

SCHEMA_VERSION = "1"
_META_NAME = b"signscale.table"
_META_VERSION = b"signscale.schema_version"


class SchemaError(ValueError):
    """A table does not match its schema; the message names the table, column and problem."""


def _f(name: str, typ: pa.DataType, nullable: bool = True, doc: str = "") -> pa.Field:
    meta = {b"doc": doc.encode()} if doc else None
    return pa.field(name, typ, nullable=nullable, metadata=meta)


S, F64, I32, I64, B = pa.string(), pa.float64(), pa.int32(), pa.int64(), pa.bool_()
QUAD = pa.list_(pa.float64(), 8)  # x1,y1,...,x4,y4 — corners TL, TR, BR, BL
TS = pa.timestamp("us", tz="UTC")

# ---------------------------------------------------------------- knowledge bases
PARTS_CATALOG = pa.schema([
    _f("id", S, False, "unique row id, e.g. general-arrow-shaft_width-H300"),
    _f("road_class", S, False, "general | expressway"),
    _f("part", S, False, "arrow | route_shield | text_line | border | ..."),
    _f("dimension", S, False, "shaft_width | width | height | char_height | line_width ..."),
    _f("value_mm", F64, False, "standard value in millimetres"),
    _f("tolerance_mm", F64, False, "half-width of the manufacturing / design tolerance"),
    _f("size_class", S, False, "character-height class the row belongs to, e.g. H300"),
    _f("char_height_mm", F64, False, "character height H of the size class"),
    _f("source", S, False, "citation of the standard the value comes from"),
    _f("confirmed", B, False, "true when the source states the value explicitly"),
    _f("notes", S, True),
])

DESIGN_CATALOG = pa.schema([
    _f("design_id", S, False, "unique record id"),
    _f("structure_type", S, False, "roadside | cantilever_l | cantilever_f | gantry"),
    _f("road_class", S, False, "general | expressway"),
    _f("board_width_mm", F64, False),
    _f("board_height_mm", F64, False),
    _f("board_thickness_mm", F64, False),
    _f("column_count", I32, False, "1 (roadside single, cantilever) or 2 (two posts, gantry)"),
    _f("column_diameter_mm", F64, False, "outer diameter of the support column (STK pipe)"),
    _f("column_length_mm", F64, False, "column height above the road surface"),
    _f("column_spacing_mm", F64, True, "centre distance between the two columns/legs"),
    _f("arm_count", I32, False, "0 (roadside), 1 (L), 2 (F, gantry beams)"),
    _f("arm_diameter_mm", F64, True),
    _f("arm_length_mm", F64, True, "column centre to arm tip (gantry: beam length)"),
    _f("arm_spacing_mm", F64, True, "vertical centre distance between the two arms/beams"),
    _f("edge_to_column_mm", F64, False, "horizontal distance board edge → column centre"),
    _f("clearance_mm", F64, False, "board bottom edge above the road"),
    _f("char_height_mm", F64, False, "character height of the board layout"),
    _f("source", S, False, "provenance: the rule that produced the record"),
])

# ---------------------------------------------------------------- annotations (native, table form)
ANNOTATIONS = pa.schema([
    _f("image", S, False, "image path relative to the image root (POSIX separators)"),
    _f("width", I32, False),
    _f("height", I32, False),
    _f("part_id", S, False, "unique within the image"),
    _f("sign_id", S, True, "group of parts forming one sign"),
    _f("part", S, False, "a class of signscale.vocab.PART_CLASSES"),
    _f("frame", S, False, "image | board"),
    _f("board_id", S, True, "for frame=board: the part_id of the board quad"),
    _f("quad", QUAD, False, "4 corners TL,TR,BR,BL; image px, or board-normalised u,v in [0,1]"),
    _f("occluded", B, False),
    _f("attributes", S, True, "JSON object of tool attributes"),
    _f("source_format", S, False, "native | cvat | labelstudio | labelme | coco | synth"),
])

#: Items of an annotation conversion that failed validation (``signscale convert``).
INVALID = pa.schema([
    _f("file", S, False, "annotation file the item came from"),
    _f("image", S, False, "image name as written in the file ('' for file-level problems)"),
    _f("part_id", S, True, "part id; null for image- or file-level problems"),
    _f("error", S, False, "machine-readable kind: vertex_count, self_intersecting, out_of_bounds, ..."),
    _f("message", S, False, "human-readable reason"),
])

# ---------------------------------------------------------------- detector output
DETECTIONS = pa.schema([
    _f("image", S, False),
    _f("det_id", S, False),
    _f("stage", S, False, "scene | board"),
    _f("part", S, False),
    _f("confidence", F64, False),
    _f("x1", F64, False), _f("y1", F64, False), _f("x2", F64, False), _f("y2", F64, False),
    _f("quad", QUAD, True, "corner keypoints where the model predicts them"),
    _f("frame", S, False, "image | board"),
    _f("model_id", S, True),
])

# ---------------------------------------------------------------- build outputs (contract)
SIGNS = pa.schema([
    _f("image", S, False),
    _f("sign_id", S, False),
    _f("board_width_m", F64, True), _f("board_height_m", F64, True),
    _f("board_width_lo_m", F64, True), _f("board_width_hi_m", F64, True),
    _f("board_height_lo_m", F64, True), _f("board_height_hi_m", F64, True),
    _f("road_class", S, True),
    _f("structure_type", S, True),
    _f("design_id", S, True),
    _f("basis", S, False),
    _f("column_diameter_m", F64, True), _f("column_height_m", F64, True),
    _f("distance_m", F64, True),
    _f("clearance_m", F64, True),
    _f("asset", S, True),
    _f("status", S, False, "ok | fallback | failed"),
    # extensions
    _f("size_class", S, True),
    _f("char_height_mm", F64, True),
    _f("confidence", F64, True),
    _f("camera_source", S, True, "file | exif | default"),
    _f("board_quad", QUAD, True),
    _f("basis_detail", S, True, "JSON: references used/rejected, scales, design match"),
    _f("lat", F64, True), _f("lon", F64, True), _f("heading_deg", F64, True),
    _f("input_sha256", S, True),
    # the sign-level values the asset is made from, with their intervals (since session 28)
    _f("column_diameter_lo_m", F64, True), _f("column_diameter_hi_m", F64, True),
    _f("column_height_lo_m", F64, True), _f("column_height_hi_m", F64, True),
    _f("clearance_lo_m", F64, True), _f("clearance_hi_m", F64, True),
    _f("arm_diameter_m", F64, True), _f("arm_diameter_lo_m", F64, True), _f("arm_diameter_hi_m", F64, True),
    _f("arm_length_m", F64, True), _f("arm_length_lo_m", F64, True), _f("arm_length_hi_m", F64, True),
])

#: Nullable columns added to a table after its first release, by table: a table written before
#: (a run folder of an earlier version, its committed batches) reads with them null, so an
#: older folder resumes and rebuilds instead of failing on a missing column.
ADDED_LATER: dict[str, frozenset[str]] = {
    "signs": frozenset({"column_diameter_lo_m", "column_diameter_hi_m", "column_height_lo_m", "column_height_hi_m",
                        "clearance_lo_m", "clearance_hi_m", "arm_diameter_m", "arm_diameter_lo_m",
                        "arm_diameter_hi_m", "arm_length_m", "arm_length_lo_m", "arm_length_hi_m"}),
}

PARTS = pa.schema([
    _f("sign_id", S, False),
    _f("part_id", S, False),
    _f("part", S, False),
    _f("source", S, False, "detected | design | annotated"),
    _f("confidence", F64, True),
    _f("x1", F64, True), _f("y1", F64, True), _f("x2", F64, True), _f("y2", F64, True),
    _f("quad", QUAD, True),
    _f("width_m", F64, True), _f("width_lo_m", F64, True), _f("width_hi_m", F64, True),
    _f("height_m", F64, True), _f("height_lo_m", F64, True), _f("height_hi_m", F64, True),
    _f("diameter_m", F64, True), _f("diameter_lo_m", F64, True), _f("diameter_hi_m", F64, True),
    _f("length_m", F64, True), _f("length_lo_m", F64, True), _f("length_hi_m", F64, True),
])

FAILURES = pa.schema([
    _f("image", S, False, "the input item (image, annotation file, row) that failed"),
    _f("stage", S, False, "load | camera | detect | size | assemble | worker | convert | validate | ..."),
    _f("error", S, False, "short machine-readable error kind"),
    _f("message", S, False, "human-readable reason"),
    _f("input_sha256", S, True),
])

#: ``images.parquet`` of a build: one row per input listed, what came of it (an extension of the
#: contract, derived from the other tables when they are compacted)
IMAGES = pa.schema([
    _f("image", S, False, "input path relative to the image root"),
    _f("input_sha256", S, True, "sha256 of its bytes; null when this build could not read it"),
    _f("signs", pa.int64(), False, "its rows in signs.parquet"),
    _f("failures", pa.int64(), False, "its rows in failures.parquet"),
    _f("outcome", S, False, "signs (at least one sign row) | no_sign (read and looked at, no sign found) | "
                            "failed (failure rows only)"),
    _f("error", S, True, "'<stage>: <error>' of its first failure row"),
])

# ---------------------------------------------------------------- ground truth (synth)
TRUTH = pa.schema([
    _f("image", S, False),
    _f("sign_id", S, False),
    _f("design_id", S, False),
    _f("structure_type", S, False),
    _f("road_class", S, False),
    _f("size_class", S, False),
    _f("char_height_mm", F64, False),
    _f("board_width_m", F64, False), _f("board_height_m", F64, False),
    _f("column_diameter_m", F64, False), _f("column_height_m", F64, False),
    _f("arm_diameter_m", F64, True), _f("arm_length_m", F64, True),
    _f("clearance_m", F64, False),
    _f("distance_m", F64, False, "camera centre to board centre"),
    _f("image_width", I32, False), _f("image_height", I32, False),
    _f("fx", F64, False), _f("fy", F64, False), _f("cx", F64, False), _f("cy", F64, False),
    _f("camera_model", S, False, "kitti | cityscapes | nuscenes | phone | ..."),
    _f("camera_height_m", F64, False),
    _f("rvec", pa.list_(F64, 3), False, "board-to-camera rotation (Rodrigues)"),
    _f("tvec", pa.list_(F64, 3), False, "board centre in camera coordinates, metres"),
    _f("board_quad", QUAD, False, "projected board corners TL,TR,BR,BL in px"),
])

TRUTH_PARTS = pa.schema([
    _f("image", S, False),
    _f("sign_id", S, False),
    _f("part_id", S, False),
    _f("part", S, False),
    _f("width_m", F64, True),
    _f("height_m", F64, True),
    _f("stroke_m", F64, True, "arrow shaft width"),
    _f("diameter_m", F64, True),
    _f("length_m", F64, True),
])

# ---------------------------------------------------------------- models
REGISTRY = pa.schema([
    _f("model_id", S, False),
    _f("stage", S, False, "scene | board"),
    _f("path", S, False, "ONNX file, relative to the registry folder"),
    _f("dataset_hash", S, False, "content hash of the training dataset"),
    _f("params", S, False, "JSON of training parameters"),
    _f("metrics", S, False, "JSON of evaluation metrics"),
    _f("files", S, False, "JSON {file: sha256}"),
    _f("created_at", TS, False),
    _f("parent_model", S, True),
    _f("promoted", B, False),
    _f("notes", S, True),
    # extensions
    _f("promoted_at", TS, True, "when the row was last promoted (null: never)"),
    _f("imgsz", I32, True, "network input size (square) the ONNX file was exported at"),
])

EVALUATION = pa.schema([
    _f("model_id", S, False),
    _f("backend", S, False, "pytorch | onnx"),
    _f("dataset_hash", S, False),
    _f("split", S, False),
    _f("part", S, False, "a class name, or 'all'"),
    _f("precision", F64, True), _f("recall", F64, True),
    _f("map50", F64, True), _f("map50_95", F64, True),
    _f("corner_error_px", F64, True, "mean board-quad corner error (board rows / all)"),
    _f("created_at", TS, False),
    # extensions
    _f("stage", S, True, "scene | board"),
    _f("n_images", I32, True),
    _f("n_instances", I32, True, "ground-truth instances of the class (all: of every class)"),
    _f("corner_error_median_px", F64, True, "median board-quad corner error"),
    _f("confusion", S, True, "JSON {labels, matrix[pred][true]} at conf 0.25, IoU 0.5 (part='all' rows)"),
    _f("ms_per_image", F64, True, "mean inference time incl. pre/post-processing"),
])

SIGNALS = pa.schema([
    _f("sign_id", S, False),
    _f("id", S, False, "OpenDRIVE signal id"),
    _f("name", S, False),
    _f("country", S, False),
    _f("type", S, False),
    _f("subtype", S, False),
    _f("width", F64, False), _f("height", F64, False),
    _f("zOffset", F64, True, "board bottom above the road"),
    _f("hOffset", F64, False),
    _f("s", F64, True), _f("t", F64, True),
    _f("orientation", S, False),
    _f("lat", F64, True), _f("lon", F64, True), _f("heading_deg", F64, True),
    _f("xml", S, False, "the <signal> element"),
    # extensions
    _f("countryRevision", S, True, "revision of the country's sign catalogue the type/subtype refer to"),
])

# ---------------------------------------------------------------- build bookkeeping
INPUT_STAMPS = pa.schema([
    _f("image_root", S, False, "the image folder (resolved) or URL the path is relative to"),
    _f("image", S, False, "input path relative to the image root"),
    _f("stamp", S, False, "what the listing saw of the file: size, times, inode (local) or the store's versions"),
    _f("input_sha256", S, False, "sha256 of the input's bytes while it had that stamp"),
])

SCHEMAS: dict[str, pa.Schema] = {
    "parts_catalog": PARTS_CATALOG,
    "design_catalog": DESIGN_CATALOG,
    "annotations": ANNOTATIONS,
    "invalid": INVALID,
    "detections": DETECTIONS,
    "signs": SIGNS,
    "parts": PARTS,
    "failures": FAILURES,
    "images": IMAGES,
    "truth": TRUTH,
    "truth_parts": TRUTH_PARTS,
    "registry": REGISTRY,
    "evaluation": EVALUATION,
    "signals": SIGNALS,
    "input_stamps": INPUT_STAMPS,
}


def schema_of(name: str) -> pa.Schema:
    try:
        return SCHEMAS[name]
    except KeyError:
        raise SchemaError(f"unknown table {name!r}; known: {', '.join(sorted(SCHEMAS))}") from None


def _lossless(src: pa.DataType, dst: pa.DataType) -> bool:
    if src == dst or pa.types.is_null(src):
        return True
    if pa.types.is_integer(src) and (pa.types.is_floating(dst) or pa.types.is_integer(dst)):
        return True
    if pa.types.is_floating(src) and pa.types.is_floating(dst):
        return True
    if (pa.types.is_string(src) or pa.types.is_large_string(src)) and pa.types.is_string(dst):
        return True
    if pa.types.is_dictionary(src):
        return _lossless(src.value_type, dst)
    if pa.types.is_timestamp(src) and pa.types.is_timestamp(dst):
        return True
    if (pa.types.is_list(src) or pa.types.is_large_list(src) or pa.types.is_fixed_size_list(src)) and (
        pa.types.is_list(dst) or pa.types.is_fixed_size_list(dst)
    ):
        return _lossless(src.value_type, dst.value_type)
    return False


def type_problem(src: pa.DataType, dst: pa.DataType) -> str | None:
    """Why a column of type ``src`` cannot be read as the schema's ``dst`` (None when it can
    be, losslessly): what :func:`validate` refuses."""
    return None if _lossless(src, dst) else f"type {src}, expected {dst}"


def validate(table: pa.Table, name: str) -> pa.Table:
    """Check ``table`` against schema ``name``; return it cast to the schema (extras kept).

    Raises:
        SchemaError: naming the table, the column and the problem.
    """
    schema = schema_of(name)
    problems: list[str] = []
    columns: list[pa.ChunkedArray] = []
    later = ADDED_LATER.get(name, frozenset())
    for field in schema:
        if field.name not in table.column_names:
            if field.name in later and field.nullable:  # written before the column was added
                columns.append(pa.chunked_array([pa.nulls(table.num_rows, field.type)], field.type))
                continue
            problems.append(f"column {field.name!r}: missing (expected {field.type})")
            continue
        col = table.column(field.name)
        why = type_problem(col.type, field.type)
        if why:
            problems.append(f"column {field.name!r}: {why}")
            continue
        try:
            col = col.cast(field.type)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            problems.append(f"column {field.name!r}: cannot convert {col.type} to {field.type}: {exc}")
            continue
        if not field.nullable and col.null_count:
            problems.append(f"column {field.name!r}: {col.null_count} null value(s) in a required column")
            continue
        columns.append(col)
    if problems:
        raise SchemaError(f"table {name!r} does not match its schema: " + "; ".join(problems))
    extras = [c for c in table.column_names if c not in schema.names]
    out = pa.table(columns, schema=schema)
    for c in extras:
        out = out.append_column(table.schema.field(c), table.column(c))
    meta = dict(out.schema.metadata or {})
    meta.update({_META_NAME: name.encode(), _META_VERSION: SCHEMA_VERSION.encode()})
    return out.replace_schema_metadata(meta)


def to_table(data: Any, name: str) -> pa.Table:
    """Build a validated table from a pyarrow Table, a pandas DataFrame or a list of row dicts."""
    schema = schema_of(name)
    if isinstance(data, pa.Table):
        table = data
    elif isinstance(data, list):
        if not data:
            return empty(name)
        names = list(schema.names) + [k for k in data[0] if k not in schema.names]
        cols = {n: [row.get(n) for row in data] for n in names}
        arrays = []
        for n in names:
            typ = schema.field(n).type if n in schema.names else None
            try:
                arrays.append(pa.array(cols[n], type=typ))
            except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError) as exc:
                raise SchemaError(f"table {name!r}: column {n!r}: {exc}") from None
        table = pa.table(arrays, names=names)
    else:  # pandas DataFrame
        try:
            table = pa.Table.from_pandas(data, preserve_index=False)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise SchemaError(f"table {name!r}: {exc}") from None
    return validate(table, name)


def empty(name: str) -> pa.Table:
    """An empty table with the schema ``name``."""
    return validate(schema_of(name).empty_table(), name)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def _atomic_target(path: Path) -> tuple[int, str]:
    """A temporary file beside ``path`` (``.<name>.<pid>.<random>.tmp``) with normal file
    permissions (mkstemp makes 0600)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, _FILE_MODE)
    return fd, tmp


# mkstemp's random part is letters, digits and "_", never a dot
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[A-Za-z0-9_]+\.tmp$")


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (owner of a temporary or partial folder).

    A number that cannot be a process id (≤ 0, or beyond any pid) counts as alive: what it
    names is left alone."""
    if not 0 < pid < 2 ** 31:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    except OSError:
        return False
    return True


def remove_stale_temporaries(folder: str | os.PathLike, names: Iterable[str] | None = None) -> list[Path]:
    """Remove the atomic-write temporaries in ``folder`` whose writer process is gone (a writer
    killed between creating its temporary and the rename); returns what was removed.

    ``names`` limits the sweep to the temporaries of those target file names. A temporary of a
    live process (this one included) stays, and so does every other file. Process ids are of
    this machine: a folder shared by writers on several machines needs the caller's own lock.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    wanted = None if names is None else set(names)
    removed = []
    for p in folder.iterdir():
        m = _TEMPORARY.match(p.name)
        if not m or (wanted is not None and m["name"] not in wanted):
            continue
        if process_alive(int(m["pid"])) or not p.is_file():
            continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return sorted(removed)


@contextlib.contextmanager
def _atomic_file(path: Path, mode: str, **kw):
    """An open temporary file beside ``path`` that replaces it (fsynced) when the block ends
    without an error, and is removed when it raises."""
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, mode, **kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    with _atomic_file(path, "wb") as fh:
        fh.write(data)
    return path


def atomic_write_files(items: Iterable[tuple[str | os.PathLike, bytes]]) -> list[Path]:
    """Write each ``(path, data)`` as :func:`atomic_write_bytes` does (a temporary beside it,
    then a rename), all of them made durable by one sync of their filesystem(s) before the
    first rename instead of one fsync per file (a batch of the build's assets: one system call
    instead of 64 fsyncs; docs/benchmarks/bulk-build.md, session 16's syncfs run,
    for what it saved).

    Where ``syncfs`` is not to be relied on (:func:`_syncfs`), each temporary is fsynced
    through its own handle, as :func:`atomic_write_bytes` does; where a ``syncfs`` call fails,
    every temporary is fsynced after it. When anything fails, the temporaries not yet renamed
    are removed and the error is raised; files renamed before it stay (each is whole).
    """
    syncfs = _syncfs()
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in items:
            path = Path(path)
            fd, tmp = _atomic_target(path)
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                if syncfs is None:
                    fh.flush()
                    os.fsync(fh.fileno())
        if syncfs is not None:
            _sync_files([tmp for tmp, _ in staged], syncfs)
        done = []
        for tmp, path in staged:
            os.replace(tmp, path)
            done.append(path)
        return done
    except BaseException:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)
        raise


@functools.lru_cache(maxsize=1)
def _syncfs():
    """libc's ``syncfs(fd)`` through ctypes, or None where it is missing or not to be relied on:
    other systems than Linux, and Linux before 5.8, whose ``syncfs`` returns 0 even when the
    writeback failed (an fsync reports it)."""
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return None
    try:
        major, minor = (int(v) for v in re.match(r"(\d+)\.(\d+)", os.uname().release).groups())
    except (AttributeError, ValueError):
        return None
    if (major, minor) < (5, 8):
        return None
    try:
        fn = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).syncfs
    except Exception:  # no libc by that name, or no syncfs in it
        return None
    fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
    return fn


def _sync_files(paths: list[str], syncfs) -> None:
    """Make the data of the closed files ``paths`` durable: one ``syncfs`` per filesystem they
    lie on, else (a call failed) one fsync per file."""
    if not paths:
        return
    devices: dict[int, str] = {}
    for p in paths:
        devices.setdefault(os.stat(p).st_dev, p)
    ok = True
    for p in devices.values():
        fd = os.open(p, os.O_RDONLY)
        try:
            ok = syncfs(fd) == 0 and ok
        finally:
            os.close(fd)
    if not ok:
        _fsync_each(paths)


def _fsync_each(paths: list[str]) -> None:
    for p in paths:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def fsync_dir(path: str | os.PathLike) -> None:
    """Make the renames and unlinks done in folder ``path`` durable (fsync of the folder), so a
    file written after them (a commit record) never outlives them in a power loss. Filesystems
    that cannot fsync a folder (``EINVAL``, ``ENOTSUP``) are left as they are."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except FileNotFoundError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def sync_files(paths: list[str | os.PathLike]) -> None:
    """Make the data of the closed files ``paths`` durable: one ``syncfs`` per filesystem they
    lie on where it can be relied on (:func:`_syncfs`), else one fsync per file."""
    syncfs = _syncfs()
    paths = [str(p) for p in paths]
    if syncfs is not None:
        _sync_files(paths, syncfs)
    else:
        _fsync_each(paths)


def atomic_copy(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy ``src`` (contents and times) to ``dst`` via a temporary file beside it and a rename."""
    dst = Path(dst)
    fd, tmp = _atomic_target(dst)
    os.close(fd)
    try:
        shutil.copy2(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dst


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_chunks(path: str | os.PathLike, chunks: Iterable[str]) -> Path:
    """Write the text ``chunks`` (UTF-8), one after another, to ``path`` via a temporary file
    beside it and a rename: a file larger than memory is never held whole."""
    path = Path(path)
    with _atomic_file(path, "w", encoding="utf-8", newline="") as fh:
        for chunk in chunks:
            fh.write(chunk)
    return path


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def write_table(data: Any, path: str | os.PathLike, name: str) -> Path:
    """Validate ``data`` against schema ``name`` and write it to ``path`` as Parquet, atomically."""
    table = to_table(data, name)
    path = Path(path)
    fd, tmp = _atomic_target(path)
    os.close(fd)
    try:
        pq.write_table(table, tmp, compression="zstd")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_table(path: str | os.PathLike, name: str, columns: Iterable[str] | None = None) -> pa.Table:
    """Read a Parquet (or CSV) file and validate it against schema ``name``.

    Raises:
        SchemaError: when the file is unreadable or a column is missing / of the wrong type.
    """
    path = Path(path)
    try:
        if path.suffix.lower() == ".csv":
            table = read_csv(path, name)
        else:
            table = pq.read_table(path)
    except FileNotFoundError:
        raise SchemaError(f"table {name!r}: file not found: {path}") from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise SchemaError(f"table {name!r}: cannot read {path}: {exc}") from None
    table = validate(table, name)
    if columns is not None:
        table = table.select(list(columns))
    return table


def read_csv(path: str | os.PathLike, name: str) -> pa.Table:
    """Read a CSV with the column types of schema ``name`` (not yet validated)."""
    import pyarrow.csv as pacsv

    schema = schema_of(name)
    header = Path(path).read_text(encoding="utf-8").splitlines()[:1]
    present = header[0].split(",") if header else []
    types = {f.name: f.type for f in schema if f.name in present and not pa.types.is_list(f.type)}
    opts = pacsv.ConvertOptions(column_types=types, strings_can_be_null=True,
                                true_values=["true", "True", "1"], false_values=["false", "False", "0"])
    try:
        return pacsv.read_csv(path, convert_options=opts)
    except pa.ArrowInvalid as exc:
        raise SchemaError(f"table {name!r}: {path}: {exc}") from None


def table_name(path: str | os.PathLike) -> str | None:
    """The schema name recorded in a Parquet file written by :func:`write_table`."""
    meta = pq.read_schema(path).metadata or {}
    value = meta.get(_META_NAME)
    return value.decode() if value else None


def rows(table: pa.Table) -> list[dict[str, Any]]:
    return table.to_pylist()


def concat(tables: Iterable[pa.Table], name: str) -> pa.Table:
    tables = [validate(t, name) for t in tables]
    if not tables:
        return empty(name)
    return validate(pa.concat_tables(tables, promote_options="default"), name)


def describe(name: str) -> Mapping[str, str]:
    """Column → ``type [required] doc`` for documentation."""
    out = {}
    for f in schema_of(name):
        doc = (f.metadata or {}).get(b"doc", b"").decode()
        out[f.name] = f"{f.type}{'' if f.nullable else ' (required)'} {doc}".strip()
    return out
