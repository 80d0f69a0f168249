"""Pinhole camera, quads and homographies (numpy + OpenCV). Pure functions only."""

from .camera import Camera, DEFAULT_HFOV_DEG
from .quad import Quad, order_corners, quad_area, is_simple_quad, QuadError

__all__ = ["Camera", "DEFAULT_HFOV_DEG", "Quad", "order_corners", "quad_area", "is_simple_quad", "QuadError"]
