"""Every path signscale uses is asked for here, never built by hand elsewhere.

Three kinds of folders:

* the **bundled** resources of the project (catalogs, sample images, shipped models);
* a **run** folder written by ``signscale build`` (the contract's output layout);
* a **dataset** folder written by ``synth`` / ``convert`` (images, annotations, YOLO sets).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path, PurePosixPath


class PathEscapeError(ValueError):
    """A path taken from an input file points outside the folder it must stay in."""


def project_root() -> Path:
    """The repository root (where ``catalogs/`` and ``data/`` live)."""
    env = os.environ.get("SIGNSCALE_ROOT")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "catalogs").is_dir() and (parent / "pyproject.toml").is_file():
            return parent
    return here.parents[2]


def catalogs_dir() -> Path:
    return project_root() / "catalogs"


def parts_catalog_csv() -> Path:
    return catalogs_dir() / "parts_catalog.csv"


def parts_catalog_parquet() -> Path:
    return catalogs_dir() / "parts_catalog.parquet"


def design_catalog_csv() -> Path:
    return catalogs_dir() / "design_catalog.csv"


def design_catalog_parquet() -> Path:
    return catalogs_dir() / "design_catalog.parquet"


def data_dir() -> Path:
    return project_root() / "data"


def models_dir() -> Path:
    return data_dir() / "models"


def shipped_models() -> "ModelsDir":
    """The models shipped with the package (``data/models``)."""
    return ModelsDir(models_dir())


def sample_images_dir() -> Path:
    return data_dir() / "samples"


def fonts_dir() -> Path:
    return data_dir() / "fonts"


def safe_join(root: str | os.PathLike, relative: str) -> Path:
    """Resolve ``relative`` (from an annotation, manifest or archive) inside ``root``.

    Raises:
        PathEscapeError: for absolute paths, ``..`` escapes and symlinks leading outside.
    """
    if not isinstance(relative, str) or not relative or "\x00" in relative:
        raise PathEscapeError(f"invalid path {relative!r}")
    rel = relative.replace("\\", "/")
    if rel.startswith("/") or PurePosixPath(rel).is_absolute() or (len(rel) > 1 and rel[1] == ":"):
        raise PathEscapeError(f"absolute path not allowed: {relative!r}")
    root_res = Path(root).resolve()
    target = (root_res / rel).resolve()
    if target != root_res and root_res not in target.parents:
        raise PathEscapeError(f"path escapes its root {str(root)!r}: {relative!r}")
    return target


def check_output_folder(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a folder to write into: it is one, or it can be made (no file is in the way,
    at ``path`` or above it). Returns it as a Path.

    Raises:
        NotADirectoryError: naming the option, the path and the file in the way.
    """
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists() or q.is_symlink():
            if not q.is_dir():
                where = "is a file" if q == p else f"is below {str(q)!r}, which is a file"
                raise NotADirectoryError(f"{option} {str(p)!r} {where}, not a folder: give the folder to write the "
                                         "tables and assets to")
            break
    return p


@dataclass(frozen=True)
class RunDir:
    """Output folder of ``signscale build`` (see the contract)."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def signs(self) -> Path: return self.root / "signs.parquet"
    @property
    def parts(self) -> Path: return self.root / "parts.parquet"
    @property
    def failures(self) -> Path: return self.root / "failures.parquet"
    @property
    def signals(self) -> Path: return self.root / "signals.parquet"
    @property
    def signals_xml(self) -> Path: return self.root / "signals.xodr.xml"
    @property
    def images(self) -> Path: return self.root / "images.parquet"
    @property
    def report(self) -> Path: return self.root / "report.json"
    @property
    def assets(self) -> Path: return self.root / "assets"
    @property
    def batches(self) -> Path: return self.root / ".batches"
    @property
    def lock(self) -> Path: return self.root / ".lock"
    @property
    def input_stamps(self) -> Path: return self.root / ".input_stamps.parquet"
    @property
    def compacted(self) -> Path: return self.root / ".compacted.json"
    @property
    def pushed_outputs(self) -> Path: return self.root / ".pushed_outputs.json"

    def bookkeeping(self) -> tuple[Path, ...]:
        """The build's own files beside the outputs: the input stamps, the compaction record and
        (in a staging folder of a URL ``--out``) what was last uploaded of the outputs."""
        return (self.input_stamps, self.compacted, self.pushed_outputs)

    def outputs(self) -> tuple[Path, ...]:
        """The top-level output files: the four tables, the images table, the signals XML and the report."""
        return (self.signs, self.parts, self.failures, self.signals, self.images, self.signals_xml, self.report)

    def asset(self, sign_id: str) -> Path:
        return self.assets / f"{sign_id}.glb"

    def batch_manifests(self) -> list[Path]:
        """Commit records ``.batches/<batch_id>.done.json`` of the committed batches, sorted."""
        return sorted(self.batches.glob("*.done.json")) if self.batches.is_dir() else []

    def batch_table(self, batch_id: str, name: str) -> Path:
        """Part file of table ``name`` (signs, parts, failures, signals) of one batch."""
        return self.batches / f"{batch_id}.{name}.parquet"

    def asset_rel(self, sign_id: str) -> str:
        return f"assets/{sign_id}.glb"


@dataclass(frozen=True)
class DatasetDir:
    """A dataset folder: images + native annotations (+ truth), and derived YOLO sets."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def images(self) -> Path: return self.root / "images"
    @property
    def annotations(self) -> Path: return self.root / "annotations.json"
    @property
    def annotations_table(self) -> Path: return self.root / "annotations.parquet"
    @property
    def truth(self) -> Path: return self.root / "truth.parquet"
    @property
    def truth_parts(self) -> Path: return self.root / "truth_parts.parquet"
    @property
    def yolo_scene(self) -> Path: return self.root / "yolo" / "scene"
    @property
    def yolo_scene_pose(self) -> Path: return self.root / "yolo" / "scene_pose"
    @property
    def yolo_board(self) -> Path: return self.root / "yolo" / "board"
    @property
    def yolo_structure(self) -> Path: return self.root / "yolo" / "structure"
    @property
    def report(self) -> Path: return self.root / "convert_report.json"
    @property
    def invalid(self) -> Path: return self.root / "invalid.parquet"
    @property
    def detections(self) -> Path:
        """Detector output over ``images/`` (schema ``detections``, image frame), cached by the dashboard."""
        return self.root / "detections.parquet"
    @property
    def synth_report(self) -> Path: return self.root / "synth_report.json"
    @property
    def failures(self) -> Path: return self.root / "failures.parquet"

    def converted(self) -> tuple[Path, ...]:
        """The top-level files a conversion writes (the YOLO sets are folders of their own)."""
        return (self.annotations, self.annotations_table, self.invalid, self.report)

    def image(self, name: str) -> Path:
        """Path of image ``name`` (a plain file name) inside ``images/``."""
        return safe_join(self.images, name)


@dataclass(frozen=True)
class DashboardDir:
    """Output folder of ``signscale dashboard``: a static site (no server, relative links).

    Layout::

        index.html                 summary page (links to every section)
        <section>.html             annotations, detectors, mistakes, sizing, runs
        img/<name>.png             plots
        thumbs/<name>.jpg          thumbnails
        summary.json               the summary numbers (also the Prefect artifact)
        cache/detections-<key>.parquet   the detector's run over a dataset (key: the dataset's
                                   images and the detector files, :func:`signscale.report.detections.cache_key`)
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def index(self) -> Path: return self.root / "index.html"
    @property
    def img(self) -> Path: return self.root / "img"
    @property
    def thumbs(self) -> Path: return self.root / "thumbs"
    @property
    def summary(self) -> Path: return self.root / "summary.json"

    def detections_cache(self, key: str) -> Path:
        return self.root / "cache" / f"detections-{key}.parquet"

    def page(self, section: str) -> Path:
        return self.root / f"{section}.html"


@dataclass(frozen=True)
class ModelsDir:
    """A models folder: the registry, one sub-folder per trained model, the promoted ONNX files.

    Layout::

        registry.parquet          schema ``registry`` (one row per trained model)
        scene.onnx, board.onnx    copies of the promoted model of each stage (what ``build`` loads)
        <model_id>/               model.onnx, weights.pt (weights-only state), best.pt, results.csv, ...
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def registry(self) -> Path: return self.root / "registry.parquet"
    @property
    def lock(self) -> Path: return self.root / ".registry.lock"

    def current(self, stage: str) -> Path:
        """The promoted ONNX file of ``stage`` (``scene`` | ``board``)."""
        return self.root / f"{stage}.onnx"

    def model(self, model_id: str) -> Path:
        return self.root / model_id

    def evaluation_tables(self) -> list[Path]:
        """``evaluation.parquet`` files (schema ``evaluation``) written by ``signscale evaluate`` into
        the folder itself or a model's sub-folder, sorted."""
        if not self.root.is_dir():
            return []
        return sorted(self.root.glob("evaluation.parquet")) + sorted(self.root.glob("*/evaluation.parquet"))

    def partial(self, model_id: str) -> Path:
        """Where a model is trained before it is complete (renamed to :meth:`model` at the end)."""
        return self.root / f".{model_id}.partial"
