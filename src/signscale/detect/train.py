"""CPU training of the part detectors with Ultralytics, ONNX export, registry row.

Ultralytics (and torch) are imported inside the functions, after :func:`prepare_ultralytics`
has made the run offline and hermetic:

* ``YOLO_OFFLINE=1``, ``YOLO_AUTOINSTALL=false`` and ``YOLO_CONFIG_DIR`` (see
  :mod:`signscale.env`), Ultralytics settings ``sync: False``;
* a local TTF copied to ``$YOLO_CONFIG_DIR/Ultralytics/Arial.ttf`` and ``Arial.Unicode.ttf``
  (otherwise every train/val sends a HEAD request for the font);
* models built from YAML only (``yolo11n-pose.yaml`` / ``yolo11n.yaml``): no weight download;
* ``workers=0``, ``plots=False``, ``device='cpu'``, ``deterministic=True``, fixed ``seed``;
* a callback on ``on_pretrain_routine_end`` sets ``torch.set_num_threads(os.cpu_count())``
  (Ultralytics sets ``cpu_count - 1`` = 1 thread on 2 cores).

Stages (:data:`STAGE_SPECS`): ``scene`` = pose model (classes board, column, arm; 4 corner
keypoints TL, TR, BR, BL) on the whole photo; ``board`` = detect model (arrow, route_shield,
text_line, sub_panel) on the rectified board crop; ``structure`` = detect model (column, arm) on
the structure window around each board (:mod:`signscale.geometry.window`).

Output of :func:`train_stage` in a models folder (:class:`signscale.workspace.ModelsDir`)::

    <out>/<model_id>/model.onnx     ONNX (opset :data:`OPSET`, fixed imgsz, batch 1, simplified)
    <out>/<model_id>/weights.pt     weights-only state (loads with torch.load(weights_only=True))
    <out>/<model_id>/best.pt        the Ultralytics checkpoint (full pickle: trusted use only)
    <out>/<model_id>/results.csv    per-epoch losses/metrics, args.yaml: the training arguments
    <out>/registry.parquet          + one row for the model

Training happens in ``<out>/.<model_id>.partial`` and is renamed into place when complete;
the registry row is the last thing written, so a killed training leaves the registry unchanged.
A partial folder records its owner (``owner.json``: process id and host); a failed training
removes its own, and every training first removes those of killed trainings on this host
(:func:`remove_stale_partials`), so checkpoints of dead runs do not pile up.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..env import configure_offline
from ..hashing import sha256_file
from .. import schema
from ..schema import atomic_write_bytes
from ..workspace import ModelsDir
from .data import dataset_hash, read_yolo_set, yaml_at_root
from .registry import Registry, now_utc
from .torch_backend import STATE_FORMAT
from .torchvision_ops import ensure_torchvision

OPSET = 17
#: Default input sizes. Measured on 2 shared cores (yolo11n-pose, batch 16): 640 px ≈ 0.8 s and
#: 480 px ≈ 0.25 s per image per epoch, so 640 cannot train the shipped scene model within the
#: 60-minute budget; board crops at 320 px ≈ 0.14 s per image per epoch.
DEFAULT_IMGSZ = {"scene": 480, "board": 320, "structure": 384}
STAGE_SPECS = {
    "scene": {"task": "pose", "suffix": "-pose"},
    "board": {"task": "detect", "suffix": ""},
    "structure": {"task": "detect", "suffix": ""},
}
_FONT_CANDIDATES = (
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/opentype/ipafont-gothic/ipag.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
)


class TrainError(RuntimeError):
    """Training or export could not run (bad arguments, missing font, Ultralytics failure)."""


def prepare_ultralytics() -> Path:
    """Make Ultralytics offline and hermetic (call before importing it). Returns its config dir."""
    configure_offline()
    cfg = Path(os.environ["YOLO_CONFIG_DIR"])
    font_dir = cfg / "Ultralytics"
    font_dir.mkdir(parents=True, exist_ok=True)
    src = next((Path(p) for p in _FONT_CANDIDATES if Path(p).is_file()), None)
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        dst = font_dir / name
        if not dst.exists():
            if src is None:
                raise TrainError("no local TTF font found to stand in for Arial.ttf (install fonts-dejavu-core); "
                                 "Ultralytics would otherwise try to download it")
            atomic_write_bytes(dst, src.read_bytes())  # a killed copy must not leave half a font behind
    ensure_torchvision()  # before Ultralytics' validator or predictor imports it
    from ultralytics.utils import SETTINGS

    if SETTINGS.get("sync", True):
        SETTINGS.update({"sync": False})
    return cfg


def _set_threads_callback(n: int):
    def cb(trainer: Any) -> None:  # noqa: ARG001 — Ultralytics passes the trainer
        import torch

        torch.set_num_threads(n)
    return cb


@dataclass
class TrainResult:
    """What :func:`train_stage` produced (paths absolute)."""

    model_id: str
    stage: str
    model_dir: Path
    onnx: Path
    weights: Path
    row: dict[str, Any]
    train_seconds: float
    metrics: dict[str, Any] = field(default_factory=dict)


def new_model_id(stage: str) -> str:
    return f"{stage}-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{uuid.uuid4().hex[:6]}"


def save_state(yolo_model: Any, path: Path, imgsz: int) -> Path:
    """Write the weights-only state of a trained Ultralytics model (see :func:`load_state`)."""
    import torch

    net = yolo_model.model if hasattr(yolo_model, "model") and not hasattr(yolo_model, "yaml") else yolo_model
    head = net.model[-1]
    kpt = getattr(head, "kpt_shape", None)
    state = {
        "format": STATE_FORMAT,
        "yaml": net.yaml,
        "task": "pose" if kpt else "detect",
        "names": [net.names[k] for k in sorted(net.names)],
        "kpt_shape": list(kpt) if kpt else None,
        "imgsz": [int(imgsz), int(imgsz)],
        "stride": int(max(net.stride)),
        "state_dict": {k: v.detach().float().cpu().clone() for k, v in net.state_dict().items()},
    }
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def train_stage(data_yaml: str | Path, stage: str, out: str | Path, epochs: int = 60, imgsz: int | None = None,
                batch: int = 16, model: str = "yolo11n", seed: int = 0, registry: str | Path | None = None,
                parent_model: str | None = None, threads: int | None = None, notes: str | None = None,
                extra_args: dict[str, Any] | None = None) -> TrainResult:
    """Train one stage from its model YAML, export ONNX, register the model.

    Args:
        data_yaml: YOLO data.yaml of the stage (pose set for ``scene``).
        stage: ``scene`` | ``board`` | ``structure``.
        out: models folder to write into (see module docstring).
        epochs, imgsz, batch, seed: training parameters (``imgsz`` default
            :data:`DEFAULT_IMGSZ`).
        model: model family + scale, e.g. ``yolo11n`` (→ ``yolo11n-pose.yaml`` for scene).
        registry: registry Parquet or models folder (default: ``out``).
        threads: torch threads (default ``os.cpu_count()``).
        extra_args: more ``YOLO.train`` keyword arguments (augmentation etc.).

    Returns:
        :class:`TrainResult`; the registry row is not promoted.

    Raises:
        TrainError: for a stage/data mismatch or when Ultralytics fails.
    """
    if stage not in STAGE_SPECS:
        raise TrainError(f"unknown stage {stage!r}; expected one of {', '.join(STAGE_SPECS)}")
    data_yaml = Path(data_yaml).resolve()
    ys = read_yolo_set(data_yaml)
    if ys.stage != stage:
        raise TrainError(f"{data_yaml}: is a {ys.stage}-stage set, cannot train the {stage} stage on it")
    if stage == "scene" and ys.kpt_shape != (4, 3):
        raise TrainError(f"{data_yaml}: scene stage needs kpt_shape [4, 3], got {list(ys.kpt_shape or [])}")
    if epochs < 1 or batch < 1:
        raise TrainError(f"epochs and batch must be ≥ 1 (got epochs={epochs}, batch={batch})")
    imgsz = int(imgsz or DEFAULT_IMGSZ[stage])
    if imgsz % 32:
        raise TrainError(f"imgsz must be a multiple of 32, got {imgsz}")
    models = ModelsDir(Path(out))
    reg = Registry(registry if registry else models.root)
    threads = int(threads or os.cpu_count() or 1)
    dhash = dataset_hash(data_yaml)

    prepare_ultralytics()
    model_id = new_model_id(stage)
    remove_stale_partials(models)
    work = models.partial(model_id)
    work.mkdir(parents=True, exist_ok=True)
    schema.atomic_write_json(work / OWNER_FILE, {"pid": os.getpid(), "host": socket.gethostname(),
                                                "model_id": model_id, "started_at": now_utc()})
    try:
        return _train_into(work, models, reg, model_id, data_yaml, stage, model=model, epochs=epochs,
                           imgsz=imgsz, batch=batch, seed=seed, threads=threads, dhash=dhash,
                           parent_model=parent_model, notes=notes, extra_args=extra_args)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


#: The owner record of a partial training folder (see the module docstring).
OWNER_FILE = "owner.json"


def remove_stale_partials(models: ModelsDir) -> list[Path]:
    """Remove the partial folders (``.<model_id>.partial``) of trainings on this host whose process
    is gone (killed); returns them. A live training's folder, another host's and one without an
    owner record stay."""
    removed = []
    host = socket.gethostname()
    for p in sorted(models.root.glob(".*.partial")) if models.root.is_dir() else []:
        try:
            owner = json.loads((p / OWNER_FILE).read_text())
            pid, owner_host = int(owner["pid"]), str(owner["host"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if owner_host == host and not schema.process_alive(pid):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def _train_into(work: Path, models: ModelsDir, reg: Registry, model_id: str, data_yaml: Path, stage: str, *,
                model: str, epochs: int, imgsz: int, batch: int, seed: int, threads: int, dhash: str,
                parent_model: str | None, notes: str | None, extra_args: dict[str, Any] | None) -> TrainResult:
    """Train, export and register into the partial folder ``work`` (see :func:`train_stage`)."""
    import torch
    import ultralytics
    from ultralytics import YOLO

    cfg = f"{model}{STAGE_SPECS[stage]['suffix']}.yaml"
    # the set's data.yaml with path: where it is read from (a copied dataset names its original)
    data = yaml_at_root(read_yolo_set(data_yaml), work, "train_data.yaml")
    args = dict(data=str(data), epochs=int(epochs), imgsz=imgsz, batch=int(batch), seed=int(seed),
                deterministic=True, workers=0, device="cpu", plots=False, amp=False, pretrained=False,
                project=str(work), name="run", exist_ok=True, verbose=False, val=True)
    if stage == "board":
        args.update(fliplr=0.0)  # arrows point left/right: a mirrored arrow is another sign
    args.update(extra_args or {})
    t0 = time.perf_counter()
    try:
        yolo = YOLO(cfg, task=STAGE_SPECS[stage]["task"])
        yolo.add_callback("on_pretrain_routine_end", _set_threads_callback(threads))
        yolo.train(**args)
    except Exception as exc:
        raise TrainError(f"training {stage} stage on {data_yaml} failed: {type(exc).__name__}: {exc}") from exc
    train_s = time.perf_counter() - t0
    run = Path(yolo.trainer.save_dir)
    best = run / "weights" / "best.pt"
    if not best.is_file():
        best = run / "weights" / "last.pt"
    trainer_metrics = {k: float(v) for k, v in (getattr(yolo.trainer, "metrics", None) or {}).items()
                       if isinstance(v, (int, float))}
    try:
        trained = YOLO(str(best))  # our own fresh checkpoint: trusted
        onnx_tmp = Path(trained.export(format="onnx", imgsz=imgsz, opset=OPSET, simplify=True, dynamic=False,
                                       batch=1, device="cpu", verbose=False))
    except Exception as exc:
        raise TrainError(f"ONNX export of {best} failed: {type(exc).__name__}: {exc}") from exc
    shutil.move(str(onnx_tmp), work / "model.onnx")
    shutil.copyfile(best, work / "best.pt")
    save_state(trained.model, work / "weights.pt", imgsz)
    for name in ("results.csv", "args.yaml"):
        if (run / name).is_file():
            shutil.copyfile(run / name, work / name)
    shutil.rmtree(run, ignore_errors=True)
    (work / OWNER_FILE).unlink()
    final = models.model(model_id)
    os.replace(work, final)

    files = {f"{model_id}/{p.name}": sha256_file(p) for p in sorted(final.iterdir()) if p.is_file()}
    rel = os.path.relpath(final / "model.onnx", reg.root)
    params = {"stage": stage, "model": cfg, "epochs": int(epochs), "imgsz": imgsz, "batch": int(batch),
              "seed": int(seed), "opset": OPSET, "threads": threads, "data": str(data_yaml),
              "train_seconds": round(train_s, 2), "ultralytics": ultralytics.__version__,
              "torch": torch.__version__, "extra_args": extra_args or {}}
    row = reg.add({
        "model_id": model_id, "stage": stage, "path": Path(rel).as_posix(), "dataset_hash": dhash,
        "params": params, "metrics": {"trainer": trainer_metrics}, "files": files, "created_at": now_utc(),
        "parent_model": parent_model, "promoted": False, "notes": notes, "imgsz": imgsz,
    })
    return TrainResult(model_id, stage, final, final / "model.onnx", final / "weights.pt", row, train_s,
                       {"trainer": trainer_metrics})


def metrics_json(row: dict[str, Any]) -> dict[str, Any]:
    return json.loads(row.get("metrics") or "{}")
