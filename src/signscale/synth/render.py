"""A small painter's-algorithm rasteriser: polygons, shaded cylinders, textured quads.

Pixel convention (as in the annotations): x right, y down, the origin at the top-left corner
of the top-left pixel, so pixel (i, j) covers [i, i+1) × [j, j+1) and its centre is
(i + 0.5, j + 0.5). OpenCV draws with pixel centres at integers, hence the −0.5 shift below.

Besides the colour image the canvas keeps an ``ids`` buffer (int32): every draw call writes
its object id there (0 for anonymous objects such as background and occluders), so the
visible pixels of each annotated part can be counted after the scene is complete.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry.camera import Camera
from .raster import polygon_coverage

_SHIFT = 4
_ONE = 1 << _SHIFT
NEAR = 0.05


def clip_near(pts_c: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Clip a camera-frame polygon (N×3) against the plane z = ``near`` (Sutherland–Hodgman)."""
    out = []
    n = len(pts_c)
    for i in range(n):
        a, b = pts_c[i], pts_c[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def project(cam: Camera, pts_c: np.ndarray) -> np.ndarray:
    p = np.asarray(pts_c, float).reshape(-1, 3)
    z = p[:, 2]
    return np.column_stack([cam.fx * p[:, 0] / z + cam.cx, cam.fy * p[:, 1] / z + cam.cy])


def cylinder_silhouette(p0: np.ndarray, p1: np.ndarray, r: float) -> np.ndarray | None:
    """Tangent points (camera frame) of a cylinder's silhouette seen from the camera centre.

    Returns a 4×3 array ``[A0, B0, B1, A1]``: at each end the two points where the viewing
    rays graze the cylinder, i.e. the quad along the axis bounded by the two tangent lines.
    None when the camera lies inside the cylinder's radius.
    """
    a = p1 - p0
    L = np.linalg.norm(a)
    if L < 1e-9:
        return None
    a = a / L
    res = []
    for e in (p0, p1):
        w = -e - np.dot(-e, a) * a  # from the axis point towards the camera centre (origin), ⟂ a
        d = np.linalg.norm(w)
        if d <= r * 1.0001:
            return None
        w /= d
        n = np.cross(a, w)
        c = r / d
        s = math.sqrt(max(0.0, 1 - c * c))
        res.append((e + r * (c * w + s * n), e + r * (c * w - s * n)))
    return np.array([res[0][0], res[0][1], res[1][1], res[1][0]])


class Canvas:
    """A BGR uint8 image plus an int32 id buffer, drawn back to front."""

    def __init__(self, cam: Camera, ids_only: bool = False):
        self.cam = cam
        self.ids_only = ids_only
        self.img = np.zeros((1, 1, 3) if ids_only else (cam.height, cam.width, 3), np.uint8)
        self.ids = np.zeros((cam.height, cam.width), np.int32)

    # ------------------------------------------------------------------ 2D
    def fill_px(self, pts_px: np.ndarray, colour, oid: int | None = 0, aa: bool = True) -> None:
        """Fill a pixel-space polygon (annotation convention). ``oid`` None leaves ids alone."""
        p = np.asarray(pts_px, float).reshape(-1, 2)
        if len(p) < 3 or not np.all(np.isfinite(p)):
            return
        lim = 4.0 * max(self.cam.width, self.cam.height)
        p = np.clip(p, -lim, lim)
        q = np.round((p - 0.5) * _ONE).astype(np.int32).reshape(1, -1, 2)
        if not self.ids_only:
            cv2.fillPoly(self.img, q, tuple(int(c) for c in colour), cv2.LINE_AA if aa else cv2.LINE_8, _SHIFT)
        if oid is not None:
            cv2.fillPoly(self.ids, q, int(oid), cv2.LINE_8, _SHIFT)

    # ------------------------------------------------------------------ 3D
    def poly(self, pts_c: np.ndarray, colour, oid: int | None = 0) -> np.ndarray | None:
        """Fill a camera-frame 3D polygon (clipped at the near plane); returns its pixel outline."""
        q = clip_near(np.asarray(pts_c, float))
        if len(q) < 3:
            return None
        px = project(self.cam, q)
        self.fill_px(px, colour, oid)
        return px

    def cylinder(self, p0: np.ndarray, p1: np.ndarray, r: float, base_bgr, light_c: np.ndarray,
                 ambient: float, oid: int | None = 0, strips: int = 7, specular: float = 0.25) -> np.ndarray | None:
        """Draw a shaded cylinder (camera frame ends ``p0``, ``p1``); returns the 4 silhouette px."""
        if p0[2] < NEAR and p1[2] < NEAR:
            return None
        sil = cylinder_silhouette(p0, p1, r)
        if sil is None:
            return None
        a = (p1 - p0) / np.linalg.norm(p1 - p0)
        base = np.asarray(base_bgr, float)
        view = -(p0 + p1) / 2
        view /= np.linalg.norm(view)
        ends = []
        for e in (p0, p1):
            w = -e - np.dot(-e, a) * a
            d = np.linalg.norm(w)
            w /= d
            n = np.cross(a, w)
            phi = math.acos(min(1.0, r / d))
            ends.append((e, w, n, phi))
        k = max(2, strips)
        prev = None
        for i in range(k + 1):
            t = i / k
            pts, normals = [], []
            for e, w, n, phi in ends:
                ang = -phi + 2 * phi * t
                nrm = math.cos(ang) * w + math.sin(ang) * n
                pts.append(e + r * nrm)
                normals.append(nrm)
            if prev is not None:
                nm = normals[0] + prev[1][0]
                nm /= np.linalg.norm(nm)
                diff = max(0.0, float(np.dot(nm, light_c)))
                h = light_c + view
                h /= np.linalg.norm(h)
                spec = specular * max(0.0, float(np.dot(nm, h))) ** 12
                shade = ambient + (1 - ambient) * diff
                col = np.clip(base * shade + 255 * spec, 0, 255)
                quad = np.array([prev[0][0], pts[0], pts[1], prev[0][1]])
                self.poly(quad, col, oid)
            prev = (pts, normals)
        q = clip_near(sil)
        if len(q) < 3:
            return None
        return project(self.cam, sil) if np.all(sil[:, 2] > NEAR) else None

    def textured(self, quad_px: np.ndarray, texture: np.ndarray, shade: float = 1.0,
                 oid: int | None = 0) -> None:
        """Warp ``texture`` so that its corners land on ``quad_px`` (TL, TR, BR, BL, annotation px)."""
        th, tw = texture.shape[:2]
        src = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32) - 0.5
        dst = np.asarray(quad_px, np.float32) - 0.5
        x1 = max(0, int(math.floor(dst[:, 0].min())) - 1)
        y1 = max(0, int(math.floor(dst[:, 1].min())) - 1)
        x2 = min(self.cam.width, int(math.ceil(dst[:, 0].max())) + 2)
        y2 = min(self.cam.height, int(math.ceil(dst[:, 1].max())) + 2)
        if x2 <= x1 or y2 <= y1:
            return
        if self.ids_only:
            if oid is not None:
                q2 = np.round(dst * _ONE).astype(np.int32).reshape(1, -1, 2)
                cv2.fillPoly(self.ids, q2, int(oid), cv2.LINE_8, _SHIFT)
            return
        Hm = cv2.getPerspectiveTransform(src, dst - np.float32([x1, y1]))
        size = (x2 - x1, y2 - y1)
        tex = texture if shade == 1.0 else np.clip(texture.astype(np.float32) * shade, 0, 255).astype(np.uint8)
        # replicate (not black) beyond the texture and exact-area coverage (LINE_AA fills grow
        # the quad): no dark fringe outside the annotated front-face corners
        warped = cv2.warpPerspective(tex, Hm, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        m = polygon_coverage(size[1], size[0], dst - np.float32([x1, y1]))[:, :, None]
        roi = self.img[y1:y2, x1:x2]
        roi[:] = (roi * (1 - m) + warped * m + 0.5).astype(np.uint8)
        if oid is not None:
            q2 = np.round(dst * _ONE).astype(np.int32).reshape(1, -1, 2)
            cv2.fillPoly(self.ids, q2, int(oid), cv2.LINE_8, _SHIFT)


# ---------------------------------------------------------------- quads from polygons
def clip_polygon_to_rect(p: np.ndarray, w: float, h: float) -> np.ndarray:
    """Clip a convex pixel polygon to the image rectangle [0, w] × [0, h]."""
    poly = [tuple(v) for v in np.asarray(p, float)]
    for axis, bound, keep_less in ((0, 0.0, False), (0, w, True), (1, 0.0, False), (1, h, True)):
        out = []
        n = len(poly)
        for i in range(n):
            a, b = np.array(poly[i]), np.array(poly[(i + 1) % n])
            ina = a[axis] <= bound if keep_less else a[axis] >= bound
            inb = b[axis] <= bound if keep_less else b[axis] >= bound
            if ina:
                out.append(tuple(a))
            if ina != inb:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                out.append(tuple(a + t * (b - a)))
        poly = out
        if not poly:
            break
    return np.array(poly, float).reshape(-1, 2)


def enclosing_quad(poly: np.ndarray) -> np.ndarray:
    """A 4-gon enclosing a convex polygon: drop the edge costing least area until 4 remain.

    Removing edge (b, c) extends its neighbours (a, b) and (c, d) to their intersection. Falls
    back to the minimum-area rotated rectangle when no edge can be removed.
    """
    p = [np.asarray(v, float) for v in poly]
    # drop duplicate / collinear vertices
    def clean(pts):
        out = []
        for i, v in enumerate(pts):
            a, c = pts[i - 1], pts[(i + 1) % len(pts)]
            if np.linalg.norm(v - a) < 1e-6:
                continue
            cross = (v - a)[0] * (c - v)[1] - (v - a)[1] * (c - v)[0]
            if abs(cross) < 1e-9 * max(1.0, np.linalg.norm(v - a) * np.linalg.norm(c - v)):
                continue
            out.append(v)
        return out
    p = clean(p)
    while len(p) > 4:
        best, best_cost = None, math.inf
        n = len(p)
        for i in range(n):
            a, b, c, d = p[i - 1], p[i], p[(i + 1) % n], p[(i + 2) % n]
            d1, d2 = b - a, d - c
            den = d1[0] * d2[1] - d1[1] * d2[0]
            if abs(den) < 1e-12:
                continue
            t = ((c - a)[0] * d2[1] - (c - a)[1] * d2[0]) / den
            if t < 1.0:  # neighbours diverge on this side
                continue
            x = a + t * d1
            cost = abs((b - x)[0] * (c - x)[1] - (b - x)[1] * (c - x)[0]) / 2
            if cost < best_cost:
                best, best_cost = (i, x), cost
        if best is None:
            box = cv2.boxPoints(cv2.minAreaRect(np.asarray(p, np.float32)))
            return box.astype(float)
        i, x = best
        n = len(p)
        j = (i + 1) % n
        new = [x if k == i else p[k] for k in range(n) if k != j]
        p = clean(new)
    if len(p) < 4:
        box = cv2.boxPoints(cv2.minAreaRect(np.asarray(poly, np.float32)))
        return box.astype(float)
    return np.array(p)
