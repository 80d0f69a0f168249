"""Board pose by PnP (IPPE) and pinhole back-projection onto the board plane.

Board object frame (OpenCV convention, the same as the synthetic truth's rvec/tvec): origin at
the board centre, x right along the top edge, y down along the left edge, z = x × y pointing
away from the viewer through the board; the 4 corners TL, TR, BR, BL are
(−W/2, −H/2, 0), (W/2, −H/2, 0), (W/2, H/2, 0), (−W/2, H/2, 0) metres. ``rvec``/``tvec`` map
board coordinates into the camera frame (x right, y down, z forward): X_cam = R X_board + t.

IPPE returns two poses for a planar target; they are near-equivalent when the projection is
close to affine (small or distant boards). :func:`board_pose` keeps both, picks the lower
reprojection error and flags ``ambiguous`` when the error ratio is below
:data:`AMBIGUITY_RATIO` — the distance is nearly the same for both, the tilt is not, so the
tilt-dependent quantities (camera pitch from the board's vertical) are not used then.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import Camera

#: Second-best / best reprojection RMS below this ratio → the pose is flagged ambiguous.
AMBIGUITY_RATIO = 4.0


class PoseError(ValueError):
    """PnP could not produce a pose (degenerate input)."""


@dataclass
class BoardPose:
    """Pose of the board rectangle in the camera frame.

    Attributes:
        rvec, tvec: board → camera (Rodrigues rotation, translation of the board centre in m).
        distance_m: |tvec|, camera centre to board centre.
        reproj_rms_px: reprojection RMS of the chosen solution.
        alt_reproj_rms_px: reprojection RMS of IPPE's other solution (inf if only one).
        ambiguous: True when the two IPPE solutions are not clearly separated.
        alt_rvec, alt_tvec: the other solution (None if only one).
    """

    rvec: np.ndarray
    tvec: np.ndarray
    distance_m: float
    reproj_rms_px: float
    alt_reproj_rms_px: float
    ambiguous: bool
    alt_rvec: np.ndarray | None = None
    alt_tvec: np.ndarray | None = None

    @property
    def R(self) -> np.ndarray:
        import cv2
        return cv2.Rodrigues(self.rvec.reshape(3, 1))[0]


def board_object_points(width_m: float, height_m: float) -> np.ndarray:
    """The 4 board corners TL, TR, BR, BL in the board object frame (see module doc)."""
    w, h = width_m / 2.0, height_m / 2.0
    return np.array([[-w, -h, 0.0], [w, -h, 0.0], [w, h, 0.0], [-w, h, 0.0]])


def board_pose(quad_px, width_m: float, height_m: float, camera: Camera) -> BoardPose:
    """Pose of a W×H board from its 4 image corners with known intrinsics (IPPE).

    Args:
        quad_px: (4, 2) corners TL, TR, BR, BL in px (our pixel convention: origin at the
            top-left corner of the top-left pixel, as the camera model's cx, cy).
        width_m, height_m: board size.
        camera: intrinsics.

    Raises:
        PoseError: non-positive size or PnP failure.
    """
    import cv2

    if not (width_m > 0 and height_m > 0 and math.isfinite(width_m) and math.isfinite(height_m)):
        raise PoseError(f"board size must be positive, got {width_m} x {height_m}")
    obj = board_object_points(width_m, height_m)
    img = np.asarray(quad_px, dtype=float).reshape(4, 2)
    ok, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, camera.K, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok or len(rvecs) == 0:
        raise PoseError("solvePnP (IPPE) found no pose")
    sols = []
    for r, t in zip(rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, r, t, camera.K, None)
        rms = float(np.sqrt(((proj.reshape(4, 2) - img) ** 2).sum(axis=1).mean()))
        t = np.asarray(t, dtype=float).reshape(3)
        if t[2] > 0:  # in front of the camera
            sols.append((rms, np.asarray(r, dtype=float).reshape(3), t))
    if not sols:
        raise PoseError("no PnP solution in front of the camera")
    sols.sort(key=lambda s: s[0])
    best = sols[0]
    alt = sols[1] if len(sols) > 1 else None
    alt_rms = alt[0] if alt else float("inf")
    ambiguous = alt is not None and alt_rms < AMBIGUITY_RATIO * max(best[0], 1e-3)
    return BoardPose(rvec=best[1], tvec=best[2], distance_m=float(np.linalg.norm(best[2])),
                     reproj_rms_px=best[0], alt_reproj_rms_px=alt_rms, ambiguous=bool(ambiguous),
                     alt_rvec=alt[1] if alt else None, alt_tvec=alt[2] if alt else None)


def backproject_to_plane(px, camera: Camera, rvec, tvec) -> tuple[np.ndarray, np.ndarray]:
    """Intersect the viewing rays of image points with the board plane (pinhole model).

    Args:
        px: (N, 2) image points.
        camera: intrinsics.
        rvec, tvec: board → camera pose.

    Returns:
        (points_cam, points_board): (N, 3) intersection points in the camera frame (metres; the
        z column is each point's own depth) and in the board frame (z = 0).
    """
    import cv2

    r = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0]
    t = np.asarray(tvec, dtype=float).reshape(3)
    n = r[:, 2]
    p = np.asarray(px, dtype=float).reshape(-1, 2)
    rays = np.c_[(p[:, 0] - camera.cx) / camera.fx, (p[:, 1] - camera.cy) / camera.fy, np.ones(len(p))]
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (t @ n) / denom
    cam = rays * s[:, None]
    board = (cam - t) @ r  # R^T (X - t)
    return cam, board


def pinhole_length(length_px: float, depth_m: float, focal_px: float) -> float:
    """Metric size of an image segment parallel to the image plane: px × depth / f."""
    return float(length_px) * float(depth_m) / float(focal_px)
