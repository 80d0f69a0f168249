"""The torchvision compatibility layer: its NMS has torchvision's semantics, and Ultralytics can import torchvision."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from signscale.detect.onnx import nms as nms_numpy  # noqa: E402
from signscale.detect.torchvision_ops import ensure_torchvision, nms_reference  # noqa: E402


@pytest.mark.parametrize("boxes,scores,iou,expect", [
    ([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], [0.9, 0.8, 0.7], 0.5, [0, 2]),
    ([[0, 0, 10, 10], [1, 1, 11, 11]], [0.8, 0.9], 0.5, [1]),
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 0.34, [0, 1]),  # IoU 1/3 below the threshold is kept
    # float32 IoU 1/3 (0.33333334) is above the double threshold 1/3: dropped, as torchvision does
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 1 / 3, [0]),
    ([[0, 0, 4, 10], [1, 0, 5, 10]], [0.9, 0.8], 0.6, [0]),
    ([[0, 0, 10, 10], [5, 0, 15, 10]], [0.9, 0.8], 0.3, [0]),
    ([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], [0.5, 0.5, 0.5], 0.5, [0]),  # ties: first by index
    ([[0, 0, 0, 0], [0, 0, 0, 0]], [0.9, 0.8], 0.5, [0, 1]),  # zero-area boxes: IoU NaN never suppresses
], ids=["overlap", "higher-second", "below-threshold", "float32-tie", "float32-tie-0.6", "strict", "ties",
        "zero-area"])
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


@pytest.mark.parametrize("boxes,scores,match", [
    (np.zeros((3, 5), np.float32), np.zeros(3, np.float32), "boxes should be a"),
    (np.zeros(0, np.float32), np.zeros(0, np.float32), "boxes should be a"),
    (np.zeros((3, 4), np.float32), np.zeros((3, 1), np.float32), "scores should be a 1-D"),
    (np.zeros((3, 4), np.float32), np.zeros(2, np.float32), "same number"),
    (np.zeros((3, 4), np.float16), np.zeros(3, np.float16), "float32 or float64"),
    (np.zeros((3, 4), np.float64), np.zeros(3, np.float32), "one dtype"),
], ids=["5-columns", "1-d-boxes", "2-d-scores", "count-mismatch", "float16", "mixed-dtypes"])
def test_nms_reference_rejects_what_torchvision_rejects(boxes, scores, match):
    with pytest.raises(ValueError, match=match):
        nms_reference(torch.from_numpy(boxes), torch.from_numpy(scores), 0.5)


def test_nms_reference_equals_native_torchvision_on_ties():
    """Integer-pixel boxes at round thresholds, where float32 IoUs land on the threshold (native only)."""
    if ensure_torchvision() != "native":
        pytest.skip("torchvision's compiled ops are not loadable here (the stand-in is in use)")
    import torchvision

    g = np.random.default_rng(7)
    for _ in range(300):
        n = int(g.integers(1, 40))
        xy = g.integers(0, 20, (n, 2))
        boxes = np.concatenate([xy, xy + g.integers(1, 12, (n, 2))], 1)
        for dtype in (torch.float32, torch.float64):
            b = torch.tensor(boxes, dtype=dtype)
            s = torch.tensor(g.integers(0, 5, n) / 4, dtype=dtype)
            for thr in (0.1, 0.2, 0.3, 1 / 3, 0.5, 0.6, 0.7):
                assert torch.equal(torchvision.ops.nms(b, s, thr), nms_reference(b, s, thr)), (boxes, thr)


_STAND_IN = """
import torch

def built_for_cuda_torch(path):
    raise OSError("simulated: libc10_cuda.so: cannot open shared object file")

torch.ops.load_library = built_for_cuda_torch  # torchvision's compiled ops cannot load, as beside CPU torch
from signscale.detect.torchvision_ops import ensure_torchvision
assert ensure_torchvision() == "stand-in"
import torchvision

b = torch.tensor([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30.]])
s = torch.tensor([0.9, 0.8, 0.7])
assert torchvision.ops.nms(b, s, 0.5).tolist() == [0, 2]
assert torchvision.ops.batched_nms(b, s, torch.tensor([0, 1, 0]), 0.5).tolist() == [0, 1, 2]
assert torchvision.ops.boxes.batched_nms(b.repeat(2000, 1), s.repeat(2000), torch.zeros(6000, dtype=torch.long),
                                         0.5).tolist() == [0, 2]  # the > 4,000-box path of batched_nms
assert ensure_torchvision() == "stand-in"
print("stand-in ok")
"""


def test_stand_in_when_torchvision_ops_cannot_load():
    """The stand-in path in any environment: torchvision's extension made unloadable in a fresh process."""
    r = subprocess.run([sys.executable, "-c", _STAND_IN], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "stand-in ok" in r.stdout
