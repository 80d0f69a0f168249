"""Many scenes: a process pool over :func:`signscale.synth.scene.render_scene`, and tables.

Outputs do not depend on the number of workers: scene ``i`` always uses
``default_rng([seed, i])`` and results come back in index order.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from multiprocessing import get_context
from typing import Any, Iterator

import pyarrow as pa

from .. import schema
from ..annotate import native
from ..annotate.model import AnnotationSet
from ..catalogs.records import DesignRecord
from .params import CAMERA_MOUNTS, SceneConfig
from .scene import SceneError, SceneResult, image_stem, render_scene


@dataclass
class SceneFailure:
    """A scene that could not be rendered (becomes a ``failures`` row)."""

    index: int
    image: str
    error: str
    message: str


_STATE: dict[str, Any] = {}


def _init(seed: int, records: list[DesignRecord], parts_rows: list[dict], config: SceneConfig) -> None:
    import cv2

    cv2.setNumThreads(1)
    _STATE.update(seed=seed, records=records, parts=parts_rows, config=config)


def _one(index: int) -> SceneResult | SceneFailure:
    seed = _STATE["seed"]
    try:
        res = render_scene(seed, index, _STATE["records"], _STATE["parts"], _STATE["config"])
    except (SceneError, ValueError) as exc:
        return SceneFailure(index, f"{image_stem(seed, index)}.jpg", type(exc).__name__, str(exc))
    return replace(res, image=None)  # only the JPEG bytes travel back


def render_many(seed: int, indices: range | list[int], records: list[DesignRecord], parts: Any,
                config: SceneConfig | None = None, workers: int = 2) -> Iterator[SceneResult | SceneFailure]:
    """Render scenes ``indices`` in order; ``workers`` > 1 uses a spawn-based process pool.

    Yields:
        :class:`SceneResult` (with ``image`` dropped, ``jpeg`` kept) or :class:`SceneFailure`
        per index, in index order.
    """
    cfg = config or SceneConfig()
    rows = parts.to_pylist() if hasattr(parts, "to_pylist") else list(parts or [])
    idx = list(indices)
    if workers <= 1 or len(idx) <= 1:
        _init(seed, records, rows, cfg)
        for i in idx:
            yield _one(i)
        return
    workers = min(workers, len(idx), os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_init,
                             initargs=(seed, records, rows, cfg)) as pool:
        chunk = max(1, min(8, len(idx) // (workers * 4) or 1))
        yield from pool.map(_one, idx, chunksize=chunk)


def results_to_tables(results: list[SceneResult], meta: dict | None = None
                      ) -> tuple[AnnotationSet, pa.Table, pa.Table, pa.Table]:
    """(annotation set, annotations table, truth table, truth_parts table) of rendered scenes."""
    aset = AnnotationSet([r.annotation for r in results], source_format="synth", meta=dict(meta or {}))
    truth = schema.to_table([row for r in results for row in r.truth], "truth") if any(r.truth for r in results) \
        else schema.empty("truth")
    parts = schema.to_table([row for r in results for row in r.truth_parts], "truth_parts") \
        if any(r.truth_parts for r in results) else schema.empty("truth_parts")
    return aset, native.to_table(aset), truth, parts


def camera_rows(truth: pa.Table | list[dict]) -> list[dict]:
    """One camera-file row per image (``signscale build --camera``): the image's intrinsics and
    what the camera is (``mount``: ``vehicle`` for the dash-camera models, ``handheld`` for
    phones; :data:`~signscale.synth.params.CAMERA_MOUNTS`), as a user would write it. The camera's
    pitch is not given (a user rarely knows it). Sorted by image."""
    rows = truth.to_pylist() if hasattr(truth, "to_pylist") else list(truth)
    out: dict[str, dict] = {}
    for r in rows:
        out.setdefault(r["image"], {"image": r["image"], "fx": r["fx"], "fy": r["fy"], "cx": r["cx"], "cy": r["cy"],
                                    "mount": CAMERA_MOUNTS.get(r["camera_model"], "unknown")})
    return [out[k] for k in sorted(out)]


def write_camera_file(truth: pa.Table | list[dict], path) -> None:
    """:func:`camera_rows` as a CSV camera file (written whole, via a temporary name)."""
    import csv
    import io
    buf = io.StringIO()
    w = csv.DictWriter(buf, ["image", "fx", "fy", "cx", "cy", "mount"], lineterminator="\n")
    w.writeheader()
    for r in camera_rows(truth):
        w.writerow({k: (repr(float(v)) if k in ("fx", "fy", "cx", "cy") else v) for k, v in r.items()})
    schema.atomic_write_text(path, buf.getvalue())


def failures_table(failures: list[SceneFailure]) -> pa.Table:
    rows = [{"image": f.image, "stage": "synth", "error": f.error, "message": f.message, "input_sha256": None}
            for f in failures]
    return schema.to_table(rows, "failures") if rows else schema.empty("failures")
