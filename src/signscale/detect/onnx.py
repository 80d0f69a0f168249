"""Part-detector inference through onnxruntime: no torch, no ultralytics.

This is the module the bulk build uses. It reproduces Ultralytics' own ONNX predictor
(letterbox → network → decode → class-aware NMS → boxes/keypoints back to image pixels) with
numpy and OpenCV only, so a worker process needs neither PyTorch nor Ultralytics.

Model files are ONNX exports written by :mod:`signscale.detect.train` (or by
``YOLO(...).export(format="onnx")``). Their metadata (written by Ultralytics) gives the class
names (``names``: ``"{0: 'board', ...}"``), the input size (``imgsz``: ``"[640, 640]"``), the task
(``detect`` | ``pose``) and, for pose models, ``kpt_shape`` (``"[4, 3]"``).

Network outputs handled:

* detect head: ``[1, 4 + nc, N]`` — rows ``cx, cy, w, h`` (letterboxed input pixels), then one
  score per class;
* pose head: ``[1, 4 + nc + nk * 3, N]`` — as above, then ``x, y, visibility`` per keypoint
  (input pixels, visibility already a probability);
* end-to-end heads (``end2end`` metadata true): ``[1, M, 6 (+ nk * 3)]`` rows
  ``x1, y1, x2, y2, score, class (, keypoints)`` with NMS done inside the network.

Staged use (:func:`detect_sign_parts`): the scene model finds boards (with their four corner
keypoints TL, TR, BR, BL), columns and arms on the photo; when a structure model is given, the
columns and arms come instead from it, run on the structure window around each board
(:mod:`signscale.geometry.window`: a square in board units, so a support is ≈ 6 px wide there
against ≈ 3 px in the scene model's input); each board quad is rectified to a fronto-parallel
crop and the board model finds arrows, route shields, text lines and sub-panels on it; their
boxes are returned in the board frame (normalised u, v ∈ [0, 1]²).
"""

from __future__ import annotations

import ast
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import cv2
import numpy as np

from ..geometry.quad import QuadError, is_simple_quad, order_corners, quad_area
from ..size.model import Observation, SignObservation
from ..geometry.window import structure_window
from ..vocab import BOARD_PARTS, SCENE_PARTS, STRUCTURE_PARTS

#: Offset added per class before NMS so that boxes of different classes never suppress each
#: other (Ultralytics uses the same constant).
_MAX_WH = 7680.0
_MAX_NMS = 30000
PAD_VALUE = 114
#: :func:`structure_supports`: a support box more than this fraction of whose area (or of the
#: other's, the smaller) lies in a higher-scored box of its class is the same support seen twice
#: (chosen on the validation scenes, seed 6001: README, "Part detectors")
SUPPORT_COVER = 0.3


class ModelError(ValueError):
    """An ONNX file is missing, unreadable, or lacks the metadata a signscale detector needs."""


@dataclass
class Detection:
    """One detected part.

    Attributes:
        part: class name (``board``, ``column``, ``arrow``, ...).
        class_id: index of ``part`` in the model's class list.
        confidence: class score in [0, 1].
        box: ``(4,)`` float array ``x1, y1, x2, y2`` in pixels of the image given to
            :meth:`Detector.predict`.
        keypoints: ``(nk, 2)`` float array of keypoint pixels (pose models: the board's
            corners TL, TR, BR, BL), or ``None`` for detect models.
        kpt_conf: ``(nk,)`` keypoint visibility probabilities, or ``None``.
    """

    part: str
    class_id: int
    confidence: float
    box: np.ndarray
    keypoints: np.ndarray | None = None
    kpt_conf: np.ndarray | None = None

    def box_quad(self) -> np.ndarray:
        """The box as 4 corners TL, TR, BR, BL."""
        x1, y1, x2, y2 = (float(v) for v in self.box)
        return np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=float)


@dataclass(frozen=True)
class Letterbox:
    """How an image was resized and padded into the network input (Ultralytics' LetterBox)."""

    gain_x: float
    gain_y: float
    pad_x: int
    pad_y: int
    orig_shape: tuple[int, int]  # (h, w)


def letterbox(image: np.ndarray, size: tuple[int, int], pad_value: int = PAD_VALUE) -> tuple[np.ndarray, Letterbox]:
    """Resize ``image`` keeping its aspect ratio and pad it to ``size`` = (h, w), centred.

    Same arithmetic as Ultralytics' ``LetterBox(auto=False, center=True)``: each resized side is
    ``round(side * r)`` (at least 1), padding is split with ``round(d / 2 ∓ 0.1)``.

    Returns:
        The padded ``(h, w, 3)`` uint8 image and the :class:`Letterbox` mapping.
    """
    h0, w0 = image.shape[:2]
    th, tw = size
    r = min(th / h0, tw / w0)
    new_w, new_h = max(round(w0 * r), 1), max(round(h0 * r), 1)
    dw, dh = (tw - new_w) / 2, (th - new_h) / 2
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    if (w0, h0) != (new_w, new_h):
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    out = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(pad_value,) * 3)
    return out, Letterbox(new_w / w0, new_h / h0, left, top, (h0, w0))


def _unletterbox(xy: np.ndarray, lb: Letterbox, clip: bool) -> np.ndarray:
    """Map ``(..., 2)`` input-pixel coordinates back to original-image pixels (in place safe)."""
    out = np.array(xy, dtype=np.float64, copy=True)
    out[..., 0] = (out[..., 0] - lb.pad_x) / lb.gain_x
    out[..., 1] = (out[..., 1] - lb.pad_y) / lb.gain_y
    if clip:
        h, w = lb.orig_shape
        out[..., 0] = out[..., 0].clip(0, w)
        out[..., 1] = out[..., 1].clip(0, h)
    return out


def _overlaps(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairwise intersection areas ``(n, m)`` of ``(n, 4)`` and ``(m, 4)`` xyxy boxes, and the
    areas of each (``(n,)``, ``(m,)``)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=1)
    return inter, area_a, area_b


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of ``(n, 4)`` and ``(m, 4)`` xyxy boxes → ``(n, m)``."""
    inter, area_a, area_b = _overlaps(a, b)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def box_cover(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection over the smaller box's area of ``(n, 4)`` and ``(m, 4)`` xyxy boxes
    → ``(n, m)`` (1 when one box lies inside the other; 0 for empty boxes)."""
    inter, area_a, area_b = _overlaps(a, b)
    small = np.minimum(area_a[:, None], area_b[None, :])
    return np.where(small > 0, inter / np.maximum(small, 1e-12), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float, cover: float | None = None) -> np.ndarray:
    """Greedy NMS (torchvision semantics: drop boxes with IoU > ``iou`` to a kept, higher one).

    ``cover``: also drop a box when more than this fraction of the smaller of it and a kept,
    higher one lies in both (:func:`box_cover`) and the two are about as thick (their shorter
    sides within a factor 2) — for thin objects, where a shifted duplicate has a low IoU although
    most of it lies on the same object; a wide box does not swallow the thin ones inside it.

    Returns:
        Indices of kept boxes, by decreasing score.
    """
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    boxes = np.asarray(boxes, dtype=np.float64)
    if cover is not None:  # each box's shorter side, for "about as thick"
        thin = np.minimum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    while order.size:
        i = int(order[0])
        keep.append(i)
        if order.size == 1:
            break
        rest = order[1:]
        drop = box_iou(boxes[i:i + 1], boxes[rest])[0] > iou
        if cover is not None:
            alike = 2.0 * np.minimum(thin[i], thin[rest]) >= np.maximum(thin[i], thin[rest])
            drop |= (box_cover(boxes[i:i + 1], boxes[rest])[0] > cover) & alike
        order = rest[~drop]
    return np.asarray(keep, dtype=np.int64)


def decode(
    output: np.ndarray,
    nc: int,
    nk: int = 0,
    conf: float = 0.25,
    iou: float = 0.7,
    max_det: int = 300,
    end2end: bool = False,
) -> np.ndarray:
    """Decode one image's raw network output into NMS-filtered rows.

    Args:
        output: ``(4 + nc + nk*3, N)`` for YOLO heads (batch dim removed), or ``(M, 6 + nk*3)``
            for end-to-end heads.
        nc: number of classes; nk: number of keypoints (0 for detect models).

    Returns:
        ``(n, 6 + nk*3)`` float array: ``x1, y1, x2, y2, score, class`` then ``x, y, vis`` per
        keypoint, all in network-input pixels, by decreasing score.
    """
    width = 6 + nk * 3
    if end2end:
        rows = np.asarray(output, dtype=np.float64).reshape(-1, width)
        return rows[rows[:, 4] > conf][:max_det]
    out = np.asarray(output, dtype=np.float32)
    if out.ndim != 2 or out.shape[0] != 4 + nc + nk * 3:
        raise ModelError(f"unexpected network output shape {out.shape}; expected ({4 + nc + nk * 3}, N)")
    cls = out[4:4 + nc]
    best = cls.max(axis=0)
    cand = np.nonzero(best > conf)[0]
    if cand.size == 0:
        return np.zeros((0, width))
    x = out[:, cand].T.astype(np.float64)
    scores = best[cand].astype(np.float64)
    classes = cls[:, cand].argmax(axis=0).astype(np.float64)
    cx, cy, w, h = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    kpts = x[:, 4 + nc:]
    if len(scores) > _MAX_NMS:
        top = np.argsort(-scores, kind="stable")[:_MAX_NMS]
        boxes, scores, classes, kpts = boxes[top], scores[top], classes[top], kpts[top]
    keep = nms(boxes + classes[:, None] * _MAX_WH, scores, iou)[:max_det]
    return np.concatenate([boxes[keep], scores[keep, None], classes[keep, None], kpts[keep]], axis=1)


def _meta_value(meta: dict[str, str], key: str, path: Path) -> Any:
    if key not in meta:
        raise ModelError(f"{path}: ONNX metadata has no {key!r} (not an Ultralytics/signscale export?)")
    try:
        return ast.literal_eval(meta[key])
    except (ValueError, SyntaxError):
        return meta[key]


class Detector:
    """An onnxruntime session plus the model's class names, input size and keypoint shape.

    Build with :meth:`load`. :meth:`predict` is thread-compatible (one session per process is
    the intended use; ``intra_op_threads=1`` lets many worker processes share the cores).
    """

    def __init__(self, session: Any, names: Sequence[str], imgsz: tuple[int, int], task: str,
                 kpt_shape: tuple[int, int] | None, end2end: bool = False, path: Path | None = None,
                 metadata: dict[str, str] | None = None):
        self.session = session
        self.names = tuple(names)
        self.imgsz = (int(imgsz[0]), int(imgsz[1]))
        self.task = task
        self.kpt_shape = tuple(kpt_shape) if kpt_shape else None
        self.end2end = bool(end2end)
        self.path = path
        self.metadata = dict(metadata or {})
        self.input_name = session.get_inputs()[0].name if session is not None else None

    @property
    def nc(self) -> int:
        return len(self.names)

    @property
    def nk(self) -> int:
        return int(self.kpt_shape[0]) if self.kpt_shape else 0

    @classmethod
    def load(cls, path: str | os.PathLike, intra_op_threads: int = 1) -> "Detector":
        """Open an ONNX detector.

        Args:
            path: ``.onnx`` file exported by Ultralytics (metadata ``names``, ``imgsz``, ``task``
                and, for pose models, ``kpt_shape``).
            intra_op_threads: onnxruntime intra-op threads (1 suits one process per core).

        Raises:
            ModelError: when the file is missing, not ONNX, or lacks the metadata.
        """
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ModelError(f"model file not found: {path}")
        so = ort.SessionOptions()
        so.intra_op_num_threads = max(int(intra_op_threads), 1)
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3
        so.enable_profiling = False
        so.optimized_model_filepath = ""  # never write an optimised copy to disk
        try:
            session = ort.InferenceSession(path.read_bytes(), sess_options=so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"{path}: not a loadable ONNX model: {exc}") from None
        meta = dict(session.get_modelmeta().custom_metadata_map)
        names = _meta_value(meta, "names", path)
        if isinstance(names, dict):
            names = [names[k] for k in sorted(names)]
        imgsz = _meta_value(meta, "imgsz", path)
        if isinstance(imgsz, int):
            imgsz = (imgsz, imgsz)
        task = str(_meta_value(meta, "task", path))
        kpt_shape = _meta_value(meta, "kpt_shape", path) if task == "pose" else None
        end2end = bool(_meta_value(meta, "end2end", path)) if "end2end" in meta else False
        return cls(session, names, tuple(imgsz), task, kpt_shape, end2end, path, meta)

    def preprocess(self, image_bgr: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        """BGR uint8 ``(h, w, 3)`` → ``(1, 3, H, W)`` float32 RGB in [0, 1] and the mapping."""
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
            shape = getattr(image_bgr, "shape", None)
            raise ValueError(f"expected a BGR image of shape (h, w, 3), got {shape}")
        if image_bgr.dtype != np.uint8:
            raise ValueError(f"expected a uint8 image, got {image_bgr.dtype}")
        padded, lb = letterbox(image_bgr, self.imgsz)
        x = padded[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        return np.ascontiguousarray(x), lb

    def raw(self, x: np.ndarray) -> np.ndarray:
        """Run the network on a preprocessed batch; returns the first output."""
        return self.session.run(None, {self.input_name: x})[0]

    def predict(self, image_bgr: np.ndarray, conf: float = 0.25, iou: float = 0.7, max_det: int = 300,
                clip: bool = True) -> list[Detection]:
        """Detect parts on one BGR image.

        Args:
            image_bgr: ``(h, w, 3)`` uint8 BGR image (as ``cv2.imread`` returns).
            conf: minimum class score; iou: NMS IoU threshold (per class).
            clip: clip boxes and keypoints to the image (as Ultralytics does).

        Returns:
            Detections by decreasing confidence, boxes/keypoints in ``image_bgr`` pixels.
        """
        x, lb = self.preprocess(image_bgr)
        out = self.raw(x)[0]
        rows = decode(out, self.nc, self.nk, conf, iou, max_det, self.end2end)
        return self._to_detections(rows, lb, clip)

    def _to_detections(self, rows: np.ndarray, lb: Letterbox, clip: bool) -> list[Detection]:
        dets = []
        for r in rows:
            box = _unletterbox(r[:4].reshape(2, 2), lb, clip).reshape(4)
            kp = kc = None
            if self.nk:
                k = r[6:6 + self.nk * 3].reshape(self.nk, 3)
                kp = _unletterbox(k[:, :2], lb, clip)
                kc = k[:, 2].astype(float)
            cid = int(r[5])
            name = self.names[cid] if 0 <= cid < len(self.names) else str(cid)
            dets.append(Detection(name, cid, float(r[4]), box, kp, kc))
        return dets


# ---------------------------------------------------------------- two-stage inference


def board_quad(det: Detection) -> tuple[np.ndarray, str]:
    """The board's 4 corners TL, TR, BR, BL (image px) and where they came from.

    Uses the pose keypoints when they form a simple quad of non-zero area, else the box.

    Returns:
        ``(quad, source)`` with source ``keypoints`` or ``box``.
    """
    if det.keypoints is not None and len(det.keypoints) == 4:
        try:
            q = order_corners(det.keypoints)
            if is_simple_quad(q) and abs(quad_area(q)) > 1.0:
                return q, "keypoints"
        except QuadError:
            pass
    return det.box_quad(), "box"


def _refined_board_quad(image: np.ndarray, quad: np.ndarray, source: str, det: Detection):
    """Refine the board corners, from the box corners first, from the keypoints only when
    the refinement from the box is rejected, and from the board's colour region
    (:func:`signscale.detect.corners.region_quad`) only when both are.

    The shipped pose head places keypoints several pixels off while its box is tight; a start
    far from the board (such as the box of a board under strong perspective) is rejected by the
    refinement's own checks (no corner may move more than 1.5 × the search band), and then the
    keypoints are tried. Measured on held-out synthetic scenes (2,324 board corners of 686
    boards: 60 scenes seed 7000, 400 scenes seed 7100, the training set's 60 test scenes):
    median / p90 corner error 1.56 / 17.0 px with 1.2 refinements per board, against
    1.70 / 18.1 px with 2 when both starts were refined and the smaller mean edge residual
    won (the two residuals are alike, and the smaller did not pick the better start). Under
    strong perspective the keypoints too can lie tens of px off a sheared board's corners; the
    colour region's quad is then the third start (docs/benchmarks/sizing.md,
    **Corners from the colour region**). When no start refines, the predicted quad stays.

    Returns:
        ``(quad, source, refine_result, start)``: source ``refined`` (from any start) or the
        unrefined ``source``; ``start`` the start that refined (``box`` / ``keypoints`` /
        ``region``, ``None`` when none did); when nothing refines, the result of the
        predicted quad's start.
    """
    from .corners import refine_board_quad, region_quad

    starts = [("box", det.box_quad()), ("keypoints", quad)] if source == "keypoints" else [(source, quad)]
    for name, q in starts:
        res = refine_board_quad(image, q)
        if res.status == "refined":
            return res.quad, "refined", res, name
    region = region_quad(image, det.box)
    if region is not None:
        again = refine_board_quad(image, region)
        if again.status == "refined":
            return again.quad, "refined", again, "region"
    return quad, source, res, None


def board_aspect(quad: np.ndarray) -> float:
    """Width / height of the board estimated from its image quad (mean opposite edge lengths)."""
    q = np.asarray(quad, dtype=float)
    top, bottom = np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[3])
    left, right = np.linalg.norm(q[3] - q[0]), np.linalg.norm(q[2] - q[1])
    h = max((left + right) / 2, 1e-6)
    return float(max((top + bottom) / 2, 1e-6) / h)


def rectify_board(image: np.ndarray, quad: np.ndarray, long_side: int) -> np.ndarray:
    """Warp the board quad (TL, TR, BR, BL image px) to a fronto-parallel crop.

    The crop's aspect is :func:`board_aspect`; its longer side is ``long_side`` px. Corner TL
    maps to pixel position (0, 0) and BR to (W, H), so a crop pixel (x, y) is board coordinate
    (u, v) = (x / W, y / H).
    """
    aspect = board_aspect(quad)
    if aspect >= 1:
        w, h = long_side, max(int(round(long_side / aspect)), 8)
    else:
        w, h = max(int(round(long_side * aspect)), 8), long_side
    dst = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float32)
    m = cv2.getPerspectiveTransform(np.asarray(quad, dtype=np.float32), dst)
    return cv2.warpPerspective(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _box_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean gap between two xyxy boxes (0 when they overlap)."""
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return float(np.hypot(dx, dy))


@dataclass
class TwoStageConfig:
    """Thresholds of :func:`detect_sign_parts`.

    Attributes:
        scene_conf / board_conf / structure_conf: minimum scores of the stages; iou: NMS IoU. The scene
            default 0.25 was chosen on the shipped model (trained with trap scenes) on a held-out
            synthetic set (600 scenes, seed 3000, traps on; 65 test boards): recall 0.862 at
            0.25 (0.800 at 0.5) — the recall of the previous model at its threshold 0.5 — with
            0.55 false boards per real street photo (60 photos, none with a guide board)
            against the previous model's 0.92.
        max_gap: a column or arm joins the nearest board only when the gap between their boxes
            is at most ``max_gap`` × the board box's longer side.
        crop_long_side: longer side of the rectified crop in px (default: the board model's
            input size).
        refine_corners: move each board's predicted corners onto the board edges in the
            photo (:func:`signscale.detect.corners.refine_board_quad`); when it is applied the
            board's ``quad_source`` is ``refined`` and its attributes carry
            ``corner_shift_px`` (per corner) and ``edge_rms_px`` (per edge); when it is
            rejected the predicted quad stays and ``refine_reason`` says why.
        arm_top: with ``refine_corners``, a board whose quad's top edge lies on an arm above
            it (one of the sign's arm boxes) gets its top edge moved down onto the board
            (:func:`signscale.detect.corners.top_below_arm`); its attributes then carry
            ``top_below_arm`` (the shift and its evidence) and ``quad_before_arm`` (the quad
            before the move). It runs before the board stage, which reads the moved quad.
    """

    scene_conf: float = 0.25
    board_conf: float = 0.25
    structure_conf: float = 0.25
    iou: float = 0.7
    max_gap: float = 3.0
    crop_long_side: int | None = None
    sign_id_prefix: str = "sign"
    refine_corners: bool = True
    arm_top: bool = True


def structure_supports(image: np.ndarray, board_boxes: Sequence[np.ndarray], structure_det: Detector,
                       conf: float = 0.25, iou: float = 0.7, merge_iou: float = 0.5,
                       merge_cover: float | None = SUPPORT_COVER) -> list[Detection]:
    """Columns and arms found by the structure model in the window around each board box.

    Each window's detections (NMS at ``iou``) are mapped back to photo pixels; the same support
    seen twice — in overlapping windows (boards of one sign, neighbouring signs), or as two
    boxes offset across a thin support, whose IoU is low — is merged by class-aware NMS in the
    photo at ``merge_iou`` and ``merge_cover`` (:func:`nms`; :data:`SUPPORT_COVER`): two
    distinct supports of one class are side by side or one above the other, and thin, so they
    do not overlap.
    """
    size = int(max(structure_det.imgsz))
    found: list[Detection] = []
    for box in board_boxes:
        crop, win = structure_window(image, box, size)
        for d in structure_det.predict(crop, conf=conf, iou=iou):
            if d.part in STRUCTURE_PARTS:
                found.append(Detection(d.part, d.class_id, d.confidence, win.boxes_to_photo(d.box)[0]))
    if len(found) < 2:
        return found
    boxes = np.stack([d.box for d in found])
    offs = np.array([STRUCTURE_PARTS.index(d.part) for d in found], dtype=float)[:, None] * _MAX_WH
    keep = nms(boxes + offs, np.array([d.confidence for d in found]), merge_iou, merge_cover)
    return [found[i] for i in sorted(int(k) for k in keep)]


def detect_sign_parts(image: np.ndarray, scene_det: Detector, board_det: Detector | None,
                      config: TwoStageConfig | None = None, structure_det: Detector | None = None
                      ) -> list[SignObservation]:
    """Run the stages on one photo and group the parts by sign.

    Args:
        image: BGR uint8 photo.
        scene_det: pose detector with classes ``board, column, arm`` and 4 corner keypoints.
        board_det: detect model with classes ``arrow, route_shield, text_line, sub_panel`` run on
            each rectified board crop; ``None`` skips the board stage.
        structure_det: detect model with classes ``column, arm`` run on each board's structure
            window (:func:`structure_supports`); its supports replace the scene model's. ``None``
            keeps the scene model's columns and arms.

    Returns:
        One :class:`SignObservation` per detected board, left to right, ids
        ``<prefix>-0``, ``<prefix>-1``...: ``board`` is an image-frame observation whose quad is
        the board corners; ``parts`` holds the columns/arms assigned to it (image frame, box
        corners) and the board-stage parts (``frame='board'``, quad = box corners in
        normalised u, v of the board). Attributes carry ``box`` (image px xyxy),
        ``quad_source`` (``keypoints`` | ``box`` | ``refined``), ``kpt_conf`` and ``crop_size``
        (W, H); with ``config.refine_corners`` also ``refine_status``, ``refine_reason``,
        ``corner_shift_px``, ``edge_rms_px`` and, when refined, ``refine_start`` (``box`` |
        ``keypoints`` | ``region``) and ``quad_predicted`` (that start's quad).
    """
    cfg = config or TwoStageConfig()
    h, w = image.shape[:2]
    dets = scene_det.predict(image, conf=cfg.scene_conf, iou=cfg.iou)
    boards = sorted([d for d in dets if d.part == SCENE_PARTS[0]], key=lambda d: (float(d.box[0]), float(d.box[1])))
    if structure_det is not None:
        others = structure_supports(image, [b.box for b in boards], structure_det, cfg.structure_conf, cfg.iou)
    else:
        others = [d for d in dets if d.part in SCENE_PARTS[1:]]
    signs: list[SignObservation] = []
    for i, b in enumerate(boards):
        quad, source = board_quad(b)
        attrs: dict[str, Any] = {"box": [float(v) for v in b.box], "quad_source": source}
        if cfg.refine_corners:
            quad, source, ref, start = _refined_board_quad(image, quad, source, b)
            attrs.update(ref.attributes())
            attrs["quad_source"] = source
            if start is not None:
                attrs["refine_start"] = start
            if ref.status == "refined":
                attrs["quad_predicted"] = [[float(x), float(y)] for x, y in ref.input_quad]
        if b.kpt_conf is not None:
            attrs["kpt_conf"] = [float(v) for v in b.kpt_conf]
        sid = f"{cfg.sign_id_prefix}-{i}"
        board_obs = Observation("board", quad, "image", b.confidence, "detected", f"{sid}-board", attrs)
        signs.append(SignObservation(sid, board_obs, [], int(w), int(h)))
    if not signs:
        return signs
    counters = [dict() for _ in signs]
    for d in others:
        gaps = [_box_gap(d.box, b.box) for b in boards]
        j = int(np.argmin(gaps))
        bw = max(float(boards[j].box[2] - boards[j].box[0]), float(boards[j].box[3] - boards[j].box[1]))
        if gaps[j] > cfg.max_gap * bw:
            continue
        n = counters[j].get(d.part, 0)
        counters[j][d.part] = n + 1
        signs[j].parts.append(Observation(d.part, d.box_quad(), "image", d.confidence, "detected",
                                          f"{signs[j].sign_id}-{d.part}-{n}", {"box": [float(v) for v in d.box]}))
    if cfg.refine_corners and cfg.arm_top:
        from .corners import top_below_arm

        for s in signs:
            arms = [p.attributes["box"] for p in s.parts if p.part == "arm"]
            got = top_below_arm(image, s.board.quad, arms) if arms else None
            if got is not None:
                s.board.attributes["quad_before_arm"] = [[float(x), float(y)] for x, y in s.board.quad]
                s.board.attributes["top_below_arm"] = {k: float(v) if k != "profiles" else int(v)
                                                       for k, v in got[1].items()}
                s.board.quad = got[0]
    if board_det is None:
        return signs
    long_side = int(cfg.crop_long_side or max(board_det.imgsz))
    for s in signs:
        crop = rectify_board(image, s.board.quad, long_side)
        ch, cw = crop.shape[:2]
        s.board.attributes["crop_size"] = [int(cw), int(ch)]
        counts: dict[str, int] = {}
        for d in board_det.predict(crop, conf=cfg.board_conf, iou=cfg.iou):
            if d.part not in BOARD_PARTS:
                continue
            uv = d.box_quad() / np.array([cw, ch], dtype=float)
            n = counts.get(d.part, 0)
            counts[d.part] = n + 1
            s.parts.append(Observation(d.part, uv, "board", d.confidence, "detected", f"{s.sign_id}-{d.part}-{n}",
                                       {"box_crop_px": [float(v) for v in d.box]}))
    return signs


class Stages(NamedTuple):
    """The detectors of a models folder (see :func:`load_detectors`)."""

    scene: Detector
    board: Detector | None
    structure: Detector | None

    def detect(self, image: np.ndarray, config: TwoStageConfig | None = None) -> list[SignObservation]:
        """:func:`detect_sign_parts` with these stages."""
        return detect_sign_parts(image, self.scene, self.board, config, self.structure)


def check_models_dir(models_dir: str | os.PathLike) -> Path:
    """``models_dir`` as a Path, if it holds the required ``scene.onnx``.

    Raises:
        ModelError: naming the folder, when it has no ``scene.onnx``.
    """
    d = Path(models_dir)
    if not (d / "scene.onnx").is_file():
        raise ModelError(f"{d}: no scene.onnx (train with `signscale train`, or pass --model DIR)")
    return d


def load_detectors(models_dir: str | os.PathLike, intra_op_threads: int = 1) -> Stages:
    """The stages of a models folder: ``<dir>/scene.onnx`` (required), ``<dir>/board.onnx``
    (``None`` when absent: the sizing then works from the board quad and design catalog only)
    and ``<dir>/structure.onnx`` (``None`` when absent: columns and arms come from the scene
    model).

    Raises:
        ModelError: when ``scene.onnx`` is missing or a file is not a detector of its stage.
    """
    d = check_models_dir(models_dir)
    scene_path, board_path, structure_path = d / "scene.onnx", d / "board.onnx", d / "structure.onnx"
    scene = Detector.load(scene_path, intra_op_threads)
    if scene.task != "pose" or scene.names[:1] != SCENE_PARTS[:1] or scene.nk != 4:
        raise ModelError(f"{scene_path}: not a scene-stage model (task {scene.task}, classes {list(scene.names)}, "
                         f"kpt_shape {scene.kpt_shape}; expected pose, {list(SCENE_PARTS)}, [4, 3])")
    board = Detector.load(board_path, intra_op_threads) if board_path.is_file() else None
    if board is not None and board.task != "detect":
        raise ModelError(f"{board_path}: not a board-stage detect model (task {board.task})")
    structure = Detector.load(structure_path, intra_op_threads) if structure_path.is_file() else None
    if structure is not None and (structure.task != "detect" or tuple(structure.names) != STRUCTURE_PARTS):
        raise ModelError(f"{structure_path}: not a structure-stage model (task {structure.task}, classes "
                         f"{list(structure.names)}; expected detect, {list(STRUCTURE_PARTS)})")
    return Stages(scene, board, structure)
