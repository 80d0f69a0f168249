"""The camera's pitch from the photo: the vanishing point of the road's direction (the horizon)
and that of the verticals (:func:`vertical_pitch`), combined in :func:`estimate_horizon`.

A level road's edges, lane markings, kerbs and the facades along it are parallel horizontal
lines: in the photo they meet in one vanishing point, which lies on the horizon. With the
camera's intrinsics and its roll taken as 0, the horizon's height in the photo gives the
camera's pitch: ``pitch = atan((y_vp − cy) / fy)``, positive when the optical axis points
above the horizon (the horizon then lies below the image centre).

The vanishing point is found as the point most line segments point at (pure numpy + OpenCV):

1. line segments of the photo at a working width of :data:`WORK_WIDTH` px (OpenCV's LSD),
   keeping the oblique ones (between :data:`MIN_SLOPE_DEG` and :data:`MAX_SLOPE_DEG` from the
   horizontal: verticals and horizontals carry no depth direction) at least
   :data:`MIN_LENGTH_FRACTION` of the working width long;
2. candidates from pairs of segments, each scored by the length of the segments whose direction
   points at it within :data:`ANGLE_TOL_DEG` (a deterministic sample of pairs of long segments);
3. the best candidate refined by weighted least squares on its inliers (the point nearest to
   their lines, length-weighted), its 1-σ from the lines' residual scatter.

It is accepted only when the inliers are many (:data:`MIN_INLIERS`), come from both sides of the
vanishing point (lines converging from the left and from the right, as a road's two edges and
the facades on both sides do: a point that lines from one side only point at is more often
where one object's edges happen to meet, so it is not taken, at the cost of some true ones; a
single line on one side is enough when the inliers fan out widely, :data:`LOPSIDED_MIN_SIDE`), fan out in at least :data:`MIN_DIRECTIONS` directions
(the sides of one object, e.g. a warning triangle meeting at its apex, are two), hold a good part
of the oblique segments' length, and the point lies within half a photo width of the photo and a
plausible pitch range; otherwise there is no horizon estimate (``None``) and the sizing keeps the camera's
pitch prior. Close-ups of signs against a wall (most of the real street photos in
``../shared/real-street``) show no road and give none.

4. The verticals (:func:`vertical_pitch`): building edges, poles and columns are plumb, and meet
   in the image of the world's up direction, whose ray gives the pitch whatever the roll. It
   needs no road, so it holds where the road's point is refused (a phone pitched up at a sign,
   a street seen from one side), and on the validation scenes it is found on 193 of the 200
   photos (the road's on 160). :func:`estimate_horizon` combines the two by inverse variance
   when both are found and agree (:data:`VERTICAL_MAX_Z`), else keeps the road's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from .camera import Camera

WORK_WIDTH = 320
MIN_LENGTH_FRACTION = 0.03
MIN_SLOPE_DEG = 8.0
MAX_SLOPE_DEG = 80.0
ANGLE_TOL_DEG = 1.5
MIN_INLIERS = 6
MIN_SUPPORT = 0.25
MIN_DIRECTIONS = 4
#: Inlier segments each side of the vanishing point needs (midpoints left and right of it), or
#: :data:`LOPSIDED_MIN_SIDE` on one side when the inliers fan out in at least
#: :data:`LOPSIDED_MIN_DIRECTIONS` directions (a road and facades seen from near one edge of
#: the street, whose far side shows a single line: on the validation scenes 6 more handheld and
#: 7 more vehicle photos get a horizon, with the same errors, ``bench/bench_horizon.py``).
MIN_SIDE = 2
LOPSIDED_MIN_SIDE = 1
LOPSIDED_MIN_DIRECTIONS = 5
MIN_DIRECTION_GAP_DEG = 4.0
MAX_PITCH_DEG = 35.0
N_CANDIDATES = 60
#: 1-σ (degrees) of what the vanishing point's fit does not show: a road not quite level, lines
#: not quite parallel to it (fitted on the validation scenes, ``bench/bench_horizon.py``)
MODEL_SIGMA_DEG = 0.5


@dataclass(frozen=True)
class Horizon:
    """A horizon estimate: the camera's pitch (degrees above the horizon, roll taken as 0) with
    its 1-σ, the vanishing point in photo pixels and how it was found (``detail``)."""

    pitch_deg: float
    sigma_deg: float
    vp_px: tuple[float, float]
    n_inliers: int
    support: float
    detail: dict[str, Any] = field(default_factory=dict)


def _grey_u8(image) -> np.ndarray | None:
    """The photo as a grey uint8 image, or None when it is not an image of at least 16 × 16 px."""
    a = np.asarray(image) if image is not None else None
    if a is None or a.ndim not in (2, 3) or a.size == 0 or min(a.shape[:2]) < 16:
        return None
    if a.ndim == 3:
        if a.shape[2] == 1:
            a = a[:, :, 0]
        elif a.shape[2] in (3, 4) and a.dtype == np.uint8:
            return cv2.cvtColor(np.ascontiguousarray(a[:, :, :3]), cv2.COLOR_BGR2GRAY)
        elif a.shape[2] in (3, 4):
            a = a[:, :, :3].astype(np.float64) @ np.array([0.114, 0.587, 0.299])  # BGR → luma
        else:
            return None
    if a.dtype != np.uint8:
        a = np.nan_to_num(a.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        lo, hi = float(a.min()), float(a.max())
        a = np.zeros(a.shape, np.uint8) if hi <= lo else np.round((a - lo) * (255.0 / (hi - lo))).astype(np.uint8)
    return np.ascontiguousarray(a)


def _segments(gray: np.ndarray) -> np.ndarray:
    """``(n, 4)`` line segments x1, y1, x2, y2 (LSD) of a grey image."""
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    lines = lsd.detect(gray)[0]
    return np.zeros((0, 4)) if lines is None else lines.reshape(-1, 4).astype(np.float64)


def _lines(seg: np.ndarray) -> np.ndarray:
    """Homogeneous lines through the segments, normalised so that l·(x, y, 1) is the distance."""
    p = np.c_[seg[:, :2], np.ones(len(seg))]
    q = np.c_[seg[:, 2:], np.ones(len(seg))]
    ln = np.cross(p, q)
    return ln / np.linalg.norm(ln[:, :2], axis=1, keepdims=True)


def _pointing(seg: np.ndarray, vp: np.ndarray) -> np.ndarray:
    """Angle (radians) between each segment and the direction from its midpoint to ``vp``:
    ``(n,)`` for one point ``(2,)``, ``(k, n)`` for ``k`` points ``(k, 2)``."""
    d = seg[:, 2:] - seg[:, :2]
    t = np.asarray(vp)[..., None, :] - 0.5 * (seg[:, :2] + seg[:, 2:])
    cross = np.abs(d[:, 0] * t[..., 1] - d[:, 1] * t[..., 0])
    dot = np.abs(np.sum(d * t, axis=-1))
    return np.arctan2(cross, dot)


def estimate_horizon(image: np.ndarray, camera: Camera) -> Horizon | None:
    """The camera's pitch from the photo (module doc): the road's vanishing point and the
    verticals' (:func:`road_horizon`, :func:`vertical_pitch`, one line detection for both),
    combined by inverse variance when both are found and agree within
    :data:`VERTICAL_MAX_Z` combined σ (else the road's is kept, as before the verticals); the
    verticals' alone where the road shows none. ``detail["source"]``: ``road``, ``verticals``
    or ``road+verticals``. None when neither is found.

    Args:
        image: the photo, H×W×3 BGR (or grey H×W, or H×W×1), uint8 or another numeric type
            (stretched to 0–255 for the line detector).
        camera: its intrinsics (``fy``, ``cy`` in the photo's pixels).
    """
    seg = _photo_segments(image)
    if seg is None:
        return None
    w = int(np.asarray(image).shape[1])
    road, vert = road_horizon(seg, w, camera), vertical_pitch(seg, camera)
    if road is None and vert is None:
        return None
    if vert is None:
        return replace(road, detail={**road.detail, "source": "road"})
    if road is None:
        return vert
    comb = math.hypot(road.sigma_deg, vert.sigma_deg)
    both = {**road.detail, "source": "road+verticals", "road_pitch_deg": round(road.pitch_deg, 3),
            "road_sigma_deg": round(road.sigma_deg, 3), "verticals": vert.detail}
    if abs(road.pitch_deg - vert.pitch_deg) > VERTICAL_MAX_Z * comb:
        both["source"] = "road"
        both["verticals_rejected"] = f"{abs(road.pitch_deg - vert.pitch_deg) / comb:.1f} σ from the road's"
        return replace(road, detail=both)
    w0, w1 = road.sigma_deg ** -2, vert.sigma_deg ** -2
    return replace(road, pitch_deg=(w0 * road.pitch_deg + w1 * vert.pitch_deg) / (w0 + w1),
                   sigma_deg=(w0 + w1) ** -0.5, detail=both)


def _photo_segments(image: np.ndarray) -> np.ndarray | None:
    """The photo's line segments (LSD at :data:`WORK_WIDTH`, in photo pixels), or None when it
    is no image or the line detector cannot take it."""
    gray = _grey_u8(image)
    if gray is None:
        return None
    h, w = gray.shape
    s = min(1.0, WORK_WIDTH / float(w))
    try:
        if s < 1.0:
            gray = cv2.resize(gray, (max(1, int(round(w * s))), max(1, int(round(h * s)))),
                              interpolation=cv2.INTER_AREA)
        return (_segments(gray) + 0.5) / s - 0.5  # pixel centres of the working image in the photo
    except cv2.error:  # a photo the line detector cannot take: no horizon, the prior stays
        return None


def road_horizon(seg: np.ndarray, w: int, camera: Camera) -> Horizon | None:
    """The pitch from the road's vanishing point (module doc, steps 1–3) of the photo's segments
    ``seg`` (:func:`_photo_segments`; ``w`` the photo's width), or None."""
    if len(seg) < MIN_INLIERS:
        return None
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    slope = np.degrees(np.arctan2(np.abs(d[:, 1]), np.abs(d[:, 0])))
    keep = (length >= MIN_LENGTH_FRACTION * w) & (slope >= MIN_SLOPE_DEG) & (slope <= MAX_SLOPE_DEG)
    seg, length = seg[keep], length[keep]
    if len(seg) < MIN_INLIERS:
        return None
    lines = _lines(seg)
    tol = math.radians(ANGLE_TOL_DEG)
    y_lo = camera.cy + camera.fy * math.tan(math.radians(-MAX_PITCH_DEG))
    y_hi = camera.cy + camera.fy * math.tan(math.radians(MAX_PITCH_DEG))

    def plausible(v: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(v)) and -0.5 * w <= v[0] <= 1.5 * w and y_lo <= v[1] <= y_hi)

    # candidates: intersections of pairs among the longest segments (deterministic), each
    # scored by the length of the segments pointing at it
    top = np.argsort(-length, kind="stable")[:int(math.ceil(math.sqrt(2 * N_CANDIDATES))) + 1]
    ia, ib = np.triu_indices(len(top), k=1)
    x = np.cross(lines[top[ia]], lines[top[ib]])
    ok = np.abs(x[:, 2]) > 1e-12
    cand = x[ok, :2] / x[ok, 2:3]
    cand = cand[[plausible(c) for c in cand]]
    if not len(cand):
        return None
    scores = ((_pointing(seg, cand) < tol) * length[None, :]).sum(axis=1)
    best = cand[int(np.argmax(scores))]
    inl = _pointing(seg, best) < tol
    v = best
    for _ in range(3):  # weighted least squares on the inliers, then their set again
        li, wi = lines[inl], length[inl]
        a_m = li[:, :2] * wi[:, None]
        sol, *_ = np.linalg.lstsq(a_m, -li[:, 2] * wi, rcond=None)
        if not plausible(sol):
            break
        v = sol
        inl = _pointing(seg, v) < tol
    li, wi = lines[inl], length[inl]
    n_in = int(inl.sum())
    support = float(wi.sum() / length.sum())
    # both sides: segments whose midpoints lie left and right of the vanishing point
    mid_x = 0.5 * (seg[inl, 0] + seg[inl, 2])
    sides = (int(np.sum(mid_x < v[0])), int(np.sum(mid_x > v[0])))
    # distinct directions: a road scene's lines fan out from the point (road edges, lane
    # markings, kerbs, facades); the edges of one object (a warning triangle's sides meet at its
    # apex) are two or so
    ang = np.sort(np.degrees(np.arctan2(seg[inl, 1] + seg[inl, 3] - 2 * v[1], seg[inl, 0] + seg[inl, 2] - 2 * v[0])))
    n_dir = 1 + int(np.sum(np.diff(ang) > MIN_DIRECTION_GAP_DEG)) if len(ang) else 0
    detail = {"segments": int(len(seg)), "inliers": n_in, "support": round(support, 3), "sides": list(sides),
              "directions": n_dir, "vp_px": [round(float(v[0]), 1), round(float(v[1]), 1)]}
    two_sided = min(sides) >= MIN_SIDE or (min(sides) >= LOPSIDED_MIN_SIDE and n_dir >= LOPSIDED_MIN_DIRECTIONS)
    if (n_in < MIN_INLIERS or support < MIN_SUPPORT or not two_sided or n_dir < MIN_DIRECTIONS
            or not plausible(v)):
        return None
    # the point's y uncertainty: residual distances of the inlier lines, length-weighted
    r = li[:, :2] @ v + li[:, 2]
    jtj = (li[:, :2] * wi[:, None]).T @ li[:, :2]
    dof = max(n_in - 2, 1)
    s2 = float(np.sum(wi * r ** 2) / np.sum(wi)) * n_in / dof
    try:
        cov = s2 * np.linalg.inv(jtj / np.mean(wi))
    except np.linalg.LinAlgError:
        return None
    sig_y = math.sqrt(max(float(cov[1, 1]), 0.0))
    pitch = math.degrees(math.atan2(v[1] - camera.cy, camera.fy))
    dpitch = math.degrees(sig_y * camera.fy / (camera.fy ** 2 + (v[1] - camera.cy) ** 2))
    detail["fit_sigma_deg"] = round(dpitch, 3)
    return Horizon(pitch, math.hypot(dpitch, MODEL_SIGMA_DEG), (float(v[0]), float(v[1])), n_in, support, detail)


# ---------------------------------------------------------------- the pitch from the verticals

#: :func:`vertical_pitch`: segments within this angle of the photo's vertical, at least
#: :data:`VERTICAL_MIN_LENGTH_FRACTION` of the photo's height long, are plumb-line candidates
#: (building edges, poles, columns, window jambs); the vanishing point is refitted on those
#: within :data:`VERTICAL_INLIER_DEG` of pointing at it, of which there must be
#: :data:`VERTICAL_MIN_INLIERS` holding :data:`VERTICAL_MIN_SUPPORT` of the candidates' length.
VERTICAL_MAX_TILT_DEG = 12.0
VERTICAL_MIN_LENGTH_FRACTION = 0.04
VERTICAL_INLIER_DEG = 1.0
VERTICAL_MIN_INLIERS = 8
VERTICAL_MIN_SUPPORT = 0.5
#: 1-σ (degrees) of the verticals' pitch: lines not quite plumb, the fit. Chosen by the sizing
#: on the validation scenes (detected parts: widths / heights within 8 % 176 / 185 of 197 at
#: 0.3°, 177 / 185 at 0.6° and 1.0°); their errors (``bench/bench_horizon.py``) have a median of
#: 0.07° and a 90th percentile of 0.3°, with a few lines not plumb up to 3.6° off.
VERTICAL_MODEL_SIGMA_DEG = 0.6
#: The road's and the verticals' pitch further apart than this many combined σ: the verticals
#: are not taken (something slanted, or the road's point false; the road's is kept as before).
VERTICAL_MAX_Z = 3.0


def vertical_pitch(seg: np.ndarray, camera: Camera) -> Horizon | None:
    """The camera's pitch from the vanishing point of the photo's vertical lines, or None.

    Plumb lines (building edges, poles, columns) meet in one point, the image of the world's up
    direction: with the camera's intrinsics its ray ``r = K⁻¹ (x, y, 1)`` (or the direction, for
    a point at infinity, as with a level camera) is the up vector in the camera frame, whose
    component along the optical axis is the sine of the pitch, whatever the roll (the roll is
    its sideways component, ``detail["roll_deg"]``, positive when the world's up leans to the
    photo's left, as ``bench/bench_sizing.true_pitch_roll`` counts it; on the validation scenes
    within 0.06° of the truth (median), 0.2° (p90); recorded: the sizing takes the roll as 0, the
    measured one was tried there and not kept, docs/sizing.md). Fitted as the homogeneous point
    nearest to the candidates' lines (length-weighted, SVD, so a point at infinity is no special case), then
    refitted on the inliers, three times. The returned :class:`Horizon` has ``vp_px`` at the
    horizon's row on the principal column (no roll share: the pitch does not assume a level
    roll, :func:`signscale.size.config.with_horizon`) and ``detail["source"] = "verticals"``.
    """
    if len(seg) < VERTICAL_MIN_INLIERS:
        return None
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    tilt = np.degrees(np.arctan2(np.abs(d[:, 0]), np.abs(d[:, 1])))
    keep = (tilt <= VERTICAL_MAX_TILT_DEG) & (length >= VERTICAL_MIN_LENGTH_FRACTION * camera.height)
    seg, d, length = seg[keep], d[keep], length[keep]
    if len(seg) < VERTICAL_MIN_INLIERS:
        return None
    lines = _lines(seg)
    unit = d / length[:, None]
    tol = math.radians(VERTICAL_INLIER_DEG)
    wts = length.copy()
    for _ in range(4):
        _, _, vt = np.linalg.svd(lines * wts[:, None], full_matrices=False)
        x = vt[-1]
        if abs(x[2]) > 1e-9 * np.linalg.norm(x[:2]):
            err = _pointing(seg, x[:2] / x[2])
        else:  # a point at infinity (x, y, 0): the lines' common direction is (x, y)
            err = np.arccos(np.clip(np.abs(unit @ (x[:2] / np.linalg.norm(x[:2]))), 0.0, 1.0))
        inl = err < tol
        if inl.sum() < VERTICAL_MIN_INLIERS:
            return None
        wts = length * inl
    support = float(length[inl].sum() / length.sum())
    r = np.linalg.solve(camera.K, x)
    r = r / np.linalg.norm(r)
    if r[1] > 0:  # up: towards the top of the photo (y down)
        r = -r
    pitch = math.degrees(math.asin(float(np.clip(r[2], -1.0, 1.0))))
    roll = math.degrees(math.atan2(float(-r[0]), float(-r[1])))  # + : up leans to the photo's left
    detail = {"source": "verticals", "segments": int(len(seg)), "inliers": int(inl.sum()),
              "support": round(support, 3), "roll_deg": round(roll, 3)}
    if support < VERTICAL_MIN_SUPPORT or abs(pitch) > MAX_PITCH_DEG:
        return None
    row = camera.cy + camera.fy * math.tan(math.radians(pitch))
    return Horizon(pitch, VERTICAL_MODEL_SIGMA_DEG, (float(camera.cx), float(row)), int(inl.sum()), support, detail)
