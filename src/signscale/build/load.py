"""Load one input image safely: size limits, formats, EXIF orientation, colour conversion.

Every problem raises :class:`ImageLoadError` with a short ``kind`` (the ``error`` column of
``failures.parquet``) and a readable message.
"""

from __future__ import annotations

import io
import re
import struct
import zlib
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


#: libjpeg-turbo's warnings that leave every pixel as the encoder wrote it: a bad ICC profile,
#: an unknown Adobe transform or JFIF revision, a thumbnail of the wrong size, and a few
#: extraneous bytes before a marker (:data:`_JPEG_EXTRANEOUS_MAX`). Any other warning means
#: lost pixel data (a premature end, a bad Huffman code, an unsupported marker in the scan,
#: missing restart markers): the decoder fills what it cannot decode with grey or noise.
_JPEG_HARMLESS = ("icc", "adobe", "jfif", "thumbnail")
#: "N extraneous bytes before marker 0xNN". A byte or two is an encoder's quirk; more before
#: the end marker is image data that no longer decodes as it was written (noise in the scan:
#: the decoder lost its place and finished the image early, garbage from there on).
_JPEG_EXTRANEOUS = re.compile(r"(\d+) extraneous bytes before marker", re.IGNORECASE)
_JPEG_EXTRANEOUS_MAX = 8


def _jpeg_damage(name: str, data: bytes) -> tuple[np.ndarray | None, ImageLoadError | None]:
    """simplejpeg's strict BGR decode of a JPEG: ``(bgr, None)``. When it refuses the data:
    ``(None, error)`` for a warning that means lost pixels (not :data:`_JPEG_HARMLESS`, and the
    lenient decode goes through): ``truncated`` when the file ends early, else ``corrupt``;
    ``(None, None)`` for a harmless warning, for data libjpeg cannot decode at all, and when
    simplejpeg is not installed: the other decoders then decode it or say why."""
    try:
        import simplejpeg
    except ImportError:
        return None, None
    try:
        return simplejpeg.decode_jpeg(data, colorspace="BGR", strict=True), None
    except (ValueError, RuntimeError) as exc:
        text = str(exc)
    low = text.lower()
    extra = _JPEG_EXTRANEOUS.search(text)
    if any(w in low for w in _JPEG_HARMLESS) or (extra is not None and int(extra.group(1)) <= _JPEG_EXTRANEOUS_MAX):
        return None, None
    try:
        simplejpeg.decode_jpeg(data, colorspace="BGR", strict=False)
    except (ValueError, RuntimeError):  # not a warning: libjpeg cannot decode it (PIL says why)
        return None, None
    if "premature end of jpeg file" in low:
        return None, ImageLoadError("truncated", f"{name}: JPEG file is truncated: it ends before its image data "
                                                 f"does (libjpeg: {text})")
    return None, ImageLoadError("corrupt", f"{name}: corrupt JPEG data, part of the image would be garbage "
                                           f"(libjpeg: {text})")


def _png_damage(name: str, data: bytes) -> ImageLoadError | None:
    """A ``corrupt`` error when a chunk of a PNG fails its CRC-32 (PIL does not check them when
    it decodes, and a damaged image-data chunk decodes to garbage rows), else None. A PNG that
    ends early is left to the decoder, which says ``truncated``."""
    pos, k, view = 8, 0, memoryview(data)
    while pos + 12 <= len(data):
        length, kind = struct.unpack_from(">I4s", data, pos)
        end = pos + 8 + length
        if end + 4 > len(data):
            return None
        if zlib.crc32(view[pos + 4:end]) != struct.unpack_from(">I", data, end)[0]:
            label = kind.decode("latin-1") if kind.isalpha() else repr(kind)
            return ImageLoadError("corrupt", f"{name}: corrupt PNG data: chunk {k} ({label}) fails its CRC check")
        if kind == b"IEND":
            return None
        pos, k = end + 4, k + 1
    return None


#: EXIF orientation → the array operation of PIL's ``ImageOps.exif_transpose`` on an H × W × 3
#: image: flips and turns, pixel for pixel (2 mirror, 3 turn 180°, 4 flip, 5 transpose, 6 turn
#: 90° clockwise, 7 transverse, 8 turn 90° counter-clockwise).
_ORIENT = {
    2: lambda a: a[:, ::-1],
    3: lambda a: a[::-1, ::-1],
    4: lambda a: a[::-1],
    5: lambda a: a.transpose(1, 0, 2),
    6: lambda a: a.transpose(1, 0, 2)[:, ::-1],
    7: lambda a: a[::-1, ::-1].transpose(1, 0, 2),
    8: lambda a: a.transpose(1, 0, 2)[::-1],
}


def _decode_plain_jpeg(img, data: bytes, name: str = "<image>") -> np.ndarray | None:
    """A fast decode of an 8-bit RGB or grey JPEG straight to BGR (no RGB copy, no
    conversion), its EXIF orientation applied, or None for anything else, or when it cannot be
    decoded cleanly (PIL's path then decodes it or says why).

    simplejpeg first: libjpeg-turbo's defaults (accurate DCT, fancy upsampling) called without
    OpenCV's codec layer, about half of ``cv2.imdecode``'s CPU time on a 1280 × 720 photo
    (the bundled samples decoded alternately in one process: 2.3 against 4.6 ms per image with
    the hash) with the same pixels; ``strict`` refuses any data that libjpeg-turbo only warns
    about. Where the warning means lost pixels (:func:`_jpeg_damage`) the image is refused;
    otherwise OpenCV's decode (upright images). The EXIF orientation is PIL's flips and turns
    (:data:`_ORIENT`). Every path is checked against PIL's pixels in the tests.

    Raises:
        ImageLoadError: ``truncated`` / ``corrupt`` (:func:`_jpeg_damage`).
    """
    if img.format != "JPEG" or img.mode not in ("RGB", "L"):
        return None
    try:
        orientation = img.getexif().get(0x0112, 1)
    except Exception:
        return None
    if orientation not in range(1, 9):  # PIL's exif_transpose leaves other values as they are
        orientation = 1
    bgr, damage = _jpeg_damage(name, data)
    if damage is not None:
        raise damage
    if bgr is None:
        if orientation != 1:
            return None
        import cv2

        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None or bgr.shape[:2] != (img.height, img.width) or bgr.ndim != 3:
        return None
    return bgr if orientation == 1 else np.ascontiguousarray(_ORIENT[orientation](bgr))


def decode_image(data: bytes, name: str = "<image>") -> LoadedImage:
    """Decode image bytes to BGR uint8 with EXIF orientation applied.

    Handles JPEG/PNG/TIFF/WebP/BMP/GIF (first frame), 16-bit, grayscale, RGBA, CMYK.

    Raises:
        ImageLoadError: kinds ``empty``, ``too_large``, ``too_small``, ``not_an_image``,
            ``truncated``, ``corrupt`` (a JPEG whose decoder warns of lost pixel data, a PNG
            chunk failing its CRC), ``decode_error``.
    """
    import cv2
    from PIL import Image, ImageOps, UnidentifiedImageError

    if not data:
        raise ImageLoadError("empty", f"{name}: file is empty (0 bytes)")
    if len(data) > MAX_BYTES:
        # the build reads at most MAX_BYTES + 1 bytes of a file: say what is known, not that count
        raise ImageLoadError("too_large", f"{name}: file is larger than the {MAX_BYTES // (1 << 20)} MiB limit "
                                          f"({MAX_BYTES} bytes)")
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
    if img.format == "PNG":
        damage = _png_damage(name, data)
        if damage is not None:
            raise damage
    fast = _decode_plain_jpeg(img, data, name)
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
