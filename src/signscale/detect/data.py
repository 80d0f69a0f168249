"""YOLO dataset discovery, parsing and content hashing for the detector stages.

A *dataset* argument is either a dataset folder written by the annotation converter (or the
synthesiser) — see :class:`signscale.workspace.DatasetDir` — or the ``data.yaml`` of one YOLO
set. Per stage:

* ``scene``: ``<ds>/yolo/scene_pose/data.yaml`` (pose, ``kpt_shape: [4, 3]``, classes
  ``board, column, arm``);
* ``board``: ``<ds>/yolo/board/data.yaml`` (detect, classes ``arrow, route_shield,
  text_line, sub_panel``);
* ``structure``: ``<ds>/yolo/structure/data.yaml`` (detect, classes ``column, arm``, on the
  structure windows of :mod:`signscale.geometry.window`).

All hold ``images/{train,val,test}`` and ``labels/{train,val,test}`` (YOLO text labels:
``cls cx cy w h`` normalised, pose rows followed by ``x y v`` per keypoint).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..vocab import STRUCTURE_PARTS
from ..workspace import DatasetDir

STAGES = ("scene", "board", "structure")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def stage_of(pose: bool, names) -> str:
    """The stage of a model or YOLO set: pose → ``scene``; classes ``column, arm`` →
    ``structure``; any other detect set → ``board``."""
    if pose:
        return "scene"
    return "structure" if tuple(names) == STRUCTURE_PARTS else "board"


class DatasetError(ValueError):
    """A dataset folder or data.yaml is missing, malformed or not of the requested stage."""


def _load_yaml(path: Path) -> dict:
    import yaml  # PyYAML (a dependency of ultralytics and prefect)

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"data.yaml not found: {path}") from None
    except yaml.YAMLError as exc:
        raise DatasetError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a mapping at the top level")
    return data


@dataclass(frozen=True)
class YoloSet:
    """One parsed YOLO ``data.yaml``.

    Attributes:
        yaml: the data.yaml path; root: the folder its split paths are relative to.
        names: class names in index order; kpt_shape: ``(4, 3)`` for pose sets, else None.
    """

    yaml: Path
    root: Path
    names: tuple[str, ...]
    kpt_shape: tuple[int, int] | None
    splits: dict[str, str]

    @property
    def stage(self) -> str:
        return stage_of(bool(self.kpt_shape), self.names)

    def images_dir(self, split: str) -> Path:
        if split not in self.splits:
            raise DatasetError(f"{self.yaml}: no {split!r} split (has: {', '.join(sorted(self.splits))})")
        return self.root / self.splits[split]

    def labels_dir(self, split: str) -> Path:
        """YOLO's rule: the last ``images`` path component replaced by ``labels``."""
        parts = list(self.images_dir(split).parts)
        for i in range(len(parts) - 1, -1, -1):
            if parts[i] == "images":
                parts[i] = "labels"
                return Path(*parts)
        raise DatasetError(f"{self.yaml}: split {split!r} path has no 'images' component")

    def images(self, split: str) -> list[Path]:
        d = self.images_dir(split)
        if not d.is_dir():
            return []
        return sorted(p for p in d.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)

    def label_for(self, image: Path, split: str) -> Path:
        rel = image.relative_to(self.images_dir(split))
        return (self.labels_dir(split) / rel).with_suffix(".txt")


def read_yolo_set(path: str | Path) -> YoloSet:
    """Parse a YOLO data.yaml (``path``, ``train``/``val``/``test``, ``names``, ``kpt_shape``)."""
    path = Path(path)
    data = _load_yaml(path)
    names = data.get("names")
    if isinstance(names, dict):
        names = [names[k] for k in sorted(names)]
    if not isinstance(names, list) or not names:
        raise DatasetError(f"{path}: 'names' must be a non-empty list or index mapping")
    splits = {s: str(data[s]) for s in ("train", "val", "test") if isinstance(data.get(s), str)}
    own = path.parent
    root = Path(data.get("path") or own)
    if not root.is_absolute():
        root = (own / root).resolve()
    if root.resolve() != own.resolve() and splits and all((own / v).is_dir() for v in splits.values()):
        # the split folders lie beside the data.yaml: a copied or moved dataset (convert writes
        # the absolute folder it wrote to, for Ultralytics), read where it is, not where it was
        root = own
    elif not root.is_dir():  # a moved dataset without its splits beside it: the yaml's folder
        root = own
    kpt = data.get("kpt_shape")
    return YoloSet(path, root, tuple(str(n) for n in names), tuple(int(v) for v in kpt) if kpt else None, splits)


def yaml_at_root(ys: YoloSet, folder: Path, name: str = "data.yaml") -> Path:
    """``ys``'s data.yaml, with ``path:`` the folder it is read from (:func:`read_yolo_set`),
    written as ``folder/name``: what Ultralytics is given, which takes ``path:`` as it stands (a
    copied dataset would train on the original's files)."""
    import yaml

    data = _load_yaml(ys.yaml)
    data["path"] = str(ys.root.resolve())
    out = Path(folder) / name
    out.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")
    return out


def resolve_data_yaml(dataset: str | Path, stage: str) -> Path:
    """The data.yaml of ``stage`` for a dataset folder or a data.yaml path.

    Raises:
        DatasetError: when the folder has no such YOLO set, or a given yaml is of the other stage.
    """
    if stage not in STAGES:
        raise DatasetError(f"unknown stage {stage!r}; expected one of {STAGES}")
    p = Path(dataset)
    if p.is_file():
        ys = read_yolo_set(p)
        if ys.stage != stage:
            raise DatasetError(f"{p}: is a {ys.stage}-stage set (kpt_shape {ys.kpt_shape}), not {stage}")
        return p
    if not p.is_dir():
        raise DatasetError(f"dataset not found: {p}")
    y = stage_yaml(DatasetDir(p), stage)
    if not y.is_file():
        raise DatasetError(f"{p}: no {stage}-stage YOLO set at {y} (run `signscale convert` first)")
    return y


def stage_yaml(ds: DatasetDir, stage: str) -> Path:
    """Where a dataset folder keeps the data.yaml of ``stage``."""
    folder = {"scene": ds.yolo_scene_pose, "board": ds.yolo_board, "structure": ds.yolo_structure}[stage]
    return folder / "data.yaml"


def stages_of(dataset: str | Path, stage: str) -> list[str]:
    """Which stages to handle for ``stage`` in ``scene | board | structure | all`` and a dataset
    argument (``both``, the name from before the structure stage, means ``all``). ``all`` on a
    dataset folder is every stage it holds a YOLO set for (a folder converted before the
    structure stage existed has only scene and board)."""
    if stage in ("all", "both"):
        p = Path(dataset)
        if p.is_file():
            return [read_yolo_set(p).stage]
        ds = DatasetDir(p)
        have = [s for s in STAGES if stage_yaml(ds, s).is_file()]
        return have or list(STAGES)
    if stage not in STAGES:
        raise DatasetError(f"unknown stage {stage!r}; expected scene, board, structure or all")
    return [stage]


def dataset_hash(data_yaml: str | Path) -> str:
    """Content hash (sha256 hex) of a YOLO set: class names, keypoint shape, and every image and
    label file of every split (relative path + bytes). Independent of where the set lives."""
    ys = read_yolo_set(data_yaml)
    h = hashlib.sha256()
    h.update(json.dumps({"names": ys.names, "kpt_shape": ys.kpt_shape}).encode())
    for split in sorted(ys.splits):
        for img in ys.images(split):
            rel = img.relative_to(ys.root).as_posix()
            h.update(f"\0img:{rel}\0".encode())
            h.update(hashlib.sha256(img.read_bytes()).digest())
            lab = ys.label_for(img, split)
            if lab.is_file():
                h.update(f"\0lab:{lab.relative_to(ys.root).as_posix()}\0".encode())
                h.update(hashlib.sha256(lab.read_bytes()).digest())
    return h.hexdigest()


@dataclass
class GroundTruth:
    """Labels of one image in pixels: ``classes (n,)``, ``boxes (n, 4)`` xyxy, ``keypoints (n, k, 2)``."""

    image: Path
    width: int
    height: int
    classes: np.ndarray
    boxes: np.ndarray
    keypoints: np.ndarray | None


def read_labels(label: Path, width: int, height: int, nk: int = 0, n_classes: int | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Parse one YOLO label file into pixel arrays (see :class:`GroundTruth`).

    Raises:
        DatasetError: naming the file and line of a malformed row: a wrong value count, a
            value that is no finite number, a class that is not one of the ``n_classes`` (an
            integer from 0), a box of no positive width and height.
    """
    classes, boxes, kpts = [], [], []
    if label.is_file():
        for ln, line in enumerate(label.read_text(encoding="utf-8").splitlines(), 1):
            vals = line.split()
            if not vals:
                continue
            if len(vals) < 5 + nk * 3 or (nk and len(vals) != 5 + nk * 3):
                raise DatasetError(f"{label}:{ln}: expected {5 + nk * 3} values, got {len(vals)}")
            try:
                v = [float(x) for x in vals]
            except ValueError:
                raise DatasetError(f"{label}:{ln}: non-numeric value") from None
            if not all(math.isfinite(x) for x in v):
                raise DatasetError(f"{label}:{ln}: a value is not finite")
            if not v[0].is_integer() or v[0] < 0 or (n_classes is not None and v[0] >= n_classes):
                known = f" (the set has {n_classes}: 0-{n_classes - 1})" if n_classes is not None else ""
                raise DatasetError(f"{label}:{ln}: class {vals[0]} is not a class index{known}")
            if v[3] <= 0 or v[4] <= 0:
                raise DatasetError(f"{label}:{ln}: box width {vals[3]} and height {vals[4]} must be positive")
            cx, cy, bw, bh = v[1] * width, v[2] * height, v[3] * width, v[4] * height
            classes.append(int(v[0]))
            boxes.append([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])
            if nk:
                k = np.asarray(v[5:5 + nk * 3]).reshape(nk, 3)
                kpts.append(k[:, :2] * [width, height])
    c = np.asarray(classes, dtype=int)
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)
    k = np.asarray(kpts, dtype=float).reshape(-1, nk, 2) if nk else None
    return c, b, k
