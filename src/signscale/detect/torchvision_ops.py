"""Make ``import torchvision`` work beside a CPU build of torch.

Ultralytics imports torchvision when it validates or predicts, and calls exactly one of its
compiled operators: ``torchvision::nms``. PyPI's torchvision wheels for x86_64 are built
against the CUDA build of torch; beside a CPU build of torch (a 190 MB wheel and about
0.9 GB installed, against about 5.5 GB for the CUDA build and its libraries, which small CI
disks cannot hold) their compiled extension cannot load (``libc10_cuda.so`` is missing), and
``import torchvision`` then fails with ``operator torchvision::nms does not exist``.

:func:`ensure_torchvision` tries the real import first. Only when it fails with exactly that
error does it define the two operators torchvision's import needs (``nms`` and ``qnms``) and
give ``nms`` a CPU kernel in plain PyTorch with torchvision's semantics (greedy, by descending
score with a stable sort, a box is dropped when its IoU with a kept box is above the
threshold, areas without the +1), imports torchvision again, and points ``torchvision.ops.nms``
(which would otherwise refuse to run without the compiled extension) at that operator.
Everything else torchvision compiles (RoI ops, image decoding) stays unavailable in that mode
and says so; Ultralytics' detection and pose training, validation, prediction and ONNX export
use none of it. The stand-in's greedy loop costs about 4× torchvision's kernel on a
worst case of 30,000 boxes nearly all kept (5.8 s against 1.4 s), and about the same as it
when most boxes are suppressed.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

_MISSING_OP = "operator torchvision::nms does not exist"
_LIBRARY: Any = None  # the torch.library.Library that owns the stand-in operators (kept alive)
_mode: str | None = None
_GUARD = threading.Lock()


_BLOCK = 1024


def _over(a: Any, b: Any, iou_threshold: float) -> Any:
    """``IoU(a_i, b_j) > iou_threshold`` for every pair (torchvision's formula and dtype)."""
    import torch

    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    w = (torch.minimum(a[:, None, 2], b[None, :, 2]) - torch.maximum(a[:, None, 0], b[None, :, 0])).clamp(min=0)
    h = (torch.minimum(a[:, None, 3], b[None, :, 3]) - torch.maximum(a[:, None, 1], b[None, :, 1])).clamp(min=0)
    inter = w * h
    # the IoU in the boxes' dtype, compared with the threshold in double, as torchvision's kernel
    # does (float32 IoU 1/3 is above a threshold of 1/3); NaN never suppresses
    return (inter / (area_a[:, None] + area_b[None, :] - inter)).double() > iou_threshold


def _check_inputs(boxes: Any, scores: Any) -> None:
    """The argument checks of torchvision's kernel (which raises on each of these)."""
    import torch

    if boxes.dim() != 2 or boxes.size(1) != 4:
        raise ValueError(f"boxes should be a (N, 4) tensor, got shape {tuple(boxes.shape)}")
    if scores.dim() != 1:
        raise ValueError(f"scores should be a 1-D tensor, got shape {tuple(scores.shape)}")
    if boxes.size(0) != scores.size(0):
        raise ValueError(f"boxes and scores should have the same number of elements, got {boxes.size(0)} "
                         f"and {scores.size(0)}")
    if boxes.dtype not in (torch.float32, torch.float64) or scores.dtype != boxes.dtype:
        raise ValueError(f"boxes and scores should be float32 or float64 tensors of one dtype, got {boxes.dtype} "
                         f"and {scores.dtype}")


def nms_reference(boxes: Any, scores: Any, iou_threshold: float) -> Any:
    """Greedy NMS over ``boxes`` (N×4 xyxy) in plain PyTorch; indices kept, by descending score.

    Boxes are taken in blocks of 1,024 by score: a block is first thinned by every box kept
    in earlier blocks (one matrix per pair of blocks), then decided greedily on its own
    IoU matrix, so memory stays O(block²) and the Python loop runs once per box.
    """
    import numpy as np
    import torch

    _check_inputs(boxes, scores)
    if boxes.numel() == 0:
        return torch.empty((0,), dtype=torch.long, device=boxes.device)
    order = torch.sort(scores, dim=0, descending=True, stable=True).indices
    b = boxes[order]
    n = b.shape[0]
    kept: list[int] = []
    for s in range(0, n, _BLOCK):
        e = min(n, s + _BLOCK)
        gone = np.zeros(e - s, bool)
        for k in range(0, len(kept), _BLOCK):
            prior = b[torch.tensor(kept[k:k + _BLOCK], dtype=torch.long)]
            gone |= _over(prior, b[s:e], iou_threshold).any(0).cpu().numpy()
        over = _over(b[s:e], b[s:e], iou_threshold).cpu().numpy()
        for i in range(e - s):
            if not gone[i]:
                kept.append(s + i)
                gone[i + 1:] |= over[i, i + 1:]
    return order[torch.tensor(kept, dtype=torch.long, device=order.device)]


def _nms(boxes: Any, scores: Any, iou_threshold: float) -> Any:
    """``torchvision.ops.nms`` in stand-in mode: the stand-in operator, same arguments."""
    import torch

    return torch.ops.torchvision.nms(boxes, scores, float(iou_threshold))


def _define_stand_in_ops() -> None:
    global _LIBRARY
    import torch

    lib = torch.library.Library("torchvision", "DEF")
    lib.define("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    lib.define("qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    lib.impl("nms", nms_reference, "CPU")
    _LIBRARY = lib


def _forget_torchvision() -> None:
    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]


def ensure_torchvision() -> str:
    """Import torchvision; returns ``"native"``, ``"stand-in"`` (see the module doc) or ``"absent"``.

    Decided once per process, under a lock. If the import fails after the stand-in operators
    were defined, the error propagates and a later call tries again with those operators.
    """
    global _mode
    with _GUARD:
        if _mode is not None:
            return _mode
        import importlib
        import importlib.util

        if importlib.util.find_spec("torchvision") is None:
            _mode = "absent"
            return _mode
        if _LIBRARY is None:
            try:
                importlib.import_module("torchvision")
                _mode = "native"
                return _mode
            except RuntimeError as e:
                if _MISSING_OP not in str(e):
                    raise
            _forget_torchvision()
            _define_stand_in_ops()
        try:
            boxes = importlib.import_module("torchvision.ops.boxes")
        except BaseException:
            _forget_torchvision()  # a half-imported torchvision must not pass for a working one
            raise
        boxes.nms = importlib.import_module("torchvision.ops").nms = _nms  # batched_nms calls boxes.nms too
        _mode = "stand-in"
        return _mode
