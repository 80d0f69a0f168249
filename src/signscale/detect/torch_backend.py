"""The PyTorch backend of a trained detector, with exactly the ONNX path's pre/post-processing.

Used by evaluation and the benchmark to compare PyTorch and ONNX on the same input. Loading:

* ``weights.pt`` written by :func:`signscale.detect.train.save_state` loads with
  ``torch.load(weights_only=True)`` (tensors, strings, numbers, lists and dicts only: no code
  runs), then the network is rebuilt from its model YAML and the weights are copied in;
* an Ultralytics checkpoint (``best.pt``, a full pickle that can run code when loaded) is only
  opened with ``trusted=True``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .onnx import Detector, ModelError

STATE_FORMAT = "signscale-yolo-state-v1"


def load_state(path: str | os.PathLike) -> dict[str, Any]:
    """Read a weights-only state file (``format``, ``yaml``, ``task``, ``names``, ``kpt_shape``,
    ``imgsz``, ``stride``, ``state_dict``).

    Raises:
        ModelError: when the file is missing, is a full pickle, or is of another format.
    """
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, AttributeError) as exc:
        raise ModelError(f"{path}: not a weights-only state file (a full checkpoint? pass trusted=True "
                         f"only for files you made): {str(exc).splitlines()[0]}") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise ModelError(f"{path}: not a signscale weights file (format {getattr(state, 'get', dict)('format')!r})")
    return state


class TorchDetector(Detector):
    """A PyTorch network behind :class:`signscale.detect.onnx.Detector`'s ``predict`` API."""

    def __init__(self, net: Any, names, imgsz, task, kpt_shape, threads: int | None = None,
                 path: Path | None = None):
        super().__init__(None, names, imgsz, task, kpt_shape, False, path, {})
        self.net = net
        self.threads = threads

    @classmethod
    def load(cls, path: str | os.PathLike, intra_op_threads: int | None = None,
             trusted: bool = False) -> "TorchDetector":
        """Open ``weights.pt`` (weights-only) or, with ``trusted=True``, an Ultralytics ``.pt``."""
        path = Path(path)
        try:
            state = load_state(path)
        except ModelError:
            if not trusted:
                raise
            return cls._load_ultralytics(path, intra_op_threads)
        from .torchvision_ops import ensure_torchvision

        ensure_torchvision()  # a model YAML may name a torchvision layer
        from ultralytics.nn.tasks import DetectionModel, PoseModel

        names = list(state["names"])
        if state["task"] == "pose":
            net = PoseModel(cfg=dict(state["yaml"]), ch=3, nc=len(names), data_kpt_shape=tuple(state["kpt_shape"]),
                            verbose=False)
        else:
            net = DetectionModel(cfg=dict(state["yaml"]), ch=3, nc=len(names), verbose=False)
        missing, unexpected = net.load_state_dict(state["state_dict"], strict=False)
        if missing or unexpected:
            raise ModelError(f"{path}: weights do not fit the model YAML (missing {len(missing)}, "
                             f"unexpected {len(unexpected)} tensors)")
        net.names = dict(enumerate(names))
        net = net.float().eval().fuse(verbose=False)
        return cls(net, names, tuple(state["imgsz"]), state["task"], state["kpt_shape"], intra_op_threads, path)

    @classmethod
    def _load_ultralytics(cls, path: Path, threads: int | None) -> "TorchDetector":
        from .train import prepare_ultralytics

        prepare_ultralytics()
        from ultralytics import YOLO

        y = YOLO(str(path))
        net = y.model.float().eval().fuse(verbose=False)
        names = [net.names[k] for k in sorted(net.names)]
        kpt = getattr(net.model[-1], "kpt_shape", None)
        imgsz = y.ckpt.get("train_args", {}).get("imgsz", 640) if getattr(y, "ckpt", None) else 640
        return cls(net, names, (imgsz, imgsz), "pose" if kpt else "detect", kpt, threads, path)

    def raw(self, x: np.ndarray) -> np.ndarray:
        import torch

        if self.threads:
            torch.set_num_threads(int(self.threads))
        with torch.inference_mode():
            out = self.net(torch.from_numpy(x))
        if isinstance(out, (tuple, list)):
            out = out[0]
        if isinstance(out, dict):
            raise ModelError(f"{self.path}: unsupported head output (dict with keys {sorted(out)})")
        return out.numpy()
