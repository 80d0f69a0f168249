"""The rectified photo of the board, as the texture of the asset's board front.

:func:`board_texture` warps the board quad of the photo to a fronto-parallel image whose
sides are powers of two (any WebGL 1 viewer can mipmap it); the whole texture is mapped
onto the board's front face, so its aspect ratio need not equal the board's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry.quad import is_simple_quad, quad_area


class TextureError(ValueError):
    """The board texture cannot be made (bad image, bad quad)."""


def _pow2_at_most(n: float, cap: int) -> int:
    p = 16
    while p * 2 <= min(n, cap):
        p *= 2
    return p


def board_texture(image: np.ndarray, quad: Any, size: Any = None, *, channels: str = "bgr",
                  max_px: int = 1024) -> np.ndarray:
    """Rectify the board of ``image`` into an RGB texture.

    Args:
        image: H × W × 3 (or × 4, or H × W grey) uint8 photo.
        quad: the board's 4 corners in image pixels, TL, TR, BR, BL (any (4, 2)-shaped
            sequence or 8 numbers).
        size: the board's (width, height) in metres, or an object with ``board_width`` /
            ``board_height`` (a :class:`~signscale.assemble.spec.StructureSpec`); sets the
            texture's aspect. ``None``: the aspect of the quad's mean side lengths.
        channels: channel order of ``image``: ``bgr`` (OpenCV, the pipeline's images) or ``rgb``.
        max_px: upper bound of the texture's long side (a power of two is used).

    Returns:
        (th, tw, 3) uint8 RGB, both sides powers of two in [16, max_px], row 0 = board top.

    Raises:
        TextureError: for an unusable image or quad.
    """
    import cv2

    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] < 2 or img.shape[1] < 2:
        raise TextureError(f"image must be H x W x 3/4 (or H x W), got shape {img.shape}")
    if img.dtype != np.uint8:
        raise TextureError(f"image must be uint8, got {img.dtype}")
    if channels not in ("bgr", "rgb"):
        raise TextureError(f"channels must be 'bgr' or 'rgb', got {channels!r}")
    img = img[:, :, :3]
    try:
        q = np.asarray(quad, dtype=float).reshape(4, 2)
    except (TypeError, ValueError):
        raise TextureError(f"board quad must be 4 (x, y) corners, got {quad!r}") from None
    if not np.all(np.isfinite(q)):
        raise TextureError("board quad has non-finite corners")
    if not is_simple_quad(q) or abs(quad_area(q)) < 4.0:
        raise TextureError(f"board quad {q.round(1).tolist()} is self-intersecting or degenerate")
    top = np.linalg.norm(q[1] - q[0])
    bottom = np.linalg.norm(q[2] - q[3])
    left = np.linalg.norm(q[3] - q[0])
    right = np.linalg.norm(q[2] - q[1])
    px_w, px_h = (top + bottom) / 2, (left + right) / 2
    if size is None:
        aspect = px_w / px_h
    else:
        w, h = (size.board_width, size.board_height) if hasattr(size, "board_width") else size
        if not (w > 0 and h > 0):
            raise TextureError(f"board size must be positive, got {w!r} x {h!r}")
        aspect = float(w) / float(h)
    if max_px < 16:
        raise TextureError(f"max_px must be >= 16, got {max_px}")
    # long side: the power of two not above the quad's own resolution (no blind upsampling)
    if aspect >= 1:
        tw = _pow2_at_most(max(px_w, 16), max_px)
        th = _pow2_at_most(max(tw / aspect * 1.414, 16), max_px)  # nearest power of two in log scale
    else:
        th = _pow2_at_most(max(px_h, 16), max_px)
        tw = _pow2_at_most(max(th * aspect * 1.414, 16), max_px)
    dst = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], dtype=np.float32)
    m = cv2.getPerspectiveTransform(q.astype(np.float32), dst)
    out = cv2.warpPerspective(np.ascontiguousarray(img), m, (tw, th), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
    if channels == "bgr":
        out = out[:, :, ::-1]
    return np.ascontiguousarray(out)
