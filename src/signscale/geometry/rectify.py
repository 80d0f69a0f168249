"""Board rectification: the fronto-parallel board frame and its true aspect ratio.

The board is a planar rectangle of width W and height Hb. Its image is the projective image of
the unit square through the *board homography* ``Hb`` ((u, v) → px, see
:mod:`signscale.geometry.homography`). With intrinsics ``K``, ``K⁻¹ Hb = λ [W r1 | Hb r2 | t]``
(r1, r2 the board's x and y axes in the camera frame), so the **aspect ratio** A = W / Hb is
``|K⁻¹ h1| / |K⁻¹ h2|`` — exact for any pose. Without intrinsics the focal length is estimated
from the rectangle's orthogonality constraint ``(K⁻¹h1)·(K⁻¹h2) = 0`` with the principal point
at the image centre and square pixels (one equation, one unknown f); it is *well-conditioned*
only when both vanishing points of the board's edges are finite (the board is seen with both
yaw and pitch), which is checked by perturbing the corners.

Aspect methods (recorded in :attr:`BoardPlane.aspect_method`):

* ``intrinsics`` — K given (camera file, EXIF or truth);
* ``focal_from_rectangle`` — no K; f from the orthogonality constraint (well-conditioned);
* ``default_fov`` — no K and f ill-conditioned: the default camera
  (:data:`signscale.geometry.camera.DEFAULT_HFOV_DEG`) is used; its error grows with the board's
  yaw (≈ 3 % at 20° yaw for a 1.5× focal error); a systematic uncertainty from a plausible
  focal range (0.6–1.6×) is added to ``aspect_sigma``;
* ``mean_side_ratio`` — last resort when even the default camera gives an inconsistent
  rectangle: (top + bottom) / (left + right) of the image quad (ignores foreshortening).

The *metric board frame* used for measurements is x = u·A, y = v in **board-height units**
(1 = the board's height), so one length unit is the same in both directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .camera import Camera, DEFAULT_HFOV_DEG
from .homography import HomographyError, apply_homography, board_homographies, board_homography, check_board_quad
from .quad import QuadError, order_corners, quad_sides

#: Plausible focal range (relative to the default camera) for the default_fov systematic error.
FOCAL_RANGE = (0.6, 1.6)


class BoardGeometryError(ValueError):
    """The board quad cannot be rectified; ``reason`` is a short machine-readable kind."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass
class BoardPlane:
    """The rectified board plane of one sign.

    Attributes:
        quad_px: (4, 2) board corners TL, TR, BR, BL in image px.
        H: board homography (u, v) → px.
        aspect: estimated W / Hb of the physical board.
        aspect_sigma: 1-σ uncertainty of ``log(aspect)`` (corner noise + method systematics).
        aspect_method: ``intrinsics`` | ``focal_from_rectangle`` | ``default_fov`` | ``mean_side_ratio``.
        camera: the camera used for rectification (given, estimated or default); None only for
            ``mean_side_ratio``.
        focal_px: focal length used (px), None for ``mean_side_ratio``.
        view_angle_deg: angle between the board normal and the ray to the board centre.
        orthogonality: |cos| of the angle between the recovered board axes (0 for a perfect
            rectangle under the right K).
        detail: diagnostics (focal estimate, conditioning) for the basis.
        monte_carlo: ``(noise (m, 4, 2), h (m, 3, 3))`` of :func:`perturbed_homographies` for
            ``rectify_board``'s ``n_monte_carlo`` draws (the same seed and σ as its own
            perturbations, which are their first ``n_perturb``), or None.
    """

    quad_px: np.ndarray
    H: np.ndarray
    aspect: float
    aspect_sigma: float
    aspect_method: str
    camera: Camera | None
    focal_px: float | None
    view_angle_deg: float | None
    orthogonality: float | None
    detail: dict[str, Any] = field(default_factory=dict)
    monte_carlo: tuple[np.ndarray, np.ndarray] | None = None

    def to_metric(self, uv) -> np.ndarray:
        """Board (u, v) → metric board frame (x = u·A, y = v), board-height units."""
        p = np.asarray(uv, dtype=float).reshape(-1, 2)
        return np.c_[p[:, 0] * self.aspect, p[:, 1]]

    def px_to_uv(self, px) -> np.ndarray:
        return apply_homography(self.H_inv, px)

    @property
    def H_inv(self) -> np.ndarray:
        """``np.linalg.inv(H)``, computed once (again only when ``H`` is replaced or changed)."""
        c = self.__dict__.get("_h_inv")
        if c is None or c[0] is not self.H or not np.array_equal(c[1], self.H):
            c = (self.H, self.H.copy(), np.linalg.inv(self.H))
            self.__dict__["_h_inv"] = c
        return c[2]

    def uv_to_px(self, uv) -> np.ndarray:
        return apply_homography(self.H, uv)


def _centred(h: np.ndarray, cx: float, cy: float) -> np.ndarray:
    t_inv = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    return t_inv @ h


def aspect_from_homography(h: np.ndarray, K: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Aspect W/Hb, axis orthogonality |cos| and the unit axes r1, r2 under intrinsics K."""
    return _aspect_of(np.linalg.solve(K, h))


def _aspect_of(m: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """:func:`aspect_from_homography` from ``m = K⁻¹ h`` (``np.linalg.solve(K, h)``)."""
    a, b = m[:, 0], m[:, 1]
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(na / nb), float(abs(a @ b) / (na * nb)), a / na, b / nb


def _aspects(hs: np.ndarray, K: np.ndarray) -> np.ndarray:
    """:func:`aspect_from_homography`'s aspect for a stack of homographies ``(n, 3, 3)``."""
    m = np.linalg.solve(K, hs)
    return np.linalg.norm(m[:, :, 0], axis=1) / np.linalg.norm(m[:, :, 1], axis=1)


def _focals(hs: np.ndarray, cx: float, cy: float) -> np.ndarray:
    """:func:`focal_from_rectangle` for a stack of homographies ``(n, 3, 3)`` (NaN: none)."""
    m = _centred(hs, cx, cy)
    h1, h2 = m[:, :, 0], m[:, :, 1]
    den = h1[:, 2] * h2[:, 2]
    num = -(h1[:, 0] * h2[:, 0] + h1[:, 1] * h2[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        f2 = num / np.where(np.abs(den) < 1e-300, np.nan, den)
    return np.sqrt(np.where(np.isfinite(f2) & (f2 > 0), f2, np.nan))


def focal_from_rectangle(h: np.ndarray, cx: float, cy: float) -> float | None:
    """Focal length (px) making the homography's columns orthogonal; None when not solvable.

    Assumes square pixels and the principal point (cx, cy).
    """
    f = float(_focals(np.asarray(h, dtype=float)[None], cx, cy)[0])
    return f if math.isfinite(f) else None


def _view_angle(h: np.ndarray, K: np.ndarray) -> float:
    return _view_angle_of(np.linalg.solve(K, h))


def _view_angle_of(m: np.ndarray) -> float:
    """:func:`_view_angle` from ``m = K⁻¹ h``."""
    # np.cross(m[:, 0], m[:, 1]): numpy forms each component as a1·b2 − a2·b1 (one product, the
    # other, their difference, each rounded), as plain floats do, without np.cross's overhead
    (a0, a1, a2), (b0, b1, b2) = m[:, 0].tolist(), m[:, 1].tolist()
    n = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    c = m @ np.array([0.5, 0.5, 1.0])
    cosang = abs(n @ c) / (np.linalg.norm(n) * np.linalg.norm(c))
    return float(math.degrees(math.acos(min(1.0, cosang))))


def perturbed_homographies(quad: np.ndarray, sigma_px: float, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Corner noise for Monte Carlo: ``n`` draws of N(0, σ²) per corner coordinate
    (``default_rng(seed)``, deterministic) and the board homographies of the perturbed quads.

    Returns:
        ``(noise (m, 4, 2), h (m, 3, 3))`` for the m ≤ n draws whose quad is still a valid
        board quad, in draw order.
    """
    d, h, ok = _perturbations(quad, sigma_px, n, seed)
    return d[ok], h[ok]


def _perturbations(quad: np.ndarray, sigma_px: float, n: int, seed: int,
                   with_quad: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All ``n`` draws of :func:`perturbed_homographies`: ``(noise, h, ok)`` before the invalid
    ones are dropped. The generator fills the draws in order, so the first k of n draws are the
    k draws of the same seed. ``with_quad``: ``h`` and ``ok`` start with the unperturbed quad's
    (one batch; every quad's homography is computed on its own, so it is
    :func:`board_homography`'s for a valid canonical quad)."""
    q = np.asarray(quad, dtype=float)
    d = np.random.default_rng(seed).normal(0.0, sigma_px, (n,) + q.shape)
    h, ok = board_homographies(np.concatenate([q[None], q[None] + d]) if with_quad else q[None] + d)
    return d, h, ok


def rectify_board(quad_px, camera: Camera | None = None, image_size: tuple[int, int] | None = None, *,
                  corner_sigma_px: float = 1.0, max_view_angle_deg: float = 80.0,
                  min_side_px: float = 4.0, n_perturb: int = 24, seed: int = 0,
                  n_monte_carlo: int = 0) -> BoardPlane:
    """Rectify a board from its 4 image corners.

    Args:
        quad_px: the board's 4 corners in image px (any cyclic order).
        camera: intrinsics when known; None → focal estimated or default (see module doc).
        image_size: (width, height) px; required when ``camera`` is None.
        corner_sigma_px: 1-σ corner noise used for the aspect uncertainty and conditioning.
        max_view_angle_deg: boards seen more obliquely than this are *edge-on* (rejected).
        min_side_px: boards with a side shorter than this are rejected as too small.
        n_perturb: perturbation draws for the uncertainty.
        seed: RNG seed (results are deterministic).
        n_monte_carlo: also keep this many perturbation draws for the caller's Monte Carlo
            (:attr:`BoardPlane.monte_carlo`, equal to ``perturbed_homographies(plane.quad_px,
            corner_sigma_px, n_monte_carlo, seed)``; drawn with the rectification's own).

    Returns:
        A :class:`BoardPlane`.

    Raises:
        BoardGeometryError: reason ``invalid_board_quad`` (not a convex simple quad, non-finite),
            ``board_too_small`` or ``board_edge_on``.
    """
    try:
        q = order_corners(quad_px)
        check_board_quad(q)
        # the board's homography and its perturbations' in one batch
        noise, hs, valid = _perturbations(q, corner_sigma_px, max(n_perturb, n_monte_carlo), seed, with_quad=True)
        h, hs, valid = (hs[0], hs[1:], valid[1:]) if valid[0] else (board_homography(q), hs[1:], valid[1:])
    except (QuadError, HomographyError) as e:
        raise BoardGeometryError("invalid_board_quad", str(e)) from None
    sides = quad_sides(q)
    if sides.min() < min_side_px:
        raise BoardGeometryError("board_too_small",
                                 f"shortest board side is {sides.min():.1f} px (< {min_side_px} px)")
    if camera is None:
        if image_size is None:
            raise ValueError("rectify_board needs image_size when camera is None")
        w, hh = image_size
    else:
        w, hh = camera.width, camera.height
    detail: dict[str, Any] = {}
    pert = hs[:n_perturb][valid[:n_perturb]]
    mc = valid[:n_monte_carlo]
    monte_carlo = (noise[:n_monte_carlo][mc], hs[:n_monte_carlo][mc]) if n_monte_carlo > 0 else None

    cam = camera
    method = "intrinsics"
    sys_sigma = 0.0
    if cam is None:
        cx, cy = w / 2.0, hh / 2.0
        # focal_from_rectangle(h) and the perturbations' focals in one batch (quad by quad the same)
        fs = _focals(np.concatenate([h[None], pert]), cx, cy)
        f0 = float(fs[0]) if math.isfinite(fs[0]) else None
        fs = fs[1:]
        ok = f0 is not None and bool(np.all(np.isfinite(fs))) and len(fs) >= n_perturb // 2
        rel = float(np.std(np.log(fs))) if ok else float("inf")
        detail["focal_estimate_px"] = f0
        detail["focal_estimate_log_sigma"] = rel if math.isfinite(rel) else None
        plausible = f0 is not None and 0.3 * max(w, hh) <= f0 <= 5.0 * max(w, hh)
        if ok and plausible and rel < 0.15:
            cam = Camera(f0, f0, cx, cy, int(w), int(hh), source="rectangle")
            method = "focal_from_rectangle"
        else:
            cam = Camera.from_fov(int(w), int(hh), DEFAULT_HFOV_DEG, source="default")
            method = "default_fov"
            detail["focal_ill_conditioned"] = ("no positive solution" if f0 is None else
                                               f"implausible or unstable (f={f0:.0f}px, log-sigma={rel:.2f})")
    m = np.linalg.solve(cam.K, h)  # shared by the aspect and the view angle
    aspect, ortho, _, _ = _aspect_of(m)
    view = _view_angle_of(m)
    if view > max_view_angle_deg:
        raise BoardGeometryError("board_edge_on",
                                 f"board seen {view:.1f} deg off its normal (> {max_view_angle_deg} deg)")
    logs = np.log(_aspects(pert, cam.K))
    noise_sigma = float(np.std(logs)) if len(logs) > 2 else 0.05
    if method == "default_fov":
        alt = []
        for k in FOCAL_RANGE:
            ck = Camera(cam.fx * k, cam.fy * k, cam.cx, cam.cy, cam.width, cam.height, "default")
            alt.append(math.log(aspect_from_homography(h, ck.K)[0]))
        sys_sigma = (max(alt + [math.log(aspect)]) - min(alt + [math.log(aspect)])) / 2.0
        if ortho > 0.2:  # the default camera does not even make the axes near-orthogonal
            top, bottom = sides[0], sides[2]
            left, right = sides[3], sides[1]
            aspect = float((top + bottom) / (left + right))
            method, sys_sigma = "mean_side_ratio", max(sys_sigma, 0.1)
            detail["mean_side_ratio_reason"] = f"default camera leaves axes {ortho:.2f} from orthogonal"
    return BoardPlane(quad_px=q, H=h, aspect=float(aspect),
                      aspect_sigma=float(math.hypot(noise_sigma, sys_sigma)), aspect_method=method,
                      camera=cam if method != "mean_side_ratio" else None,
                      focal_px=float(cam.fx) if method != "mean_side_ratio" else None,
                      view_angle_deg=view, orthogonality=ortho, detail=detail, monte_carlo=monte_carlo)


def warp_board_region(image: np.ndarray, plane: BoardPlane, uv_box, px_per_unit: float,
                      margin: float = 0.0) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Resample a board region of the photo into the fronto-parallel metric frame.

    Args:
        image: H×W×3 (or H×W) photo.
        plane: the board plane.
        uv_box: (u0, v0, u1, v1) region in board coordinates.
        px_per_unit: output pixels per board-height unit (isotropic: x = u·A, y = v).
        margin: extra border added on each side, as a fraction of the box size.

    Returns:
        (crop, (u0, v0, u1, v1)) — the crop (bilinear) and the region actually sampled.
    """
    import cv2

    u0, v0, u1, v1 = [float(t) for t in uv_box]
    du, dv = (u1 - u0) * margin, (v1 - v0) * margin
    u0, u1, v0, v1 = u0 - du, u1 + du, v0 - dv, v1 + dv
    a = plane.aspect
    out_w = max(2, int(math.ceil((u1 - u0) * a * px_per_unit - 1e-6)))
    out_h = max(2, int(math.ceil((v1 - v0) * px_per_unit - 1e-6)))
    # crop pixel centre (i + 0.5) → (u, v)
    s = np.array([[1.0 / (a * px_per_unit), 0.0, u0 + 0.5 / (a * px_per_unit)],
                  [0.0, 1.0 / px_per_unit, v0 + 0.5 / px_per_unit],
                  [0.0, 0.0, 1.0]])
    # image pixel centres are at integer + 0.5 in our convention; cv2 samples at integers
    shift = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    m = shift @ plane.H @ s
    crop = cv2.warpPerspective(image, m, (out_w, out_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)
    return crop, (u0, v0, u1, v1)
