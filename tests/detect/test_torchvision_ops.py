"""The torchvision compatibility layer: its NMS has torchvision's semantics, and Ultralytics can import torchvision."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from signscale.detect.onnx import nms as nms_numpy  # noqa: E402
from signscale.detect.torchvision_ops import ensure_torchvision, nms_reference  # noqa: E402


@pytest.mark.parametrize("boxes,scores,iou,expect", [
    ([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], [0.9, 0.8, 0.7], 0.5, [0, 2]),
    ([[0, 0, 10, 10], [1, 1, 11, 11]], [0.8, 0.9], 0.5, [1]),
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 1 / 3, [0, 1]),  # IoU exactly at the threshold is kept
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 0.3, [0]),
    ([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], [0.5, 0.5, 0.5], 0.5, [0]),  # ties: first by index
    ([[0, 0, 0, 0], [0, 0, 0, 0]], [0.9, 0.8], 0.5, [0, 1]),  # zero-area boxes: IoU NaN never suppresses
], ids=["overlap", "higher-second", "at-threshold", "strict", "ties", "zero-area"])
def test_nms_reference_cases(boxes, scores, iou, expect):
    keep = nms_reference(torch.tensor(boxes, dtype=torch.float32), torch.tensor(scores), iou)
    assert keep.dtype == torch.long
    assert keep.tolist() == expect


def test_nms_reference_empty():
    keep = nms_reference(torch.zeros((0, 4)), torch.zeros((0,)), 0.5)
    assert keep.shape == (0,) and keep.dtype == torch.long


@pytest.mark.parametrize("seed", range(12))
def test_nms_reference_matches_greedy_numpy_across_blocks(seed):
    """Random sets larger than one block (1,024 boxes), with tied scores, against the plain greedy loop."""
    g = np.random.default_rng(seed)
    n = int(g.integers(1, 2600))
    xy = g.uniform(0, 300, (n, 2))
    boxes = np.concatenate([xy, xy + g.uniform(1, 60, (n, 2))], 1).astype(np.float32)
    scores = (g.uniform(0, 1, n) * 20).round().astype(np.float32) / 20
    thr = float(g.uniform(0.1, 0.9))
    ours = nms_reference(torch.from_numpy(boxes), torch.from_numpy(scores), thr).numpy()
    ref = nms_numpy(boxes, scores, thr)
    assert ours.tolist() == ref.tolist()


def test_torchvision_nms_works_after_ensure():
    mode = ensure_torchvision()
    assert mode in {"native", "stand-in"}
    import torchvision

    g = torch.Generator().manual_seed(0)
    xy = torch.rand(500, 2, generator=g) * 200
    boxes = torch.cat([xy, xy + torch.rand(500, 2, generator=g) * 40 + 1], 1)
    scores = torch.rand(500, generator=g)
    assert torch.equal(torchvision.ops.nms(boxes, scores, 0.5), nms_reference(boxes, scores, 0.5))
    assert ensure_torchvision() == mode  # decided once per process
