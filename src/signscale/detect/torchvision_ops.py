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
use none of it.
"""

from __future__ import annotations

import sys
from typing import Any

_MISSING_OP = "operator torchvision::nms does not exist"
_LIBRARY: Any = None  # the torch.library.Library that owns the stand-in operators (kept alive)
_mode: str | None = None


_BLOCK = 1024


def _over(a: Any, b: Any, iou_threshold: float) -> Any:
    """``IoU(a_i, b_j) > iou_threshold`` for every pair (torchvision's formula and dtype)."""
    import torch

    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    w = (torch.minimum(a[:, None, 2], b[None, :, 2]) - torch.maximum(a[:, None, 0], b[None, :, 0])).clamp(min=0)
    h = (torch.minimum(a[:, None, 3], b[None, :, 3]) - torch.maximum(a[:, None, 1], b[None, :, 1])).clamp(min=0)
    inter = w * h
    return inter / (area_a[:, None] + area_b[None, :] - inter) > iou_threshold  # NaN never suppresses


def nms_reference(boxes: Any, scores: Any, iou_threshold: float) -> Any:
    """Greedy NMS over ``boxes`` (N×4 xyxy) in plain PyTorch; indices kept, by descending score.

    Boxes are taken in blocks of 1,024 by score: a block is first thinned by every box kept
    in earlier blocks (one matrix per pair of blocks), then decided greedily on its own
    IoU matrix, so memory stays O(block²) and the Python loop runs once per box.
    """
    import numpy as np
    import torch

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
    """Import torchvision; returns ``"native"``, ``"stand-in"`` (see the module doc) or ``"absent"``."""
    global _mode
    if _mode is not None:
        return _mode
    import importlib.util

    if importlib.util.find_spec("torchvision") is None:
        _mode = "absent"
        return _mode
    try:
        import torchvision  # noqa: F401
        _mode = "native"
    except RuntimeError as e:
        if _MISSING_OP not in str(e):
            raise
        _forget_torchvision()
        _define_stand_in_ops()
        import torchvision  # noqa: F811
        import torchvision.ops.boxes

        torchvision.ops.boxes.nms = torchvision.ops.nms = _nms  # batched_nms calls boxes.nms too
        _mode = "stand-in"
    return _mode
