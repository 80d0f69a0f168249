"""Backgrounds and clutter: sky, road with lane marks, buildings, trees, poles, wires, small signs.

Every object is a world-space drawable with a depth (distance of its anchor from the camera);
:mod:`signscale.synth.scene` sorts them together with the sign structures and draws far to
near. Each drawable is a ``(depth, fn)`` pair where ``fn(canvas, pose)`` draws it.
"""

from __future__ import annotations

import math
from typing import Callable

import cv2
import numpy as np

from .camera import Pose
from .render import Canvas

Drawable = tuple[float, Callable[[Canvas, Pose], None]]

#: Facade colours (BGR): concrete greys, beige and white tiles, brown brick, dark cladding.
FACADES: tuple[tuple[int, int, int], ...] = (
    (150, 150, 150), (175, 178, 180), (120, 124, 128), (160, 175, 190), (185, 195, 205), (200, 202, 204),
    (95, 110, 135), (80, 95, 120), (105, 105, 110), (140, 150, 165), (210, 212, 215), (70, 72, 78),
)
#: Window colours (BGR): dark glass, sky reflections, lit interiors.
WINDOWS: tuple[tuple[int, int, int], ...] = ((70, 62, 55), (120, 105, 90), (55, 55, 58), (160, 150, 135), (140, 120, 100))


def _col(rng: np.random.Generator, base, spread: float = 18.0) -> tuple[int, int, int]:
    """``base`` BGR with a common brightness change (σ = spread) and a small per-channel tint."""
    common = rng.normal(0, spread)
    return tuple(int(np.clip(b + common + rng.normal(0, spread * 0.2), 0, 255)) for b in base)  # type: ignore[return-value]


def sky(canvas: Canvas, pose: Pose, rng: np.random.Generator) -> str:
    """Fill the whole image with a sky gradient (top → horizon); returns the sky kind."""
    h, w = canvas.img.shape[:2]
    kind = str(rng.choice(["overcast", "blue", "evening"], p=[0.45, 0.4, 0.15]))
    if kind == "overcast":
        top = np.array(_col(rng, (215, 212, 208), 12), float)
        bot = np.clip(top + rng.uniform(5, 25), 0, 255)
    elif kind == "blue":
        top = np.array(_col(rng, (205, 150, 95), 15), float)
        bot = np.array(_col(rng, (235, 215, 195), 10), float)
    else:
        top = np.array(_col(rng, (150, 120, 120), 15), float)
        bot = np.array(_col(rng, (150, 190, 235), 12), float)
    # horizon row from the camera pitch (centre column)
    f = pose.R_cw
    horizon_dir = np.array([f[2, 0], f[2, 1], 0.0])
    if np.linalg.norm(horizon_dir) < 1e-6:
        y_h = h / 2
    else:
        pc = f @ (horizon_dir / np.linalg.norm(horizon_dir) * 1000.0)
        y_h = canvas.cam.fy * pc[1] / max(pc[2], 1e-3) + canvas.cam.cy if pc[2] > 0 else -h
    ys = np.arange(h, dtype=float)
    t = np.clip((ys - (y_h - 1.3 * h)) / (1.3 * h), 0, 1) ** 1.4
    grad = top[None, :] * (1 - t[:, None]) + bot[None, :] * t[:, None]
    canvas.img[:] = np.clip(grad[:, None, :], 0, 255).astype(np.uint8)
    if kind != "overcast" and rng.random() < 0.6:  # a few soft clouds
        layer = np.zeros((h // 4 + 1, w // 4 + 1), np.float32)
        for _ in range(int(rng.integers(2, 7))):
            cx, cy = rng.uniform(0, layer.shape[1]), rng.uniform(0, max(1, min(layer.shape[0], y_h / 4)))
            ax, ay = rng.uniform(10, 60), rng.uniform(4, 15)
            cv2.ellipse(layer, (int(cx), int(cy)), (int(ax), int(ay)), 0, 0, 360, float(rng.uniform(0.3, 0.8)), -1)
        layer = cv2.GaussianBlur(layer, (0, 0), 6)
        layer = cv2.resize(layer, (w, h))[:, :, None]
        canvas.img[:] = np.clip(canvas.img * (1 - layer) + 245 * layer, 0, 255).astype(np.uint8)
    return kind


def ground(canvas: Canvas, pose: Pose, rng: np.random.Generator, road: dict) -> None:
    """Sidewalks / verges, asphalt carriageway, lane and edge marks (world Z = 0 polygons)."""
    x0, x1 = road["x_left"], road["x_right"]
    far = 400.0
    y0 = pose.C[1] + 0.5
    verge = _col(rng, (150, 155, 160), 15)
    canvas.poly(pose.to_camera(np.array([[x0 - 80, y0, 0], [x1 + 80, y0, 0], [x1 + 80, far, 0], [x0 - 80, far, 0]])),
                verge)
    for side in (-1, 1):
        e = x0 if side < 0 else x1
        sw = road["sidewalk"]
        a, b = (e - sw, e) if side < 0 else (e, e + sw)
        canvas.poly(pose.to_camera(np.array([[a, y0, 0.15], [b, y0, 0.15], [b, far, 0.15], [a, far, 0.15]])),
                    _col(rng, (165, 168, 172), 12))
    asphalt = _col(rng, (88, 88, 90), 12)
    canvas.poly(pose.to_camera(np.array([[x0, y0, 0], [x1, y0, 0], [x1, far, 0], [x0, far, 0]])), asphalt)
    mark = _col(rng, (225, 225, 225), 10)
    wl = 0.15
    for e in (x0 + 0.3, x1 - 0.3):
        canvas.poly(pose.to_camera(np.array([[e - wl / 2, y0, 0.005], [e + wl / 2, y0, 0.005],
                                             [e + wl / 2, far, 0.005], [e - wl / 2, far, 0.005]])), mark)
    dash, gap = rng.uniform(5, 8), rng.uniform(6, 12)
    for k in range(1, road["lanes"]):
        xm = x0 + k * road["lane_width"]
        yy = y0 + rng.uniform(0, dash + gap)
        while yy < 160:
            canvas.poly(pose.to_camera(np.array([[xm - wl / 2, yy, 0.005], [xm + wl / 2, yy, 0.005],
                                                 [xm + wl / 2, yy + dash, 0.005], [xm - wl / 2, yy + dash, 0.005]])), mark)
            yy += dash + gap
    if rng.random() < 0.5:  # a crosswalk or stop line ahead
        yy = rng.uniform(pose.C[1] + 8, pose.C[1] + 40)
        for k in range(int((x1 - x0) / 0.9)):
            xa = x0 + 0.3 + k * 0.9
            canvas.poly(pose.to_camera(np.array([[xa, yy, 0.005], [xa + 0.45, yy, 0.005],
                                                 [xa + 0.45, yy + 3, 0.005], [xa, yy + 3, 0.005]])), mark)


def _box_faces(x0, x1, y0, y1, z1) -> dict[str, np.ndarray]:
    return {"front": np.array([[x0, y0, 0], [x1, y0, 0], [x1, y0, z1], [x0, y0, z1]]),
            "left": np.array([[x0, y0, 0], [x0, y1, 0], [x0, y1, z1], [x0, y0, z1]]),
            "right": np.array([[x1, y0, 0], [x1, y1, 0], [x1, y1, z1], [x1, y0, z1]]),
            "top": np.array([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])}


def buildings(rng: np.random.Generator, road: dict, pose: Pose) -> list[Drawable]:
    """Blocks of buildings on both sides of the road with window grids."""
    out: list[Drawable] = []
    for side in (-1, 1):
        if rng.random() < 0.12:
            continue
        edge = (road["x_left"] - road["sidewalk"]) if side < 0 else (road["x_right"] + road["sidewalk"])
        y = pose.C[1] + rng.uniform(-5, 15)
        while y < pose.C[1] + 260:
            length = rng.uniform(8, 30)
            depth = rng.uniform(10, 25)
            height = rng.uniform(6, 55) if rng.random() < 0.8 else rng.uniform(55, 110)
            setback = rng.uniform(0.2, 4)
            if side < 0:
                xa, xb = edge - setback - depth, edge - setback
            else:
                xa, xb = edge + setback, edge + setback + depth
            facade = _col(rng, FACADES[int(rng.integers(len(FACADES)))], 14)
            win = _col(rng, WINDOWS[int(rng.integers(len(WINDOWS)))], 12)
            params = (xa, xb, y, y + length, height, facade, win, side, rng.uniform(0.8, 1.6),
                      rng.uniform(1.6, 3.2), rng.uniform(2.8, 3.6), rng.random() < 0.75)
            centre = np.array([(xa + xb) / 2, y + length / 2, height / 3])
            out.append((float(np.linalg.norm(centre - pose.C)), _building_fn(params)))
            y += length + rng.uniform(0, 6)
    return out


def _building_fn(params):
    xa, xb, ya, yb, height, facade, win, side, win_w, win_pitch, floor_h, has_windows = params

    def draw(canvas: Canvas, pose: Pose) -> None:
        faces = _box_faces(xa, xb, ya, yb, height)
        road_face = "right" if side < 0 else "left"
        fac = np.asarray(facade, float)
        shades = {"front": 0.82, road_face: 1.0, "top": 0.7}
        for name in ("front", road_face):
            canvas.poly(pose.to_camera(faces[name]), np.clip(fac * shades[name], 0, 255))
        if not has_windows:
            return
        xf = xb if side < 0 else xa
        eps = -0.02 * side
        z = 1.0
        n_rows = int((height - 1.5) / floor_h)
        n_cols = int((yb - ya - 1.0) / win_pitch)
        if n_rows <= 0 or n_cols <= 0:
            return
        ys = ya + 0.6 + np.arange(n_cols) * win_pitch
        zs = z + np.arange(n_rows) * floor_h
        Y, Z = np.meshgrid(ys, zs)
        Y, Z = Y.ravel(), Z.ravel()
        quads = np.stack([np.stack([np.full_like(Y, xf + eps), Y, Z + 0.6], 1),
                          np.stack([np.full_like(Y, xf + eps), Y + win_w, Z + 0.6], 1),
                          np.stack([np.full_like(Y, xf + eps), Y + win_w, Z + floor_h * 0.75], 1),
                          np.stack([np.full_like(Y, xf + eps), Y, Z + floor_h * 0.75], 1)], 1)
        pc = pose.to_camera(quads.reshape(-1, 3)).reshape(-1, 4, 3)
        ok = np.all(pc[:, :, 2] > 0.5, axis=1)
        pc = pc[ok]
        if not len(pc):
            return
        px = np.empty(pc.shape[:2] + (2,))
        px[..., 0] = canvas.cam.fx * pc[..., 0] / pc[..., 2] + canvas.cam.cx
        px[..., 1] = canvas.cam.fy * pc[..., 1] / pc[..., 2] + canvas.cam.cy
        w, h = canvas.cam.width, canvas.cam.height
        vis = (px[..., 0].max(1) > 0) & (px[..., 0].min(1) < w) & (px[..., 1].max(1) > 0) & (px[..., 1].min(1) < h)
        px = px[vis]
        if len(px):
            q = np.round((px - 0.5) * 16).astype(np.int32)
            cv2.fillPoly(canvas.img, list(q), tuple(int(c) for c in win), cv2.LINE_8, 4)
            cv2.fillPoly(canvas.ids, list(q), 0, cv2.LINE_8, 4)
    return draw


def tree(x: float, y: float, rng: np.random.Generator) -> Callable[[Canvas, Pose], None]:
    """A street tree: trunk and a clump of foliage blobs (world position x, y)."""
    h_trunk = rng.uniform(1.8, 3.5)
    crown_r = rng.uniform(0.9, 2.4)
    crown_z = h_trunk + crown_r * rng.uniform(0.6, 1.0)
    n = int(rng.integers(5, 11))
    offs = rng.normal(0, crown_r * 0.45, (n, 3))
    radii = crown_r * rng.uniform(0.45, 0.8, n)
    base = np.array(_col(rng, (55, 100, 65), 12), float)
    cols = [np.clip(base * rng.uniform(0.6, 1.25), 0, 255) for _ in range(n)]
    trunk = _col(rng, (60, 70, 85), 10)

    def draw(canvas: Canvas, pose: Pose) -> None:
        p0 = pose.to_camera(np.array([[x, y, 0.0], [x, y, crown_z]]))
        if p0[0, 2] < 0.5:
            return
        light = np.array([0.3, -0.8, 0.5]); light /= np.linalg.norm(light)
        canvas.cylinder(p0[0], p0[1], 0.15, trunk, light, 0.6, 0, strips=3)
        centres = pose.to_camera(np.array([x, y, crown_z]) + offs)
        for c, r, col in zip(centres, radii, cols):
            if c[2] < 0.5:
                continue
            u = canvas.cam.fx * c[0] / c[2] + canvas.cam.cx
            v = canvas.cam.fy * c[1] / c[2] + canvas.cam.cy
            rp = canvas.cam.fx * r / c[2]
            if rp < 0.5 or abs(u) > 4 * canvas.cam.width or abs(v) > 4 * canvas.cam.height:
                continue
            ang = np.linspace(0, 2 * np.pi, 18, endpoint=False)
            jag = rp * (1 + 0.18 * np.sin(ang * 5 + r * 7))
            pts = np.column_stack([u + jag * np.cos(ang), v + 0.85 * jag * np.sin(ang)])
            canvas.fill_px(pts, col, 0)
    return draw


def pole_with_sign(x: float, y: float, rng: np.random.Generator) -> Callable[[Canvas, Pose], None]:
    """A thin post carrying 1–2 small regulatory/instruction signs (round or square)."""
    height = rng.uniform(2.4, 3.6)
    kinds = [str(rng.choice(["speed", "no_parking", "blue_round", "blue_square", "stop"])) for _ in range(int(rng.integers(1, 3)))]
    size = rng.uniform(0.45, 0.75)
    def draw(canvas: Canvas, pose: Pose) -> None:
        p = pose.to_camera(np.array([[x, y, 0.0], [x, y, height]]))
        if p[0, 2] < 0.5:
            return
        light = np.array([0.3, -0.8, 0.5]); light /= np.linalg.norm(light)
        canvas.cylinder(p[0], p[1], 0.03, (170, 170, 175), light, 0.6, 0, strips=2)
        for k, kind in enumerate(kinds):
            c = pose.to_camera(np.array([[x, y - 0.05, height - size / 2 - k * (size + 0.1)]]))[0]
            if c[2] < 0.5:
                continue
            u = canvas.cam.fx * c[0] / c[2] + canvas.cam.cx
            v = canvas.cam.fy * c[1] / c[2] + canvas.cam.cy
            r = canvas.cam.fx * size / 2 / c[2]
            if r < 0.7:
                continue
            _small_sign(canvas, u, v, r, kind)
    return draw


def _small_sign(canvas: Canvas, u: float, v: float, r: float, kind: str) -> None:
    ang = np.linspace(0, 2 * np.pi, 28, endpoint=False)
    circ = lambda rr: np.column_stack([u + rr * np.cos(ang), v + rr * np.sin(ang)])
    red, white, blue = (40, 40, 200), (235, 235, 235), (170, 90, 30)
    if kind == "speed":
        canvas.fill_px(circ(r), red); canvas.fill_px(circ(r * 0.78), white)
        if r > 6:
            cv2.putText(canvas.img, str(40 + 10 * (int(u) % 3)), (int(u - r * 0.6), int(v + r * 0.3)),
                        cv2.FONT_HERSHEY_SIMPLEX, r / 28, (150, 60, 30), max(1, int(r / 10)), cv2.LINE_AA)
    elif kind == "no_parking":
        canvas.fill_px(circ(r), red); canvas.fill_px(circ(r * 0.8), blue)
        d = r * 0.7
        canvas.fill_px(np.array([[u - d, v - d + 0.12 * r], [u - d + 0.12 * r, v - d], [u + d, v + d - 0.12 * r],
                                 [u + d - 0.12 * r, v + d]]), red)
    elif kind == "blue_round":
        canvas.fill_px(circ(r), white); canvas.fill_px(circ(r * 0.92), blue)
        canvas.fill_px(np.array([[u - 0.12 * r, v + 0.6 * r], [u + 0.12 * r, v + 0.6 * r], [u + 0.12 * r, v - 0.2 * r],
                                 [u + 0.35 * r, v - 0.2 * r], [u, v - 0.65 * r], [u - 0.35 * r, v - 0.2 * r],
                                 [u - 0.12 * r, v - 0.2 * r]]), white)
    elif kind == "blue_square":
        sq = np.array([[u - r, v - r], [u + r, v - r], [u + r, v + r], [u - r, v + r]])
        canvas.fill_px(sq, white); canvas.fill_px((sq - (u, v)) * 0.9 + (u, v), blue)
        canvas.fill_px(np.array([[u - 0.55 * r, v + 0.45 * r], [u, v - 0.55 * r], [u + 0.55 * r, v + 0.45 * r]]), white)
    else:
        tri = np.array([[u - r, v - 0.8 * r], [u + r, v - 0.8 * r], [u, v + 0.9 * r]])
        canvas.fill_px(tri, white); canvas.fill_px((tri - (u, v - 0.1 * r)) * 0.8 + (u, v - 0.1 * r), red)


def utility_poles_and_wires(rng: np.random.Generator, road: dict, pose: Pose) -> list[Drawable]:
    """Concrete utility poles along one side with sagging wires between their tops."""
    out: list[Drawable] = []
    side = -1 if rng.random() < 0.6 else 1
    x = (road["x_left"] - road["sidewalk"] * rng.uniform(0.1, 0.4)) if side < 0 else (road["x_right"] + road["sidewalk"] * rng.uniform(0.1, 0.4))
    spacing = rng.uniform(25, 40)
    ys = pose.C[1] + rng.uniform(3, spacing) + np.arange(8) * spacing
    h = rng.uniform(9, 12)
    n_wires = int(rng.integers(2, 6))
    cross_x = rng.uniform(-12, 12, n_wires) if rng.random() < 0.5 else None
    col = _col(rng, (175, 175, 170), 10)

    for yy in ys:
        def pole(canvas: Canvas, pose: Pose, yy=yy) -> None:
            p = pose.to_camera(np.array([[x, yy, 0.0], [x, yy, h]]))
            if p[0, 2] < 0.5:
                return
            light = np.array([0.3, -0.8, 0.5]); light /= np.linalg.norm(light)
            canvas.cylinder(p[0], p[1], 0.17, col, light, 0.55, 0, strips=4)
        out.append((float(np.hypot(x - pose.C[0], yy - pose.C[1])), pole))

    def wires(canvas: Canvas, pose: Pose) -> None:
        for k in range(n_wires):
            z = h - 0.4 - 0.35 * k
            for a, b in zip(ys[:-1], ys[1:]):
                t = np.linspace(0, 1, 12)
                pts = np.column_stack([np.full_like(t, x + 0.3 * k * side), a + (b - a) * t, z - 0.6 * 4 * t * (1 - t)])
                _polyline(canvas, pose, pts, (45, 45, 50))
            if cross_x is not None and k < 2:
                t = np.linspace(0, 1, 16)
                yy = ys[1] if len(ys) > 1 else ys[0]
                pts = np.column_stack([x + (cross_x[k] * 3 - x) * t, np.full_like(t, yy), z - 1.0 * 4 * t * (1 - t)])
                _polyline(canvas, pose, pts, (45, 45, 50))
    out.append((float(ys[-1] - pose.C[1]), wires))
    return out


def _polyline(canvas: Canvas, pose: Pose, pts_w: np.ndarray, colour) -> None:
    pc = pose.to_camera(pts_w)
    ok = pc[:, 2] > 0.5
    if ok.sum() < 2:
        return
    pc = pc[ok]
    u = canvas.cam.fx * pc[:, 0] / pc[:, 2] + canvas.cam.cx - 0.5
    v = canvas.cam.fy * pc[:, 1] / pc[:, 2] + canvas.cam.cy - 0.5
    q = np.round(np.column_stack([u, v]) * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(canvas.img, [q], False, colour, 1, cv2.LINE_AA, 4)
    cv2.polylines(canvas.ids, [q], False, 0, 1, cv2.LINE_8, 4)


# ---------------------------------------------------------------- traps: near signs, shop boards
#
# The real street photos the detectors are judged on are full of blue instruction signs,
# no-parking discs, small pedestrian guide plates and shop boards, photographed from a few metres:
# large in the frame, blue or green, white symbols or text — what a guide board looks like to a
# detector that has only seen guide boards. These draw such traps (never annotated) close to the
# camera, each a flat panel in the world whose face is painted in its own unit square (u, v).

_BLUE, _WHITE, _RED, _DARK = (165, 85, 25), (238, 238, 238), (40, 40, 205), (45, 45, 50)
_SHOP_COLOURS = ((165, 85, 25), (60, 125, 35), (40, 40, 200), (235, 235, 235), (40, 190, 230),
                 (30, 120, 235), (120, 40, 120), (30, 30, 30))


def _unit_to_px(canvas: Canvas, pose: Pose, corners_w: np.ndarray):
    """Pixel mapping of a world panel's unit square (TL, TR, BR, BL corners), or None when the
    panel is behind the camera, edge-on or off-screen."""
    from .render import project

    c = pose.to_camera(corners_w)
    if (c[:, 2] < 0.3).any():
        return None
    px = project(canvas.cam, c)
    area = 0.5 * abs(np.dot(px[:, 0], np.roll(px[:, 1], -1)) - np.dot(px[:, 1], np.roll(px[:, 0], -1)))
    w, h = canvas.cam.width, canvas.cam.height
    if area < 30 or px[:, 0].max() < 0 or px[:, 0].min() > w or px[:, 1].max() < 0 or px[:, 1].min() > h:
        return None
    m = cv2.getPerspectiveTransform(np.float32([[0, 0], [1, 0], [1, 1], [0, 1]]), px.astype(np.float32))

    def to_px(uv) -> np.ndarray:
        uv = np.asarray(uv, float).reshape(-1, 1, 2)
        return cv2.perspectiveTransform(uv, m).reshape(-1, 2)
    return to_px


def _disc(cx: float, cy: float, r: float, n: int = 32) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


def _arrow_uv(direction: str) -> np.ndarray:
    """A block arrow in the unit square pointing right, left or up."""
    pts = np.array([[0.18, 0.42], [0.55, 0.42], [0.55, 0.25], [0.84, 0.5], [0.55, 0.75], [0.55, 0.58], [0.18, 0.58]])
    if direction == "left":
        pts[:, 0] = 1 - pts[:, 0]
    elif direction == "up":
        pts = pts[:, ::-1].copy()
        pts[:, 1] = 1 - pts[:, 1]
    return pts


def _text_bars(canvas: Canvas, to_px, rng: np.random.Generator, box: tuple[float, float, float, float], colour,
               lines: int) -> None:
    """Rows of glyph-like blocks inside ``box`` (u0, v0, u1, v1) of a panel."""
    u0, v0, u1, v1 = box
    lh = (v1 - v0) / lines
    for k in range(lines):
        u = u0 + rng.uniform(0, 0.15) * (u1 - u0)
        end = u1 - rng.uniform(0, 0.3) * (u1 - u0)
        while u < end:
            gw = lh * rng.uniform(0.5, 0.9)
            y0, y1 = v0 + k * lh + 0.18 * lh, v0 + (k + 1) * lh - 0.18 * lh
            canvas.fill_px(to_px([[u, y0], [u + gw, y0], [u + gw, y1], [u, y1]]), colour, 0)
            u += gw * rng.uniform(1.15, 1.5)


def _paint_trap(canvas: Canvas, to_px, kind: str, rng: np.random.Generator) -> None:
    sq = [[0, 0], [1, 0], [1, 1], [0, 1]]
    if kind in ("arrow_right", "arrow_left", "arrow_up"):
        canvas.fill_px(to_px(sq), _WHITE, 0)
        canvas.fill_px(to_px([[0.05, 0.05], [0.95, 0.05], [0.95, 0.95], [0.05, 0.95]]), _BLUE, 0)
        canvas.fill_px(to_px(_arrow_uv(kind.split("_")[1])), _WHITE, 0)
    elif kind == "crossing":
        canvas.fill_px(to_px(sq), _WHITE, 0)
        canvas.fill_px(to_px([[0.05, 0.05], [0.95, 0.05], [0.95, 0.95], [0.05, 0.95]]), _BLUE, 0)
        canvas.fill_px(to_px([[0.5, 0.12], [0.9, 0.85], [0.1, 0.85]]), _WHITE, 0)
        canvas.fill_px(to_px(_disc(0.52, 0.4, 0.06, 12)), _DARK, 0)
        canvas.fill_px(to_px([[0.47, 0.48], [0.57, 0.48], [0.62, 0.78], [0.42, 0.78]]), _DARK, 0)
    elif kind == "no_parking":
        canvas.fill_px(to_px(_disc(0.5, 0.5, 0.5)), _RED, 0)
        canvas.fill_px(to_px(_disc(0.5, 0.5, 0.4)), _BLUE, 0)
        canvas.fill_px(to_px([[0.2, 0.27], [0.27, 0.2], [0.8, 0.73], [0.73, 0.8]]), _RED, 0)
    elif kind == "blue_disc":
        canvas.fill_px(to_px(_disc(0.5, 0.5, 0.5)), _WHITE, 0)
        canvas.fill_px(to_px(_disc(0.5, 0.5, 0.46)), _BLUE, 0)
        canvas.fill_px(to_px(_arrow_uv("up") * 0.8 + 0.1), _WHITE, 0)
    elif kind == "plate":  # white supplementary plate with dark text
        canvas.fill_px(to_px(sq), _WHITE, 0)
        _text_bars(canvas, to_px, rng, (0.08, 0.15, 0.92, 0.85), _DARK, int(rng.integers(1, 3)))
    elif kind == "guide_plate":  # small pedestrian guide sign: blue, white text and an arrow
        canvas.fill_px(to_px(sq), _WHITE, 0)
        canvas.fill_px(to_px([[0.03, 0.05], [0.97, 0.05], [0.97, 0.95], [0.03, 0.95]]), _BLUE, 0)
        _text_bars(canvas, to_px, rng, (0.08, 0.12, 0.7, 0.88), _WHITE, int(rng.integers(1, 4)))
        canvas.fill_px(to_px(_arrow_uv("right") * [0.25, 0.6] + [0.72, 0.2]), _WHITE, 0)


_TRAP_KINDS = ("arrow_right", "arrow_left", "arrow_up", "crossing", "no_parking", "blue_disc", "guide_plate")


def near_signposts(rng: np.random.Generator, road: dict, pose: Pose) -> list[Drawable]:
    """1–3 posts 3–25 m ahead on the sidewalks carrying instruction/regulatory signs (0.6–1.0 m)
    and supplementary plates: big in the frame, like the close-ups of real street photos."""
    out: list[Drawable] = []
    for _ in range(int(rng.integers(1, 4))):
        side = -1 if rng.random() < 0.5 else 1
        x = (road["x_left"] - rng.uniform(0.3, 1.2)) if side < 0 else (road["x_right"] + rng.uniform(0.3, 1.2))
        y = pose.C[1] + rng.uniform(3, 25)
        top = rng.uniform(2.3, 3.6)
        panels = []
        z = top
        for _k in range(int(rng.integers(1, 3))):
            kind = str(rng.choice(_TRAP_KINDS))
            w = rng.uniform(0.6, 1.0) * (rng.uniform(1.4, 2.2) if kind == "guide_plate" else 1.0)
            h = w if kind != "guide_plate" else w / rng.uniform(1.4, 2.4)
            panels.append((kind, w, h, z))
            z -= h + 0.05
            if rng.random() < 0.4:
                ph = rng.uniform(0.2, 0.35)
                panels.append(("plate", rng.uniform(0.6, 0.9), ph, z))
                z -= ph + 0.05
        yaw = rng.uniform(-0.35, 0.35)  # panel faces the camera (−y), turned a little
        seed = int(rng.integers(2 ** 31))

        def draw(canvas: Canvas, pz: Pose, x=x, y=y, top=top, z_end=z, panels=panels, yaw=yaw, seed=seed) -> None:
            p = pz.to_camera(np.array([[x, y + 0.03, 0.0], [x, y + 0.03, top]]))
            if p[0, 2] < 0.5:
                return
            light = np.array([0.3, -0.8, 0.5]); light /= np.linalg.norm(light)
            canvas.cylinder(p[0], p[1], 0.035, (165, 165, 170), light, 0.6, 0, strips=2)
            r = np.random.default_rng(seed)
            ex = np.array([math.cos(yaw), math.sin(yaw), 0.0])
            for kind, w, h, zt in panels:
                c = np.array([x, y, zt])
                corners = np.array([c - ex * w / 2, c + ex * w / 2, c + ex * w / 2 - [0, 0, h], c - ex * w / 2 - [0, 0, h]])
                to_px = _unit_to_px(canvas, pz, corners)
                if to_px is not None:
                    _paint_trap(canvas, to_px, kind, r)
        out.append((float(np.hypot(x - pose.C[0], y - pose.C[1])), draw))
    return out


def shop_boards(rng: np.random.Generator, road: dict, pose: Pose) -> list[Drawable]:
    """1–4 shop boards on the building fronts: flat fascia boards along the facade, or vertical
    boards projecting from it towards the road (facing the camera); any colour, blue and green
    included, with white or dark lettering."""
    out: list[Drawable] = []
    for _ in range(int(rng.integers(1, 5))):
        side = -1 if rng.random() < 0.5 else 1
        edge = (road["x_left"] - road["sidewalk"]) if side < 0 else (road["x_right"] + road["sidewalk"])
        y = pose.C[1] + rng.uniform(4, 60)
        colour = _SHOP_COLOURS[int(rng.integers(len(_SHOP_COLOURS)))]
        ink = _DARK if sum(colour) > 450 else _WHITE
        projecting = rng.random() < 0.5
        if projecting:  # facing −y, sticking out of the facade
            w, h = rng.uniform(0.5, 1.0), rng.uniform(1.5, 4.0)
            x0 = edge - side * rng.uniform(0.1, 0.4)
            xa, xb = (x0 - w, x0) if side > 0 else (x0, x0 + w)
            zt = rng.uniform(3.5, 9.0)
            corners = np.array([[xa, y, zt], [xb, y, zt], [xb, y, zt - h], [xa, y, zt - h]])
        else:  # flat on the facade, facing the road (±x)
            w, h = rng.uniform(2.0, 6.0), rng.uniform(0.6, 1.6)
            x0 = edge + side * rng.uniform(0.0, 0.3)
            zt = rng.uniform(3.0, 7.0)
            ya, yb = (y + w, y) if side < 0 else (y, y + w)
            corners = np.array([[x0, ya, zt], [x0, yb, zt], [x0, yb, zt - h], [x0, ya, zt - h]])
        lines = int(rng.integers(1, 3))
        seed = int(rng.integers(2 ** 31))

        def draw(canvas: Canvas, pz: Pose, corners=corners, colour=colour, ink=ink, lines=lines,
                 projecting=projecting, seed=seed) -> None:
            to_px = _unit_to_px(canvas, pz, corners)
            if to_px is None:
                return
            r = np.random.default_rng(seed)
            canvas.fill_px(to_px([[0, 0], [1, 0], [1, 1], [0, 1]]), colour, 0)
            if projecting:  # vertical lettering: rotate the text box by drawing columns
                for k in range(lines):
                    u0 = 0.15 + k * 0.7 / lines
                    v = 0.06
                    while v < 0.9:
                        gh = r.uniform(0.07, 0.11)
                        canvas.fill_px(to_px([[u0, v], [u0 + 0.6 / lines, v], [u0 + 0.6 / lines, v + gh], [u0, v + gh]]),
                                       ink, 0)
                        v += gh * r.uniform(1.2, 1.5)
            else:
                _text_bars(canvas, to_px, r, (0.05, 0.15, 0.95, 0.85), ink, lines)
        out.append((float(np.linalg.norm(corners.mean(axis=0) - pose.C)), draw))
    return out
