"""One synthetic scene end to end: (seed, index, records, parts catalog) → image, annotations, truth.

:func:`render_scene` is pure: the same arguments give the same JPEG bytes, annotations and
truth rows. All randomness comes from ``numpy.random.default_rng([seed, index])``; the
ranges are in :mod:`signscale.synth.params`.

Annotation conventions (native format, :mod:`signscale.annotate.native`):

* ``board`` (frame ``image``): the 4 projected corners of the board's FRONT face in the
  order TL, TR, BR, BL of the board itself (TL = board corner (−W/2, −H/2) in the board
  frame), pixels; attributes ``{"aspect": W/H}``. One per sign; ``sign_id`` is
  ``"<image stem>-s<k>"``; part ids (``s<k>-board``, ``s<k>-column-<i>``, ...) are unique
  within the image.
* ``column`` / ``arm`` (frame ``image``): the quad of the cylinder's projected silhouette
  (the two tangent lines at both ends, including stretches hidden behind the own board), in
  canonical TL, TR, BR, BL order; clipped to the image (then ``{"truncated": true}``); parts
  wholly hidden behind their own board or out of frame are not annotated.
* board parts (frame ``board``, ``board`` = the board part id): axis-aligned boxes in
  normalised board coordinates (u, v) ∈ [0, 1]² — see :mod:`signscale.synth.layout` for
  what each box spans (arrow glyph, shield W × H, text line H or H/2, sub-panel).
* ``occluded``: more than 10 % of the part's pixels that its own sign leaves visible are
  hidden by something else (trees, poles, another sign); a column hidden behind its own
  board is not "occluded".

Truth (schemas ``truth`` and ``truth_parts``): ``rvec``/``tvec`` is the board → camera pose
(Rodrigues, OpenCV): board frame origin at the centre of the front face, x right, y down,
z into the board, so ``cv2.projectPoints([(±W/2, ±H/2, 0)], rvec, tvec, K, None)`` gives the
annotated board corners (exact up to float rounding). ``distance_m`` = |tvec|;
``clearance_m`` = board bottom edge above the road; ``camera_height_m`` above the road.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ..annotate.model import AnnotatedPart, ImageAnnotation
from ..catalogs.records import DesignRecord
from ..geometry.camera import Camera
from ..geometry.quad import order_corners
from . import background as bg
from .camera import Pose, intrinsics, rotation_from_angles, sample_model, sample_orientation
from .layout import BoardLayout, make_layout, make_palette, part_sizes, rasterize
from .params import SceneConfig, SceneRanges
from .render import Canvas, clip_polygon_to_rect, enclosing_quad, project
from .structure import Structure, build_structure


class SceneError(RuntimeError):
    """A scene could not be composed (names seed, index and the reason)."""


def image_stem(seed: int, index: int) -> str:
    """File stem of scene ``index`` of a run with ``seed``: ``synth-<seed>-<index:06d>``."""
    return f"synth-{seed}-{index:06d}"


@dataclass
class SignInstance:
    """A sign placed in a scene, with its layout and the ids its parts draw with."""

    key: int
    structure: Structure
    layout: BoardLayout
    sizes_source: dict[str, str]
    board_quad: np.ndarray | None = None
    texture: np.ndarray | None = None
    labels: np.ndarray | None = None
    ids: dict[str, int] = field(default_factory=dict)  # part id -> object id
    silhouettes: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class SceneResult:
    """Everything one scene produces.

    Attributes:
        image: the final BGR image before JPEG encoding (H × W × 3 uint8).
        jpeg: the encoded JPEG bytes (what is written to disk).
        annotation: the native annotation of the image (file name ``<stem>.jpg``).
        truth: rows of schema ``truth`` (one per sign).
        truth_parts: rows of schema ``truth_parts`` (one per annotated part).
        meta: camera model, templates, nuisances, timings.
        ids: final object-id buffer (debug only: pixel → object id, 0 = anything else).
        object_parts: object id → part id (debug only).
        signs: the placed signs (debug only; layouts, textures, label maps).
    """

    image: np.ndarray
    jpeg: bytes
    annotation: ImageAnnotation
    truth: list[dict[str, Any]]
    truth_parts: list[dict[str, Any]]
    meta: dict[str, Any]
    ids: np.ndarray | None = None
    object_parts: dict[int, str] | None = None
    signs: list[SignInstance] | None = None


# ---------------------------------------------------------------- placement
def _road(rng: np.random.Generator, r: SceneRanges, rec: DesignRecord) -> dict:
    lane_w = float(rng.uniform(*r.lane_width_m))
    lanes = int(rng.integers(r.lanes[0], r.lanes[1] + 1))
    if rec.structure_type == "gantry":
        span = (rec.column_spacing_mm or rec.arm_length_mm or 10000) / 1000
        lanes = max(1, min(lanes, int((span - 2.0) // lane_w)))
    return {"lanes": lanes, "lane_width": lane_w, "x_left": 0.0, "x_right": lanes * lane_w,
            "sidewalk": float(rng.uniform(*r.sidewalk_m))}


def _board_anchor(rng: np.random.Generator, r: SceneRanges, rec: DesignRecord, road: dict) -> tuple[float, bool, float]:
    """World X of the structure origin (board centre), mirrored flag, yaw range scale."""
    W = rec.board_width_mm / 1000
    edge = rec.edge_to_column_mm / 1000
    st = rec.structure_type
    if st == "roadside":
        setback = float(rng.uniform(*r.roadside_setback_m))
        if rng.random() < r.roadside_left_p:
            return road["x_left"] - setback - W / 2, False, 1.0
        return road["x_right"] + setback + W / 2, False, 1.0
    if st == "gantry":
        sp = (rec.column_spacing_mm or rec.arm_length_mm or 0) / 1000
        centre = (road["x_left"] + road["x_right"]) / 2
        return centre - (-(W / 2 + edge) + sp / 2), False, 0.3
    if rng.random() < r.cantilever_left_p:
        col = road["x_left"] - 0.6
        return col + W / 2 + edge, False, 0.6
    col = road["x_right"] + 0.6
    return col - W / 2 - edge, True, 0.6


def _front_facing(struct: Structure, C: np.ndarray, max_angle_deg: float) -> bool:
    v = C - struct.t_wb
    cosang = float(np.dot(v, struct.normal) / np.linalg.norm(v))
    return cosang > math.cos(math.radians(max_angle_deg))


def _board_quad(struct: Structure, pose: Pose, cam: Camera) -> np.ndarray | None:
    pc = pose.to_camera(struct.board_points())
    if np.any(pc[:, 2] < 0.5):
        return None
    return project(cam, pc)


def _quad_ok(q: np.ndarray, cam: Camera, margin: float, min_px: float) -> bool:
    if q is None:
        return False
    if q[:, 0].min() < margin or q[:, 1].min() < margin:
        return False
    if q[:, 0].max() > cam.width - margin or q[:, 1].max() > cam.height - margin:
        return False
    width = min(np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[3]))
    if width < min_px:
        return False
    # the board's own TL must stay the canonical first corner (no relabelling downstream)
    return bool(np.allclose(order_corners(q), q))


# ---------------------------------------------------------------- drawing a sign
def _light_dir(sun_az: float, sun_el: float) -> np.ndarray:
    return np.array([math.cos(sun_el) * math.sin(sun_az), math.cos(sun_el) * math.cos(sun_az), math.sin(sun_el)])


def _metal(rng: np.random.Generator) -> tuple[int, int, int]:
    g = float(rng.uniform(150, 215))
    tint = rng.uniform(-8, 8, 3)
    return tuple(int(np.clip(g + t, 0, 255)) for t in tint)  # type: ignore[return-value]


def _draw_sign(canvas: Canvas, sign: SignInstance, pose: Pose, light_w: np.ndarray, ambient: float,
               metal: tuple[int, int, int], board_shade: float, draw_texture: bool = True) -> None:
    st = sign.structure
    light_c = pose.R_cw @ light_w
    cyls = sorted(st.cylinders, key=lambda c: -np.linalg.norm(pose.to_camera(((c.p0 + c.p1) / 2)[None])[0]))
    for c in cyls:
        pid = f"s{sign.key}-{c.part}-{c.index}"
        oid = sign.ids.get(pid, 0)
        p = pose.to_camera(np.stack([c.p0, c.p1]))
        sil = canvas.cylinder(p[0], p[1], c.radius, metal, light_c, ambient, oid,
                              strips=7 if c.part in ("column", "arm") else 3)
        if sil is not None and c.part in ("column", "arm"):
            sign.silhouettes[pid] = sil
    # board box: back and edges (grey), then the front face
    front = st.board_points(0.0)
    back = st.board_points(st.thickness)
    faces = {"back": back[::-1], "top": np.array([front[0], front[1], back[1], back[0]]),
             "right": np.array([front[1], front[2], back[2], back[1]]),
             "bottom": np.array([front[2], front[3], back[3], back[2]]),
             "left": np.array([front[3], front[0], back[0], back[3]])}
    centre = (front.mean(0) + back.mean(0)) / 2
    edge_col = np.asarray(metal, float) * 0.8
    boid = sign.ids.get(f"s{sign.key}-board", 0)
    for name, f in faces.items():
        fc = f.mean(0)
        n = fc - centre
        n /= np.linalg.norm(n)
        if np.dot(n, pose.C - fc) <= 0:
            continue
        sh = ambient + (1 - ambient) * max(0.0, float(np.dot(n, light_w)))
        canvas.poly(pose.to_camera(f), np.clip(edge_col * sh, 0, 255), 0)
    if np.dot(st.normal, pose.C - front.mean(0)) > 0 and sign.board_quad is not None:
        if draw_texture and sign.texture is not None:
            canvas.textured(sign.board_quad, sign.texture, board_shade, boid)
        else:
            canvas.fill_px(sign.board_quad, sign.layout.palette["ground"], boid)


# ---------------------------------------------------------------- nuisances
def _post(img: np.ndarray, rng: np.random.Generator, r: SceneRanges, ids: np.ndarray, board_ids: list[int],
          signs: list[SignInstance], night: bool, meta: dict) -> np.ndarray:
    h, w = img.shape[:2]
    f = img.astype(np.float32)
    boards = np.isin(ids, board_ids) if board_ids else np.zeros((h, w), bool)
    # surface grain: low-amplitude, slightly blurred multiplicative noise (dirt, material texture)
    grain = rng.standard_normal((h // 3 + 1, w // 3 + 1), dtype=np.float32)
    grain = cv2.resize(cv2.GaussianBlur(grain, (0, 0), 0.8), (w, h), interpolation=cv2.INTER_LINEAR)
    f *= (1 + float(rng.uniform(0.01, 0.04)) * grain)[:, :, None]
    if rng.random() < r.shadow_p and signs and signs[0].board_quad is not None:
        q = signs[0].board_quad
        # a soft shadow band (structure / tree) across part of the main board
        a = q[0] + (q[3] - q[0]) * rng.uniform(0.0, 0.6)
        b = q[1] + (q[2] - q[1]) * rng.uniform(0.0, 0.6)
        t = rng.uniform(0.15, 0.5)
        poly = np.array([a, b, b + (q[2] - q[1]) * t, a + (q[3] - q[0]) * t])
        m = np.zeros((h, w), np.float32)
        cv2.fillPoly(m, [np.round(poly * 16).astype(np.int32)], 1.0, cv2.LINE_AA, 4)
        m = cv2.GaussianBlur(m, (0, 0), max(0.8, 0.02 * np.linalg.norm(q[1] - q[0])))
        f *= (1 - m * rng.uniform(0.25, 0.55))[:, :, None]
        meta["shadow"] = True
    if night:
        gain = rng.uniform(0.18, 0.4)
        f *= gain
        f[:, :, 0] *= 1.15
        f[boards] *= rng.uniform(2.0, 3.2)  # retro-reflective boards in headlights
        meta["night"] = True
    if rng.random() < r.glare_p:
        cx, cy = rng.uniform(0, w), rng.uniform(-0.2 * h, 0.5 * h)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        d2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (rng.uniform(0.15, 0.5) * w) ** 2
        glow = np.exp(-d2)[:, :, None] * rng.uniform(60, 160)
        f += glow * np.array([0.9, 0.97, 1.0], np.float32)
        f = f * (1 - 0.15 * np.exp(-d2)[:, :, None]) + 40 * np.exp(-d2)[:, :, None]
        meta["glare"] = True
    # vignetting
    yy, xx = np.ogrid[0:h, 0:w]
    v = 1 - rng.uniform(0.0, 0.25) * (((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2) / 2
    f *= v[:, :, None].astype(np.float32)
    out = np.clip(f, 0, 255).astype(np.uint8)
    if rng.random() < r.blur_p:
        sigma = rng.uniform(*r.blur_sigma_px)
        if rng.random() < 0.6:
            out = cv2.GaussianBlur(out, (0, 0), sigma)
        else:
            k = max(3, int(sigma * 4) | 1)
            kern = np.zeros((k, k), np.float32)
            ang = rng.uniform(0, math.pi)
            c = k // 2
            for t in np.linspace(-c, c, 2 * k):
                kern[int(round(c + t * math.sin(ang))), int(round(c + t * math.cos(ang)))] = 1
            out = cv2.filter2D(out, -1, kern / kern.sum())
        meta["blur"] = round(float(sigma), 3)
    sigma_n = rng.uniform(*r.noise_sigma) * (1.8 if night else 1.0)
    noise = rng.normal(0, sigma_n, (h, w, 1)).astype(np.float32) + rng.normal(0, sigma_n * 0.4, (h, w, 3)).astype(np.float32)
    out = np.clip(out.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    return out


# ---------------------------------------------------------------- the scene
def _choose_record(rng: np.random.Generator, records: list[DesignRecord]) -> DesignRecord:
    types = sorted({r.structure_type for r in records})
    st = types[int(rng.integers(len(types)))]
    pool = [r for r in records if r.structure_type == st]
    return pool[int(rng.integers(len(pool)))]


def _place_sign(rng, r: SceneRanges, rec, road, pose_fn, cam: Camera, fixed_pose: Pose | None,
                dist_range: tuple[float, float], tries: int, min_px: float):
    """Sample a structure placement (and a camera pose unless ``fixed_pose``) that shows the board."""
    bx, mirrored, yaw_scale = _board_anchor(rng, r, rec, road)
    for _ in range(tries):
        yaw_b = math.radians(rng.uniform(*r.board_yaw_deg) * yaw_scale)
        if fixed_pose is None:
            pose = pose_fn(bx)
            if pose is None:
                continue
        else:
            pose = fixed_pose
        u = rng.random()
        d = dist_range[0] + (dist_range[1] - dist_range[0]) * u ** r.distance_power
        zc = rec.clearance_mm / 1000 + rec.board_height_mm / 2000
        dx, dz = bx - pose.C[0], zc - pose.C[2]
        rest = d * d - dx * dx - dz * dz
        if rest < 4.0:
            continue
        by = pose.C[1] + math.sqrt(rest)
        st = build_structure(rec, bx, by, yaw_b, mirrored)
        if fixed_pose is None:
            pose = pose_fn(bx, st)
        if not _front_facing(st, pose.C, r.max_view_angle_deg):
            continue
        q = _board_quad(st, pose, cam)
        if _quad_ok(q, cam, r.frame_margin_px, min_px):
            return st, pose, q
    return None


def render_scene(seed: int, index: int, records: list[DesignRecord], parts: Any,
                 config: SceneConfig | None = None, debug: bool = False) -> SceneResult:
    """Render scene ``index`` of run ``seed``.

    Args:
        seed, index: the scene's random generator is ``default_rng([seed, index])``.
        records: design records to draw structures from (at least one).
        parts: the parts catalog (pyarrow Table or row dicts) for part sizes.
        config: output size, nuisances on/off, ranges.
        debug: also return the id buffer, object → part map and sign layouts.

    Raises:
        SceneError: no records, or no camera placement showed the board after many tries.
    """
    t0 = time.perf_counter()
    cfg = config or SceneConfig()
    r = cfg.ranges
    if not records:
        raise SceneError(f"scene {seed}/{index}: no design records given")
    rng = np.random.default_rng([int(seed), int(index)])
    parts_rows = parts.to_pylist() if hasattr(parts, "to_pylist") else list(parts or [])
    rec = _choose_record(rng, records)
    road = _road(rng, r, rec)
    model = sample_model(rng)
    cam = intrinsics(model, cfg.width, cfg.height, 1 + rng.uniform(-r.focal_jitter, r.focal_jitter))
    cam_h = float(rng.uniform(*r.camera_height_m))
    stem = image_stem(seed, index)

    def pose_fn(bx: float, st: Structure | None = None, _state: dict = {}) -> Pose | None:
        if st is None:
            if model == "phone":
                lo, hi = r.phone_lateral_offset_m
                x = float(rng.uniform(road["x_left"] - road["sidewalk"], road["x_right"] + road["sidewalk"]))
            else:
                lo, hi = r.lateral_offset_m
                x = road["x_left"] + road["lane_width"] * (int(rng.integers(road["lanes"])) + 0.5)
            if not (lo <= x - bx <= hi):
                return None
            _state["C"] = np.array([x, 0.0, cam_h])
            return Pose(np.eye(3), _state["C"], 0.0, 0.0, 0.0)
        C = _state["C"]
        target = st.t_wb
        yaw, pitch, roll = sample_orientation(rng, model, cam, C, target, r)
        return Pose(rotation_from_angles(yaw, pitch, roll), C, yaw, pitch, roll)

    min_px = r.min_board_frac * cfg.width
    placed = _place_sign(rng, r, rec, road, pose_fn, cam, None, r.distance_m, r.max_tries, min_px)
    if placed is None:  # fall back to a phone-style aim at the board, then to a smaller board image
        model = "phone"
        cam = intrinsics(model, cfg.width, cfg.height)
        placed = _place_sign(rng, r, rec, road, pose_fn, cam, None, r.distance_m, r.max_tries, min_px)
        if placed is None:
            placed = _place_sign(rng, r, rec, road, pose_fn, cam, None, r.distance_m, r.max_tries, 8.0)
    if placed is None:
        raise SceneError(f"scene {seed}/{index}: no camera placement shows board of {rec.design_id} "
                         f"({rec.board_width_mm:.0f}×{rec.board_height_mm:.0f} mm) in {cfg.width}×{cfg.height}")
    main_st, pose, main_q = placed
    structures = [(rec, main_st, main_q)]
    if cfg.nuisances and rng.random() < r.second_sign_p and len(records) > 0:
        rec2 = _choose_record(rng, records)
        road2 = dict(road)
        second = _place_sign(rng, r, rec2, road2, pose_fn, cam, pose, (12.0, 110.0), 12, max(12.0, 0.5 * min_px))
        if second is not None:
            q2 = second[2]
            if not _overlap_boards(q2, main_q):
                structures.append((rec2, second[0], q2))

    # signs: layouts and textures
    signs: list[SignInstance] = []
    next_id = 1
    object_parts: dict[int, str] = {}
    for k, (rk, st, q) in enumerate(structures):
        sizes = part_sizes(parts_rows, rk.road_class, rk.char_height_mm)
        fade = rng.uniform(*r.fade) if cfg.nuisances else 0.0
        pal = make_palette(rk.road_class, rng, r.colour_hue_jitter, r.colour_sv_jitter, fade)
        lay = make_layout(rk.board_width_mm, rk.board_height_mm, sizes, rng, r.text_condense, pal)
        sign = SignInstance(k, st, lay, sizes.sources, board_quad=q)
        width_px = max(np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[3]))
        height_px = max(np.linalg.norm(q[3] - q[0]), np.linalg.norm(q[2] - q[1]))
        s = min(max(1.5 * width_px / rk.board_width_mm, 1.5 * height_px / rk.board_height_mm, 0.02), 0.5,
                2048 / rk.board_width_mm)
        sign.texture, sign.labels = rasterize(lay, s, with_labels=debug)
        for pid in [f"s{k}-board"] + [f"s{k}-{c.part}-{c.index}" for c in st.cylinders if c.part in ("column", "arm")]:
            sign.ids[pid] = next_id
            object_parts[next_id] = pid
            next_id += 1
        signs.append(sign)

    # light
    sun_az = rng.uniform(0, 2 * math.pi)
    sun_el = math.radians(rng.uniform(*r.sun_elevation_deg))
    light_w = _light_dir(sun_az, sun_el)
    ambient = float(rng.uniform(*r.ambient))
    metal = _metal(rng)
    night = cfg.nuisances and rng.random() < r.night_p

    canvas = Canvas(cam)
    sky_kind = bg.sky(canvas, pose, rng)
    bg.ground(canvas, pose, rng, road)
    # (depth, kind, fn): kind "clutter" | "sign" | "occluder"
    items: list[tuple[float, str, Any]] = [(d, "clutter", fn) for d, fn in bg.buildings(rng, road, pose)]
    for side in (-1, 1):
        if rng.random() < 0.5:
            x = (road["x_left"] - road["sidewalk"] * 0.75) if side < 0 else (road["x_right"] + road["sidewalk"] * 0.75)
            for yy in pose.C[1] + rng.uniform(6, 16) + np.arange(int(rng.integers(2, 7))) * rng.uniform(9, 16):
                items.append((float(np.hypot(x - pose.C[0], yy - pose.C[1])), "clutter", bg.tree(x, yy, rng)))
    if rng.random() < 0.7:
        items += [(d, "clutter", fn) for d, fn in bg.utility_poles_and_wires(rng, road, pose)]
    for _ in range(int(rng.integers(0, 5))):
        side = -1 if rng.random() < 0.5 else 1
        x = (road["x_left"] - rng.uniform(0.3, 1.5)) if side < 0 else (road["x_right"] + rng.uniform(0.3, 1.5))
        yy = pose.C[1] + rng.uniform(6, 90)
        items.append((float(np.hypot(x - pose.C[0], yy - pose.C[1])), "clutter", bg.pole_with_sign(x, yy, rng)))
    if cfg.nuisances:
        traps = np.random.default_rng([int(seed), int(index), 1])
        if traps.random() < r.near_signpost_p:
            items += [(d, "clutter", fn) for d, fn in bg.near_signposts(traps, road, pose)]
        if traps.random() < r.shop_board_p:
            items += [(d, "clutter", fn) for d, fn in bg.shop_boards(traps, road, pose)]
    if cfg.nuisances and rng.random() < r.back_sign_p:
        back = _back_facing_sign(rng, r, records, road, pose)
        if back is not None:
            items.append((back[0], "clutter", lambda c, p, b=back[1]: _draw_sign(c, b, p, light_w, ambient, metal, 1.0)))
    board_shade = float(np.clip(ambient + (1 - ambient) * (0.5 + 0.5 * max(0.0, float(np.dot(main_st.normal, light_w)))), 0.55, 1.1))
    for sign in signs:
        depth = float(np.linalg.norm(sign.structure.t_wb - pose.C))
        items.append((depth, "sign", lambda c, p, sign=sign: _draw_sign(c, sign, p, light_w, ambient, metal, board_shade)))
    occluder = None
    if cfg.nuisances and rng.random() < r.occluder_p:
        occluder = _occluder(rng, signs[0], pose)
        if occluder is not None:
            items.append((occluder[0], "occluder", occluder[1]))

    # how much of each part its own sign leaves visible (no clutter)
    own = Canvas(cam, ids_only=True)
    for sign in sorted(signs, key=lambda s_: -np.linalg.norm(s_.structure.t_wb - pose.C)):
        _draw_sign(own, sign, pose, light_w, ambient, metal, 1.0, draw_texture=False)
    own_counts = np.bincount(own.ids.ravel(), minlength=next_id)
    self_counts = {oid: int(own_counts[oid]) for oid in range(1, next_id)}

    base_img, base_ids = canvas.img.copy(), canvas.ids.copy()
    main_oid = signs[0].ids["s0-board"]
    main_depth = float(np.linalg.norm(main_st.t_wb - pose.C))

    def paint(selection) -> float:
        canvas.img[:] = base_img
        canvas.ids[:] = base_ids
        for _, _, fn in sorted(selection, key=lambda it: -it[0]):
            fn(canvas, pose)
        return float((canvas.ids == main_oid).sum()) / max(1, self_counts[main_oid])

    visible = paint(items)
    if visible < r.min_main_visible:  # clutter in front hides the main board: drop it, then the occluder
        items = [it for it in items if not (it[1] == "clutter" and it[0] < main_depth)]
        visible = paint(items)
        if visible < r.min_main_visible and occluder is not None:
            items = [it for it in items if it[1] != "occluder"]
            occluder = None
            visible = paint(items)
    final_counts = np.bincount(canvas.ids.ravel(), minlength=next_id)

    meta: dict[str, Any] = {"camera_model": model, "sky": sky_kind, "design_ids": [s_[0].design_id for s_ in structures],
                            "templates": [s_.layout.template for s_ in signs], "occluder": occluder is not None}
    if cfg.nuisances:
        img = _post(canvas.img, rng, r, canvas.ids, [s_.ids[f"s{s_.key}-board"] for s_ in signs], signs, night, meta)
        quality = int(rng.integers(r.jpeg_quality[0], r.jpeg_quality[1] + 1))
    else:
        img = canvas.img.copy()
        quality = 95
    meta["jpeg_quality"] = quality
    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_OPTIMIZE, 0,
                                         cv2.IMWRITE_JPEG_PROGRESSIVE, 0])
    if not ok:
        raise SceneError(f"scene {seed}/{index}: JPEG encoding failed")

    ann, truth, truth_parts = _annotate(stem, signs, pose, cam, cam_h, model, self_counts, final_counts, canvas.ids)
    meta["render_s"] = round(time.perf_counter() - t0, 4)
    return SceneResult(img, enc.tobytes(), ann, truth, truth_parts, meta,
                       ids=canvas.ids if debug else None, object_parts=object_parts if debug else None,
                       signs=signs if debug else None)


def _back_facing_sign(rng: np.random.Generator, r: SceneRanges, records: list[DesignRecord], road: dict,
                      pose: Pose) -> tuple[float, SignInstance] | None:
    """A structure for the opposite direction, seen from behind (grey back, not annotated)."""
    rec = _choose_record(rng, records)
    bx, mirrored, _ = _board_anchor(rng, r, rec, road)
    x = (road["x_left"] + road["x_right"]) - bx  # mirror across the road centre
    y = pose.C[1] + rng.uniform(15, 80)
    st = build_structure(rec, x, y, math.pi + math.radians(rng.uniform(-20, 20)), not mirrored)
    if np.dot(st.normal, pose.C - st.t_wb) >= 0:
        return None
    return float(np.linalg.norm(st.t_wb - pose.C)), SignInstance(-1, st, None, {})  # type: ignore[arg-type]


def _overlap_boards(a: np.ndarray, b: np.ndarray) -> bool:
    ax1, ay1, ax2, ay2 = a[:, 0].min(), a[:, 1].min(), a[:, 0].max(), a[:, 1].max()
    bx1, by1, bx2, by2 = b[:, 0].min(), b[:, 1].min(), b[:, 0].max(), b[:, 1].max()
    return not (ax2 < bx1 or bx2 < ax1 or ay2 < by1 or by2 < ay1)


def _occluder(rng: np.random.Generator, sign: SignInstance, pose: Pose) -> bg.Drawable | None:
    """A tree or pole standing between the camera and part of the main sign."""
    st = sign.structure
    corners = st.board_points()
    target = corners[int(rng.integers(4))] * 0.6 + st.t_wb * 0.4
    f = rng.uniform(0.25, 0.7)
    p = pose.C + f * (target - pose.C)
    depth = float(np.linalg.norm(p - pose.C))
    if rng.random() < 0.6:
        tr = bg.tree(float(p[0]), float(p[1]), rng)
        # lift the crown to the ray height: draw a tree whose crown centre is at p[2]
        def draw(canvas: Canvas, pz: Pose, p=p) -> None:
            crown = np.random.default_rng(int(abs(p[0] * 1000 + p[1] * 7)) % (2 ** 31))
            r_ = crown.uniform(1.0, 2.2)
            offs = crown.normal(0, r_ * 0.4, (7, 3))
            base = np.array([60, 105, 65], float) * crown.uniform(0.7, 1.2)
            cyl = pz.to_camera(np.array([[p[0], p[1], 0.0], [p[0], p[1], p[2]]]))
            if cyl[0, 2] > 0.5:
                lc = np.array([0.0, 0.0, 1.0])
                canvas.cylinder(cyl[0], cyl[1], 0.15, (55, 65, 80), lc, 0.6, 0, strips=3)
            for o in offs:
                c = pz.to_camera((p + o)[None])[0]
                if c[2] < 0.5:
                    continue
                u = canvas.cam.fx * c[0] / c[2] + canvas.cam.cx
                v = canvas.cam.fy * c[1] / c[2] + canvas.cam.cy
                rp = canvas.cam.fx * r_ * 0.6 / c[2]
                ang = np.linspace(0, 2 * np.pi, 20, endpoint=False)
                jag = rp * (1 + 0.2 * np.sin(ang * 6 + o[0]))
                canvas.fill_px(np.column_stack([u + jag * np.cos(ang), v + 0.85 * jag * np.sin(ang)]),
                               np.clip(base * crown.uniform(0.7, 1.2), 0, 255), 0)
        del tr
        return depth, draw
    h = float(max(p[2] + 3.0, 9.0))
    def pole(canvas: Canvas, pz: Pose, p=p, h=h) -> None:
        q = pz.to_camera(np.array([[p[0], p[1], 0.0], [p[0], p[1], h]]))
        if q[0, 2] < 0.5:
            return
        canvas.cylinder(q[0], q[1], 0.16, (170, 172, 168), pz.R_cw @ np.array([0.3, -0.8, 0.5]) / 1.0, 0.55, 0, strips=4)
    return depth, pole


def _annotate(stem: str, signs: list[SignInstance], pose: Pose, cam: Camera, cam_h: float, model: str,
              self_counts: dict[int, int], final_counts: np.ndarray, ids: np.ndarray):
    image = f"{stem}.jpg"
    ann = ImageAnnotation(image, cam.width, cam.height)
    truth: list[dict[str, Any]] = []
    tparts: list[dict[str, Any]] = []
    for sign in signs:
        st = sign.structure
        rec = st.record
        sid = f"{stem}-s{sign.key}"
        bid = f"s{sign.key}-board"
        boid = sign.ids[bid]
        R_cb = pose.R_cw @ st.R_wb
        t_cb = pose.R_cw @ (st.t_wb - pose.C)
        rvec = cv2.Rodrigues(R_cb)[0].ravel()
        q = sign.board_quad
        n_self, n_fin = self_counts.get(boid, 0), int(final_counts[boid])
        occl = n_self > 0 and n_fin < 0.9 * n_self
        ann.parts.append(AnnotatedPart(bid, "board", q.copy(), "image", sid, None, occl,
                                       {"aspect": round(st.width / st.height, 6)}))
        tparts.append({"image": image, "sign_id": sid, "part_id": bid, "part": "board", "width_m": st.width,
                       "height_m": st.height, "stroke_m": None, "diameter_m": None, "length_m": None})
        arm = None
        for c in st.cylinders:
            if c.part not in ("column", "arm"):
                continue
            pid = f"s{sign.key}-{c.part}-{c.index}"
            oid = sign.ids[pid]
            n_self = self_counts.get(oid, 0)
            sil = sign.silhouettes.get(pid)
            if c.part == "arm" and arm is None:
                arm = c
            if sil is None or n_self == 0:
                continue
            clipped = clip_polygon_to_rect(order_corners(sil), cam.width, cam.height)
            if len(clipped) < 3:
                continue
            truncated = bool(np.any(sil[:, 0] < 0) or np.any(sil[:, 1] < 0) or np.any(sil[:, 0] > cam.width)
                             or np.any(sil[:, 1] > cam.height))
            quad = order_corners(enclosing_quad(clipped) if truncated else sil)
            if truncated:
                quad[:, 0] = np.clip(quad[:, 0], 0, cam.width)
                quad[:, 1] = np.clip(quad[:, 1], 0, cam.height)
            attrs = {"truncated": True} if truncated else {}
            occl = int(final_counts[oid]) < 0.9 * n_self
            ann.parts.append(AnnotatedPart(pid, c.part, quad, "image", sid, None, occl, attrs))
            tparts.append({"image": image, "sign_id": sid, "part_id": pid, "part": c.part, "width_m": None,
                           "height_m": None, "stroke_m": None, "diameter_m": 2 * c.radius, "length_m": c.length})
        # board parts
        H_img = cv2.getPerspectiveTransform(np.float32([[0, 0], [1, 0], [1, 1], [0, 1]]), np.float32(q))
        lay = sign.layout
        counters: dict[str, int] = {}
        for lp in lay.parts:
            k = counters.get(lp.part, 0)
            counters[lp.part] = k + 1
            pid = f"s{sign.key}-{lp.part}-{k}"
            u1, v1, u2, v2 = lp.box[0] / lay.width_mm, lp.box[1] / lay.height_mm, lp.box[2] / lay.width_mm, lp.box[3] / lay.height_mm
            uv = np.array([[u1, v1], [u2, v1], [u2, v2], [u1, v2]])
            occl = _board_part_occluded(uv, H_img, ids, boid)
            ann.parts.append(AnnotatedPart(pid, lp.part, uv, "board", sid, bid, occl, dict(lp.attributes)))
            tparts.append({"image": image, "sign_id": sid, "part_id": pid, "part": lp.part,
                           "width_m": lp.width_mm / 1000, "height_m": lp.height_mm / 1000,
                           "stroke_m": lp.stroke_mm / 1000 if lp.stroke_mm else None,
                           "diameter_m": None, "length_m": None})
        truth.append({
            "image": image, "sign_id": sid, "design_id": rec.design_id, "structure_type": rec.structure_type,
            "road_class": rec.road_class, "size_class": lay.sizes.size_class, "char_height_mm": rec.char_height_mm,
            "board_width_m": st.width, "board_height_m": st.height,
            "column_diameter_m": rec.column_diameter_mm / 1000, "column_height_m": rec.column_length_mm / 1000,
            "arm_diameter_m": (rec.arm_diameter_mm / 1000) if rec.arm_diameter_mm else None,
            "arm_length_m": (rec.arm_length_mm / 1000) if rec.arm_length_mm else None,
            "clearance_m": float(st.t_wb[2] - st.height / 2),  # boards are vertical: centre height − H/2
            "distance_m": float(np.linalg.norm(t_cb)),
            "image_width": cam.width, "image_height": cam.height,
            "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "camera_model": model,
            "camera_height_m": cam_h, "rvec": [float(v) for v in rvec], "tvec": [float(v) for v in t_cb],
            "board_quad": [float(v) for v in q.reshape(-1)],
            "template": lay.template, "part_sizes_source": ";".join(f"{k}={v}" for k, v in sorted(sign.sizes_source.items())),
        })
    return ann, truth, tparts


def _board_part_occluded(uv: np.ndarray, H_img: np.ndarray, ids: np.ndarray, boid: int) -> bool:
    px = cv2.perspectiveTransform(uv.reshape(1, -1, 2).astype(np.float64), H_img.astype(np.float64))[0]
    x1, y1 = max(0, int(math.floor(px[:, 0].min()))), max(0, int(math.floor(px[:, 1].min())))
    x2, y2 = min(ids.shape[1], int(math.ceil(px[:, 0].max()))), min(ids.shape[0], int(math.ceil(px[:, 1].max())))
    if x2 - x1 < 1 or y2 - y1 < 1:
        return False
    m = np.zeros((y2 - y1, x2 - x1), np.uint8)
    cv2.fillPoly(m, [np.round((px - 0.5 - (x1, y1)) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    n = int(m.sum())
    if n == 0:
        return False
    vis = int(((ids[y1:y2, x1:x2] == boid) & (m > 0)).sum())
    return vis < 0.9 * n
