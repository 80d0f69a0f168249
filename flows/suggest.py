"""``signscale suggest``: detector predictions written as a labelling tool's pre-annotations.

Images that cannot be read or fail detection are listed in the report (``failed``) and the
run goes on. Output: CVAT for images 1.1 XML (``<out>/annotations.xml``), Label Studio tasks
JSON (``<out>/tasks.json``) or LabelMe JSON files (one per image, in ``<out>``), written by
the annotation writers in :mod:`signscale.annotate`.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale.build.load import ImageLoadError, decode_image
from signscale.detect.data import IMAGE_SUFFIXES
from signscale.detect.onnx import TwoStageConfig, load_detectors
from signscale.detect.suggest import suggestions
from signscale.workspace import models_dir

FORMATS = {"cvat": "annotations.xml", "labelstudio": "tasks.json", "labelme": None}


def list_images(images: str | Path) -> list[Path]:
    p = Path(images)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise FileNotFoundError(f"images not found: {p}")
    return sorted(f for f in p.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES)


@task(cache_policy=NO_CACHE, retries=0)
def predict_task(paths: list[str], root: str, model: str, conf: float) -> tuple[list[tuple], list[dict]]:
    stages = load_detectors(model)
    cfg = TwoStageConfig(scene_conf=conf, board_conf=conf)
    items, failed = [], []
    for p in paths:
        rel = Path(p).relative_to(root).as_posix() if Path(root).is_dir() else Path(p).name
        try:  # the build's decoder: a truncated or corrupt photo is refused, not pre-annotated
            img = decode_image(Path(p).read_bytes(), rel).bgr
        except ImageLoadError as exc:
            failed.append({"image": rel, "error": exc.kind, "message": str(exc)})
            continue
        except OSError as exc:
            failed.append({"image": rel, "error": "unreadable", "message": f"{rel}: {exc}"})
            continue
        try:
            signs = stages.detect(img, cfg)
        except Exception as exc:  # one bad image does not stop the batch
            failed.append({"image": rel, "error": type(exc).__name__, "message": str(exc)})
            continue
        items.append((rel, img.shape[1], img.shape[0], signs))
    return items, failed


@flow(name="suggest-annotations")
def suggest_flow(images: str, to: str, out: str, model: str | None = None, conf: float = 0.25) -> dict[str, Any]:
    """Pre-annotate ``images`` (folder or file) with the detectors in ``model`` (models folder
    with ``scene.onnx`` [+ ``board.onnx``]; default: the shipped models) for tool ``to``.

    Returns:
        ``{"format", "written": [paths], "images", "signs", "parts", "failed": [{image, error, message}]}``.
    """
    if to not in FORMATS:
        raise ValueError(f"unknown format {to!r}; expected one of {sorted(FORMATS)}")
    writer = importlib.import_module(f"signscale.annotate.{to}")
    paths = list_images(images)
    items, failed = predict_task([str(p) for p in paths], str(images), str(model or models_dir()), conf)
    aset = suggestions(items)
    outp = Path(out)
    target = outp / FORMATS[to] if FORMATS[to] else outp
    outp.mkdir(parents=True, exist_ok=True)
    written = writer.save(aset, target)
    written = [str(w) for w in written] if isinstance(written, list) else [str(written)]
    report = {"format": to, "written": written, "images": len(aset), "signs": sum(
        len({p.sign_id for p in im.parts}) for im in aset), "parts": aset.n_parts(), "failed": failed}
    md = (f"# Suggestions ({to})\n\n{report['images']} images, {report['signs']} signs, {report['parts']} parts, "
          f"{len(failed)} failed\n")
    create_markdown_artifact(key="suggest-annotations", markdown=md, description="model-assisted annotation")
    return report
