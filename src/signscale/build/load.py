"""Load one input image safely: size limits, formats, EXIF orientation, colour conversion.

Every problem raises :class:`ImageLoadError` with a short ``kind`` (the ``error`` column of
``failures.parquet``) and a readable message.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Largest image accepted (pixels). 20000×20000 (400 MP) is refused before decoding.
MAX_PIXELS = 120_000_000
#: Smallest side accepted (pixels): below this no sign part can be measured.
MIN_SIDE = 32
#: Largest file accepted (bytes).
MAX_BYTES = 256 * 1024 * 1024


class ImageLoadError(Exception):
    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass
class LoadedImage:
    bgr: np.ndarray  # H×W×3 uint8, EXIF orientation applied
    exif: dict[str, Any] = field(default_factory=dict)  # selected tags (FocalLengthIn35mmFilm, GPS, ...)

    @property
    def width(self) -> int:
        return int(self.bgr.shape[1])

    @property
    def height(self) -> int:
        return int(self.bgr.shape[0])


_EXIF_TAGS = {0x920A: "FocalLength", 0xA405: "FocalLengthIn35mmFilm", 0x010F: "Make", 0x0110: "Model"}


def _exif(img) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        ex = img.getexif()
    except Exception:  # corrupt EXIF must not fail the image
        return out
    if not ex:
        return out
    try:
        sub = ex.get_ifd(0x8769)  # Exif IFD
    except Exception:
        sub = {}
    for tag, name in _EXIF_TAGS.items():
        v = sub.get(tag, ex.get(tag))
        if v is not None:
            try:
                out[name] = float(v) if name.startswith("Focal") else str(v).strip("\x00 ")
            except (TypeError, ValueError):
                pass
    try:
        gps = ex.get_ifd(0x8825)
    except Exception:
        gps = {}
    if gps:
        out["GPS"] = {int(k): v for k, v in gps.items()}
    return out


def _kind(exc: Exception) -> str:
    text = str(exc).lower()
    return "truncated" if any(w in text for w in ("truncated", "broken", "premature")) else "decode_error"


def _decode_plain_jpeg(img, data: bytes) -> np.ndarray | None:
    """A fast decode of an upright 8-bit RGB or grey JPEG straight to BGR (no RGB copy, no
    conversion), or None for anything else, or when it cannot be decoded cleanly (truncated
    data: PIL's path then says why).

    simplejpeg first: libjpeg-turbo's defaults (accurate DCT, fancy upsampling) called without
    OpenCV's codec layer, about half of ``cv2.imdecode``'s CPU time on a 1280 × 720 photo
    (the bundled samples decoded alternately in one process: 2.3 against 4.6 ms per image with
    the hash) with the same pixels; ``strict`` refuses any
    data that libjpeg-turbo only warns about. Then OpenCV's decode. Both are checked against
    PIL's pixels in the tests.
    """
    if img.format != "JPEG" or img.mode not in ("RGB", "L"):
        return None
    try:
        if img.getexif().get(0x0112, 1) != 1:  # EXIF orientation: PIL's path turns the image
            return None
    except Exception:
        return None
    bgr = _simplejpeg_bgr(data)
    if bgr is None:
        import cv2

        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None or bgr.shape[:2] != (img.height, img.width) or bgr.ndim != 3:
        return None
    return bgr


def _simplejpeg_bgr(data: bytes) -> np.ndarray | None:
    """simplejpeg's strict BGR decode, or None when it refuses the data (or is not installed)."""
    try:
        import simplejpeg
    except ImportError:
        return None
    try:
        return simplejpeg.decode_jpeg(data, colorspace="BGR", strict=True)
    except (ValueError, RuntimeError):
        return None


def decode_image(data: bytes, name: str = "<image>") -> LoadedImage:
    """Decode image bytes to BGR uint8 with EXIF orientation applied.

    Handles JPEG/PNG/TIFF/WebP/BMP/GIF (first frame), 16-bit, grayscale, RGBA, CMYK.

    Raises:
        ImageLoadError: kinds ``empty``, ``too_large``, ``too_small``, ``not_an_image``,
            ``truncated``, ``decode_error``.
    """
    import cv2
    from PIL import Image, ImageOps, UnidentifiedImageError

    if not data:
        raise ImageLoadError("empty", f"{name}: file is empty (0 bytes)")
    if len(data) > MAX_BYTES:
        raise ImageLoadError("too_large", f"{name}: file is {len(data)} bytes (limit {MAX_BYTES})")
    Image.MAX_IMAGE_PIXELS = None  # we check ourselves, before decoding
    try:
        img = Image.open(io.BytesIO(data))
    except (UnidentifiedImageError, ImportError):
        # ImportError: Ultralytics (once imported in this process, e.g. by a training in `serve`)
        # patches Image.open to load a HEIF plugin on unidentified files; without pi-heif that
        # raises ModuleNotFoundError instead of UnidentifiedImageError.
        raise ImageLoadError("not_an_image", f"{name}: not a recognised image format") from None
    except Exception as exc:
        raise ImageLoadError(_kind(exc), f"{name}: cannot open image: {exc}") from None
    w, h = img.size
    if w * h > MAX_PIXELS:
        raise ImageLoadError("too_large", f"{name}: {w}x{h} px exceeds the {MAX_PIXELS // 1_000_000} MP limit")
    if min(w, h) < MIN_SIDE:
        raise ImageLoadError("too_small", f"{name}: {w}x{h} px is below the {MIN_SIDE} px minimum side")
    exif = _exif(img)
    fast = _decode_plain_jpeg(img, data)
    if fast is not None:
        return LoadedImage(bgr=fast, exif=exif)
    try:
        img.load()
        ImageOps.exif_transpose(img, in_place=True)  # no copy when there is nothing to turn
    except Exception as exc:
        raise ImageLoadError(_kind(exc), f"{name}: {exc}") from None
    try:
        if img.mode in ("I;16", "I;16B", "I;16L", "I"):
            rgb = _gray_to_rgb8(np.asarray(img))
        else:
            if img.mode != "RGB":
                img = img.convert("RGB")  # L, LA, P, RGBA (alpha dropped), CMYK, YCbCr...
            rgb = np.asarray(img, dtype=np.uint8)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ImageLoadError("decode_error", f"{name}: unexpected decoded shape {rgb.shape}")
        bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)  # ~30x faster than a reversed-axis copy
    except MemoryError:
        raise ImageLoadError("too_large", f"{name}: out of memory converting its {w}x{h} px") from None
    return LoadedImage(bgr=bgr, exif=exif)


#: pixels per piece of the 16-/32-bit grey conversion: its float64 intermediate stays ≈ 32 MB
_GRAY_PIECE_PX = 1 << 22


def _gray_to_rgb8(arr: np.ndarray) -> np.ndarray:
    """A 16- or 32-bit grey image as RGB uint8: scaled by its maximum (when above 255),
    truncated, in pieces of rows, so a 100 MP image never needs its float64 copy at once
    (800 MB); each piece's values are those of the whole array's conversion."""
    hi = arr.max() if arr.size else 1.0
    scale = float(hi) if hi > 255 else 255.0
    out = np.empty(arr.shape + (3,), np.uint8)
    step = max(1, _GRAY_PIECE_PX // max(1, arr.shape[1] if arr.ndim > 1 else 1))
    for i in range(0, arr.shape[0], step):
        piece = np.clip(arr[i:i + step] / scale * 255.0, 0, 255).astype(np.uint8)
        out[i:i + step] = piece[..., None]
    return out
