"""Exact synthetic sign scenes for the sizing tests (no renderer: cv2.projectPoints only).

``make_scene`` places the structure of a design record in the board plane (board object frame
of :mod:`signscale.geometry.pnp`: origin at the board centre, x right, y down, metres), puts
the camera at a known pose and projects the board corners, the column silhouette and the arms;
reference parts are given in the board frame with exactly their catalog sizes (general roads:
shield 4/3 H square, text line H high; expressway: shield H, text H), like the synthetic data
generator's conventions.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from signscale.catalogs import load_design_catalog, load_parts_catalog
from signscale.geometry.camera import Camera
from signscale.size.model import Observation, SignObservation

CAM = Camera(1266.417, 1266.417, 816.267, 491.507, 1600, 900, "truth")


@pytest.fixture(scope="session")
def parts_catalog():
    return load_parts_catalog()


@pytest.fixture(scope="session")
def design_catalog():
    return load_design_catalog()


def rot(yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
    """Board → camera rotation: board turned by yaw about the vertical, camera pitched up by pitch."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    # camera pitched up by p: world points appear rotated down → rotation about x by +p
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    return rx @ ry


def project(pts_board: np.ndarray, R: np.ndarray, t: np.ndarray, cam: Camera = CAM) -> np.ndarray:
    rvec = cv2.Rodrigues(R)[0]
    px, _ = cv2.projectPoints(np.asarray(pts_board, float).reshape(-1, 3), rvec, t.reshape(3, 1), cam.K, None)
    return px.reshape(-1, 2)


def cylinder_silhouette(xc, y_top, y_bottom, d, R, t, cam: Camera = CAM) -> np.ndarray:
    """Image quad TL, TR, BR, BL of a vertical cylinder (axis x = xc in the board plane) seen by ``cam``."""
    out = []
    for y in (y_top, y_bottom):
        p = R @ np.array([xc, y, 0.0]) + t
        axis = R[:, 1]
        side = np.cross(axis, p)
        side = side / np.linalg.norm(side) * d / 2
        out.append((p - side, p + side))
    pts = np.array([out[0][0], out[0][1], out[1][1], out[1][0]])
    px = cam.project(pts)
    if px[1, 0] < px[0, 0]:
        px = px[[1, 0, 3, 2]]
    return px


def make_scene(rec, *, distance=30.0, lateral=-3.0, cam_h=1.5, yaw=15.0, pitch=3.0, refs=("route_shield", "text_line"),
               with_column=True, with_arms=True, cam: Camera = CAM, sign_id="s0"):
    """A SignObservation of design record ``rec`` and the truth (W, H, distance m, R, t)."""
    W, H = rec.board_width_m, rec.board_height_m
    R = rot(yaw, pitch)
    # board centre height above camera (y down in the camera frame); pitch rotates the scene
    centre_world = np.array([lateral, -(rec.clearance_m + H / 2 - cam_h), 0.0])
    centre_world[2] = math.sqrt(max(distance ** 2 - centre_world[0] ** 2 - centre_world[1] ** 2, 1.0))
    rx = rot(0.0, pitch)
    t = rx @ centre_world
    corners = np.array([[-W / 2, -H / 2, 0], [W / 2, -H / 2, 0], [W / 2, H / 2, 0], [-W / 2, H / 2, 0]])
    quad = project(corners, R, t, cam)
    Hc = rec.char_height_mm / 1000.0
    general = rec.road_class == "general"
    parts = []
    if "route_shield" in refs:
        s = (4 / 3 if general else 1.0) * Hc
        u0, v0 = 0.08, 0.1
        parts.append(Observation("route_shield", [[u0, v0], [u0 + s / W, v0], [u0 + s / W, v0 + s / H], [u0, v0 + s / H]],
                                 "board", source="annotated", part_id=f"{sign_id}-shield"))
    if "text_line" in refs:
        u0, v0, wl = 0.4, 0.55, 0.5
        parts.append(Observation("text_line", [[u0, v0], [u0 + wl, v0], [u0 + wl, v0 + Hc / H], [u0, v0 + Hc / H]],
                                 "board", source="annotated", part_id=f"{sign_id}-text"))
    if "text_line2" in refs:
        u0, v0, wl = 0.4, 0.2, 0.4
        parts.append(Observation("text_line", [[u0, v0], [u0 + wl, v0], [u0 + wl, v0 + Hc / H], [u0, v0 + Hc / H]],
                                 "board", source="annotated", part_id=f"{sign_id}-text2"))
    if with_column:
        d = rec.column_diameter_m
        if rec.structure_type == "roadside" and rec.column_count == 1:
            xc = 0.0
        elif rec.structure_type == "gantry" or rec.column_count == 2:
            xc = -(rec.column_spacing_m if hasattr(rec, "column_spacing_m") else rec.column_spacing_mm / 1000) / 2
        else:
            xc = -W / 2 - rec.edge_to_column_mm / 1000.0
        y_road = H / 2 + rec.clearance_m
        y_top = y_road - rec.column_length_m
        parts.append(Observation("column", cylinder_silhouette(xc, y_top, y_road, d, R, t, cam), "image",
                                 source="annotated", part_id=f"{sign_id}-column"))
    obs = SignObservation(sign_id, Observation("board", quad, "image", source="annotated", part_id=f"{sign_id}-board"),
                          parts, cam.width, cam.height)
    return obs, {"W": W, "H": H, "distance": float(np.linalg.norm(t)), "R": R, "t": t}
