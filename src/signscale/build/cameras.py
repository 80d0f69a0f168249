"""Camera intrinsics for a build: camera file, EXIF focal length, or the default field of view.

Camera file (``--camera``): CSV or Parquet with columns ``image, fx, fy, cx, cy`` (pixels).
``image`` is a path relative to IMAGES, or ``*`` for the default of all images. Column names
are read stripped and in any case (`` FX`` is ``fx``); a CSV may be UTF-8 with a byte-order
mark, and compressed (``.csv.gz``, ``.bz2``, ``.xz``). ``cx, cy`` must lie within the image
(pixels from its top left corner). Messages name a CSV row by its line in the file, as a
spreadsheet numbers it (``row 2`` is the first row under the header), and a Parquet row as
``record N`` (from 1).

Optional columns say what the camera is; the sizing engine takes its camera-pitch prior from
them (the board's elevation above the camera, a size-class cue, needs the pitch). Empty cells
and absent columns mean "not given" (the defaults, as without the columns):

* ``mount``: ``vehicle`` (a dash camera looking down the road: the fitted vehicle pitch
  prior), ``handheld`` (a phone aimed by hand: a broad fitted prior) or ``unknown`` (default:
  the pitch is estimated from the board's own tilt);
* ``pitch_deg``: the camera's measured pitch in degrees, positive above the horizon (extrinsic
  calibration, IMU); it overrides the mount's prior;
* ``pitch_sigma_deg``: its 1-σ in degrees (needs ``pitch_deg``; default
  ``SizingConfig.measured_pitch_sigma_deg``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..geometry.camera import MOUNTS, Camera, valid_pitch_deg, valid_pitch_sigma_deg

REQUIRED = ("image", "fx", "fy", "cx", "cy")
#: Optional columns: what the camera is (see the module doc).
OPTIONAL = ("mount", "pitch_deg", "pitch_sigma_deg")


class CameraFileError(ValueError):
    """The camera file as a whole is unusable (unreadable, columns missing)."""


@dataclass
class CameraTable:
    """Parsed camera file: per-image intrinsics, an optional default, and per-row problems."""

    per_image: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    default: tuple[float, float, float, float] | None = None
    problems: dict[str, str] = field(default_factory=dict)  # image → reason (bad row)
    #: image (or ``*``) → the optional columns given for its row (``mount``, ``pitch_deg``,
    #: ``pitch_sigma_deg``; only those not empty)
    kinds: dict[str, dict] = field(default_factory=dict)
    #: rows whose image cell is empty, as ``(row N: empty image cell)``: they name no image
    nameless: list[str] = field(default_factory=list)

    def camera_for(self, image: str, width: int, height: int, exif: dict | None = None) -> Camera:
        """Intrinsics for ``image``: file row, ``*`` row, EXIF 35 mm focal, else default FOV.

        Raises:
            ValueError: the camera file has an invalid row for this image, or its principal
                point lies outside this image.
        """
        if image in self.problems:
            raise ValueError(self.problems[image])
        row, key = self._row(image)
        if row is not None:
            fx, fy, cx, cy = row
            if not (0 <= cx <= width and 0 <= cy <= height):
                which = "its own row" if key == image else "the * row"
                raise ValueError(f"camera file ({which}) gives the principal point cx={cx:g}, cy={cy:g}, outside "
                                 f"this {width}x{height} px image: cx must lie within 0-{width}, cy within "
                                 f"0-{height} (pixels from the top left corner)")
            return Camera(fx, fy, cx, cy, width, height, "file", **self.kinds.get(key, {}))
        return camera_from_exif(width, height, exif)

    def _row(self, image: str) -> tuple[tuple[float, float, float, float] | None, str]:
        """``image``'s intrinsics row and the key of its optional columns: its own row, else the
        ``*`` row (``(None, "*")`` when the file has neither)."""
        row = self.per_image.get(image)
        return (row, image) if row is not None else (self.default, "*")

    def row_key(self, image: str) -> str:
        """What this file says about ``image`` (its row or the ``*`` row, its optional columns,
        or its row's problem), as a canonical string: part of the image's work key."""
        if image in self.problems:  # a bad row: the image fails on it, whatever the * row says
            return json.dumps({"problem": self.problems[image]})
        row, key = self._row(image)
        return json.dumps({"row": list(row) if row else None, "kind": self.kinds.get(key)}, sort_keys=True)

    def subset(self, images) -> "CameraTable":
        """The rows of ``images`` and the ``*`` row only: what a batch of those images needs
        (a worker gets this with each batch instead of the whole file)."""
        names = set(images)
        return CameraTable(per_image={k: v for k, v in self.per_image.items() if k in names},
                           default=self.default,
                           problems={k: v for k, v in self.problems.items() if k in names},
                           kinds={k: v for k, v in self.kinds.items() if k in names or k == "*"})

    def unmatched(self, images: list[str] | set[str]) -> list[str]:
        """Image names of the file's rows (good or bad) that name none of ``images``, sorted.

        Such rows (a deleted image, a typo, ``../x.jpg``, an absolute path) are never opened:
        names are only compared with the listed inputs' paths relative to IMAGES.
        """
        present = set(images)
        return sorted((set(self.per_image) | set(self.problems)) - present - {"*"}) + self.nameless


def camera_from_exif(width: int, height: int, exif: dict | None) -> Camera:
    f35 = (exif or {}).get("FocalLengthIn35mmFilm")
    if f35 and math.isfinite(f35) and f35 > 0:
        return Camera.from_focal_35mm(width, height, float(f35))
    return Camera.from_fov(width, height)


def _empty(v) -> bool:
    """A cell that gives nothing: None, NaN, blank, or a missing-value word (:data:`_NOT_GIVEN`)."""
    if isinstance(v, str):
        return v.strip().lower() in _NOT_GIVEN
    try:  # None, NaN, and pandas' own missing values (pd.NA of a string or Float64 column, NaT)
        return bool(pd.isna(v))
    except (TypeError, ValueError):  # not a scalar
        return False


def _camera_kind(r: dict) -> tuple[dict, str | None]:
    """The optional columns of one row as :class:`Camera` keywords, or the reason they are bad."""
    kind: dict = {}
    m = r.get("mount")
    if not _empty(m):
        m = str(m).strip().lower()
        if m not in MOUNTS:
            return {}, f"mount={r['mount']!r} is not one of {', '.join(MOUNTS)}"
        kind["mount"] = m
    for c, valid, what in (("pitch_deg", valid_pitch_deg, "a pitch within (-90, 90) degrees"),
                           ("pitch_sigma_deg", valid_pitch_sigma_deg, "a 1-sigma within (0, 45] degrees")):
        v = r.get(c)
        if _empty(v):
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            return {}, f"{c}={v!r} is not a number"
        if not valid(x):
            return {}, f"{c}={x:g} must be {what}"
        kind[c] = x
    if "pitch_sigma_deg" in kind and "pitch_deg" not in kind:
        return {}, "pitch_sigma_deg is given without pitch_deg"
    return kind, None


#: Compressed CSV camera files, by their last suffix.
_CSV_OPENERS = {".gz": "gzip", ".bz2": "bz2", ".xz": "lzma"}
#: Cells of the optional columns that mean "not given", as pandas reads them when it writes a
#: missing value (compared lower case).
_NOT_GIVEN = frozenset({"", "nan", "na", "n/a", "null", "none"})


def _header(names, path: Path) -> list[str]:
    """The column names as the file's rows are keyed: stripped, lower case (``" FX"`` is
    ``fx``); two columns of one name refuse the file."""
    cols = [str(c).strip().lower() for c in names]
    while cols and not cols[-1]:  # trailing empty header cells (a spreadsheet's)
        cols.pop()
    twice = sorted({c for c in cols if cols.count(c) > 1 and c})
    if twice:
        raise CameraFileError(f"camera file {path}: column(s) {', '.join(twice)} given twice "
                              f"(header: {', '.join(map(str, names))})")
    return cols


def _csv_records(path: Path, header_only: bool = False) -> tuple[list[str], list]:
    """The columns of a CSV camera file and ``(where, row, problem)`` per data row (none with
    ``header_only``, which reads up to the header): ``where``
    names the row as a spreadsheet shows it (its line in the file, the header being line 1
    when it comes first; blank lines count); ``row`` maps the header's columns to the row's
    cells (strings, missing cells empty); ``problem`` says what is wrong with the row's shape,
    or None. Blank lines are skipped."""
    import csv
    import importlib

    opener = _CSV_OPENERS.get(path.suffix.lower())
    mod = importlib.import_module(opener) if opener else None
    cols: list[str] | None = None
    recs = []
    with (mod.open(path, "rt", encoding="utf-8-sig", newline="") if mod
          else open(path, encoding="utf-8-sig", newline="")) as f:
        reader = csv.reader(f)
        for rec in reader:
            if not any(c.strip() for c in rec):
                continue
            if cols is None:
                cols = _header(rec, path)
                if header_only:
                    break
                continue
            n = len(rec)
            while n > len(cols) and not rec[n - 1].strip():  # trailing empty cells (a spreadsheet's)
                n -= 1
            problem = None
            if n > len(cols) or (n < len(cols) and set(cols[n:]) & set(REQUIRED)):
                # more cells than columns, or a required cell left out (trailing optional ones may be)
                problem = f"the row has {n} fields and the header {len(cols)} ({', '.join(cols)})"
            # line_num: the record's last line (a quoted cell may span lines)
            recs.append((f"row {reader.line_num}", dict(zip(cols, rec[:n] + [""] * (len(cols) - n))), problem))
    if cols is None:
        raise CameraFileError(f"camera file {path} is empty: it has no header row")
    return cols, recs


def _parquet_records(path: Path, header_only: bool = False) -> tuple[list[str], list]:
    """As :func:`_csv_records` for a Parquet camera file: ``where`` is ``record N`` (counted
    from 1 in file order); ``header_only`` reads the schema (a stored pandas index among the
    columns)."""
    if header_only:  # a file or a folder of part files (a Spark or Dask dataset), as pandas reads both
        import pyarrow.dataset as pads

        return _header(pads.dataset(path, format="parquet").schema.names, path), []
    df = pd.read_parquet(path)
    if any(name is not None for name in df.index.names):  # a named index (``image``) is a column of the file
        df = df.reset_index()
    cols = _header(df.columns, path)
    return cols, [(f"record {i + 1}", dict(zip(cols, vals)), None)
                  for i, vals in enumerate(df.itertuples(index=False, name=None))]


def _records(path: Path, header_only: bool = False) -> tuple[list[str], list]:
    """The camera file's columns and its ``(where, row, problem)`` records (none with
    ``header_only``). Columns missing refuse the file."""
    try:
        read = _parquet_records if path.suffix.lower() == ".parquet" else _csv_records
        cols, recs = read(path, header_only)
    except CameraFileError:
        raise
    except FileNotFoundError:
        raise CameraFileError(f"camera file not found: {path}") from None
    except UnicodeDecodeError as exc:
        raise CameraFileError(f"cannot read camera file {path}: it is not UTF-8 text ({exc})") from None
    except Exception as exc:
        raise CameraFileError(f"cannot read camera file {path}: {exc}") from None
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise CameraFileError(f"camera file {path}: missing column(s) {', '.join(missing)} (need {', '.join(REQUIRED)})")
    return cols, recs


def _image_name(v) -> str | None:
    """A row's ``image`` cell as the listing names an input (relative to IMAGES, without a
    leading ``./``), or None when the cell is empty."""
    if _empty(v):
        return None
    image = str(v).strip()
    while image.startswith("./"):  # the same path as the listing's (relative to IMAGES)
        image = image[2:]
    return image or None


def _intrinsics(r: dict) -> tuple[list[float], str | None]:
    """A row's fx, fy, cx, cy, or the reason they are bad."""
    vals = []
    for c in ("fx", "fy", "cx", "cy"):
        cell = r[c]
        try:
            v = float(cell)
        except (TypeError, ValueError):
            return vals, f"{c}={cell!r} is not a number"
        if not math.isfinite(v):
            return vals, f"{c}={cell!r} is not finite"
        if c in ("fx", "fy") and v <= 0:
            return vals, f"{c}={v:g} must be a positive focal length in pixels"
        vals.append(v)
    return vals, None


def _both(first: str, second: str) -> str:
    """Two rows named together: ``row 3``, ``row 4`` → ``rows 3 and 4``."""
    kind, n1 = first.split(" ", 1)
    return f"{kind}s {n1} and {second.split(' ', 1)[1]}"


def check_camera_file(path: str | Path | None) -> None:
    """The checks of :func:`read_camera_file` that its header decides, reading no further
    (a cheap check before a build starts; a file of a million rows takes some 20 s to read):
    the file is there and readable, not empty, has the required columns, none twice.

    Raises:
        CameraFileError: as :func:`read_camera_file`.
    """
    if path is not None:
        _records(Path(path), header_only=True)


def read_camera_file(path: str | Path | None) -> CameraTable:
    """Parse a camera file. Bad rows are recorded in ``problems``, not raised; a row with an
    empty ``image`` cell names no image and is listed by :meth:`CameraTable.unmatched`.

    Raises:
        CameraFileError: unreadable or empty file, columns missing or given twice, a bad or
            ambiguous ``*`` row.
    """
    table = CameraTable()
    if path is None:
        return table
    path = Path(path)
    _, recs = _records(path)
    first_row: dict[str, tuple[str, tuple, str | None]] = {}  # image → (where, values, problem) of its first row
    for where, r, bad in recs:
        image = _image_name(r["image"])
        if image is None:
            table.nameless.append(f"({where}: empty image cell)")
            continue
        vals: list[float] = []
        if not bad:
            vals, bad = _intrinsics(r)
        kind: dict = {}
        if not bad:
            kind, bad = _camera_kind(r)
        said = (tuple(vals), tuple(sorted(kind.items())))  # what the row says of its image
        seen = first_row.setdefault(image, (where, said, bad))
        if seen[0] != where and (seen[1] != said or seen[2] or bad):
            # two rows for one image that do not say the same: which one is meant is not known
            bad = f"{_both(seen[0], where)} both give {image!r}, with different values: keep one"
            table.per_image.pop(image, None)
            table.kinds.pop(image, None)
            if image == "*":
                table.default = None
        if image in table.problems:  # a row of an image already refused: it stays refused
            continue
        if bad:
            table.problems[image] = f"camera file {where} ({image}): {bad}"
            continue
        if kind:
            table.kinds[image] = kind
        if image == "*":
            table.default = tuple(vals)  # type: ignore[assignment]
        else:
            table.per_image[image] = tuple(vals)  # type: ignore[assignment]
    if "*" in table.problems:  # the row every image without its own falls back on
        raise CameraFileError(table.problems["*"])
    return table
