"""A ``detections`` table for a dataset's images, from the two-stage ONNX detector.

Used by the dashboard when a dataset folder has no ``detections.parquet`` (cached in the
dashboard's own folder, keyed by :func:`cache_key`): the current models
(``scene.onnx`` / ``board.onnx`` of a models folder) are run over the annotated images with
:func:`signscale.detect.onnx.detect_sign_parts`, and every part is written in the **image**
frame: scene parts with their box (boards also with their corner quad), board-stage parts
mapped from the board frame through the detected board quad (``quad`` = the mapped corners,
``x1..y2`` = their bounding box). ``stage`` says which model found the part.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import pyarrow as pa

from .. import schema
from ..detect.data import STAGES
from ..workspace import PathEscapeError, safe_join


def cache_key(names: Iterable[str], images_root: Path, models_dir: str | Path) -> str:
    """What decides a detector run over a dataset's images, as a digest: the images (name and
    file stamp: an edited or replaced photo changes it) and the detector files' content."""
    import hashlib

    from ..hashing import sha256_file_stamped, stat_stamp

    h = hashlib.sha256(f"root {Path(images_root).resolve()}\n".encode())
    for n in sorted(set(names)):
        try:
            stamp = stat_stamp(safe_join(images_root, n).stat())
        except (OSError, PathEscapeError):
            stamp = None  # the run records the problem
        h.update(f"{n}\0{stamp}\n".encode())
    for stage in ("scene", "board", "structure"):
        f = Path(models_dir) / f"{stage}.onnx"
        h.update(f"{stage}\0{sha256_file_stamped(f) if f.is_file() else '-'}\n".encode())
    return h.hexdigest()[:32]


def _board_to_image(uv: np.ndarray, quad: np.ndarray) -> np.ndarray:
    from ..annotate.frames import board_to_image

    return board_to_image(uv, quad)


def observation_rows(image: str, signs: Sequence[Any], model_id: str | None = None) -> list[dict[str, Any]]:
    """Rows of the ``detections`` table (image frame) from :class:`signscale.size.model.SignObservation`
    objects of one image.

    Observations need ``part``, ``quad`` ((4, 2): image px for ``frame='image'``, board u, v for
    ``frame='board'``), ``frame``, ``confidence`` and ``part_id``; boards' own quads map
    board-frame parts.
    """
    rows = []
    for s in signs:
        board_q = np.asarray(s.board.quad, dtype=float).reshape(4, 2)
        for obs, stage in [(s.board, "scene")] + [(p, "board" if p.frame == "board" else "scene") for p in s.parts]:
            q = np.asarray(obs.quad, dtype=float).reshape(4, 2)
            if obs.frame == "board":
                q = _board_to_image(q, board_q)
            if not np.all(np.isfinite(q)):
                continue
            box = obs.attributes.get("box") if obs.frame == "image" else None
            x1, y1, x2, y2 = (box if box is not None else (q[:, 0].min(), q[:, 1].min(), q[:, 0].max(), q[:, 1].max()))
            rows.append({"image": image, "det_id": obs.part_id, "stage": stage, "part": obs.part,
                         "confidence": float(obs.confidence if obs.confidence is not None else 0.0),
                         "x1": float(x1), "y1": float(y1), "x2": float(x2), "y2": float(y2),
                         "quad": [float(v) for v in q.reshape(-1)], "frame": "image", "model_id": model_id})
    return rows


def detect_images(images: Iterable[str], root: str | Path, predict: Callable[[np.ndarray], Sequence[Any]],
                  model_id: str | None = None) -> tuple[pa.Table, list[str]]:
    """Run ``predict`` (BGR image → sign observations) over ``images`` (names relative to ``root``).

    Returns:
        (``detections`` table, problems — one line per unreadable image; those are skipped).
    """
    from .thumbs import read_image

    rows, problems = [], []
    for name in images:
        try:
            img = read_image(safe_join(root, name))
        except (OSError, PathEscapeError) as exc:
            problems.append(f"image {name!r}: not detected: {exc}")
            continue
        rows += observation_rows(name, predict(img), model_id)
    return (schema.to_table(rows, "detections") if rows else schema.empty("detections")), problems


def onnx_predictor(models_dir: str | Path, threads: int = 1) -> tuple[Callable[[np.ndarray], Sequence[Any]], str]:
    """The staged predictor of a models folder and a model label (``scene.onnx[+board.onnx][+structure.onnx]``
    model ids from the registry when known, else the file names).

    Raises:
        signscale.detect.onnx.ModelError: no usable ``scene.onnx``.
    """
    from ..detect.onnx import TwoStageConfig, load_detectors
    from ..workspace import ModelsDir

    stages = load_detectors(models_dir, intra_op_threads=threads)
    md = ModelsDir(Path(models_dir))
    label = "+".join(f"{s}.onnx" for s, d in zip(stages._fields, stages) if d is not None)
    if md.registry.is_file():
        try:
            reg = schema.read_table(md.registry, "registry").to_pandas()
            ids = [reg.loc[reg["promoted"] & (reg["stage"] == st), "model_id"] for st in STAGES]
            found = [str(i.iloc[0]) for i in ids if len(i)]
            if found:
                label = "+".join(found)
        except schema.SchemaError:
            pass
    cfg = TwoStageConfig(sign_id_prefix="det")
    return (lambda img: stages.detect(img, cfg)), label
