"""Validation of an annotation set: every item checked, invalid items listed and excluded.

:func:`validate_set` checks, per image:

* the image path (untrusted: resolved with :func:`signscale.workspace.safe_join`; ``../`` and
  absolute paths are refused as ``unsafe_path``), that the file exists (``image_missing``), and
  that it decodes as a supported image of at least 10×10 px (``image_unreadable``); the
  annotated width/height must equal the (EXIF-corrected) image size (``image_size_mismatch``);
  an image listed twice is ``duplicate_image``. An invalid image excludes all its parts (one
  issue for the image).

and per part, reporting the first failing check:

* ``unknown_class`` — class not in :data:`signscale.vocab.PART_CLASSES`;
* ``bad_frame`` — frame not ``image``/``board``, or a scene part (board, column, arm) in the
  board frame;
* ``duplicate_id`` — a part id used earlier in the same image;
* ``vertex_count`` — not exactly 4 vertices;
* ``non_finite`` — NaN or infinite coordinates;
* ``out_of_bounds`` — a vertex outside the image by more than ``bounds_tol`` × the image
  width/height (board frame: outside [0, 1] by more than ``board_tol``);
* ``self_intersecting`` / ``zero_area`` / ``non_convex`` — the quad (in the polygon's own
  vertex order) crosses itself, has (near) zero area, or is not convex (no perspective view of a
  rectangle is);
* ``bad_attribute`` — a board whose ``aspect`` attribute is not a positive number;
* ``board_missing`` — a board-frame part whose ``board`` is absent, not a board, or invalid;
  an image-frame board-stage part that lies in no (valid) board.

Valid parts get canonical corner order TL, TR, BR, BL and missing sign/board ids filled by
:func:`signscale.annotate.grouping.assign_groups`.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from ..hashing import sha256_file
from .. import vocab
from ..geometry.quad import is_simple_quad, order_corners, quad_area
from ..workspace import PathEscapeError, safe_join
from .common import Issue
from .frames import FrameError, attribute_aspect
from .grouping import assign_groups
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

#: Image formats (PIL names) accepted; the same set Ultralytics trains on, minus exotic ones.
IMAGE_FORMATS = {"JPEG", "PNG", "BMP", "TIFF", "WEBP", "MPO"}
MIN_IMAGE_SIDE = 10  # Ultralytics refuses images with a side < 10 px
_UPLOAD_PREFIX = re.compile(r"^[0-9a-f]{8}-(.+)$")


class ImageError(ValueError):
    """An image file cannot be used (message says why)."""


@dataclass
class ImageInfo:
    """A checked image file.

    Attributes:
        name: the image name as annotated (POSIX separators).
        path: the resolved file.
        sha256: hex digest of the file bytes (drives the train/val/test split).
        width, height: pixel size after EXIF orientation (what Ultralytics and OpenCV see).
        format: PIL format name (``JPEG``, ``PNG``...).
        jpeg_trailing: a JPEG that does not end with the end-of-image marker (Ultralytics would
            rewrite it; dataset writers re-encode such files instead of linking them).
    """

    name: str
    path: Path
    sha256: str
    width: int
    height: int
    format: str
    jpeg_trailing: bool = False


@dataclass
class ValidationResult:
    """Valid items, the issues of invalid ones, and the checked image files (by image name)."""

    valid: AnnotationSet
    issues: list[Issue] = field(default_factory=list)
    images: dict[str, ImageInfo] = field(default_factory=dict)
    file: str = ""


def inspect_image(path: Path) -> tuple[int, int, str, bool]:
    """Decode ``path`` fully and return (width, height, format, jpeg_trailing).

    Raises:
        ImageError: not decodable, unsupported format, too small, or a decompression bomb.
    """
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                fmt = im.format or "?"
                if fmt not in IMAGE_FORMATS:
                    raise ImageError(f"unsupported image format {fmt} (supported: {', '.join(sorted(IMAGE_FORMATS))})")
                if getattr(im, "n_frames", 1) > 1 and fmt != "MPO":
                    raise ImageError(f"multi-frame {fmt} image")
                w, h = im.size
                orientation = im.getexif().get(0x0112)
                im.load()
    except ImageError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise ImageError(f"image too large: {exc}") from None
    except ImportError:  # Ultralytics' Image.open patch (HEIF fallback) without pi-heif, on an unidentified file
        raise ImageError("cannot decode: not a recognised image format") from None
    except Exception as exc:  # PIL raises many types for corrupt files
        raise ImageError(f"cannot decode: {exc}") from None
    if orientation in (5, 6, 7, 8):
        w, h = h, w
    if min(w, h) < MIN_IMAGE_SIDE:
        raise ImageError(f"image is {w}×{h} px; both sides must be at least {MIN_IMAGE_SIDE} px")
    trailing = False
    if fmt in ("JPEG", "MPO"):
        with open(path, "rb") as fh:
            fh.seek(-2, 2)
            trailing = fh.read() != b"\xff\xd9"
    return int(w), int(h), fmt, trailing



def _tidy(name: str) -> str:
    """``name`` without ``.`` components and repeated slashes (``./a.jpg``, ``sub//a.jpg``): the
    lexical clean-ups that name the same file whatever links lie on the way (``..`` does not:
    ``lnk/..`` is the parent of where a link points)."""
    parts = [p for p in name.split("/") if p not in ("", ".")]
    return ("/" if name.startswith("/") else "") + "/".join(parts)


def resolve_image(root: Path, name: str) -> tuple[Path, str]:
    """The file of image ``name`` under ``root``, and the name it was found under.

    Looks at ``root/name``, then ``root/images/name`` (dataset folders), then, for Label Studio
    upload names ``<8 hex>-<file>``, at ``<file>`` in both places (the returned name is then
    ``<file>``). A name with ``..`` is resolved with the links on its way (``../images/a.jpg``
    beside the root, ``lnk/../../a.jpg``) and returned as the file's path in the folder it was
    found in, so it is written under a name inside the dataset.

    Raises:
        PathEscapeError: ``name`` is absolute or escapes ``root``.
        FileNotFoundError: no regular file found.
    """
    root = Path(root)
    sub = root / "images"
    names = [name]
    m = _UPLOAD_PREFIX.match(PurePosixPath(name).name)
    if m:
        names.append(str(PurePosixPath(name).with_name(m.group(1))))
    first = safe_join(root, name)
    for n in names:
        for base in (root, sub):
            if base is sub and not sub.is_dir():
                continue
            c = safe_join(base, n)
            if c.is_file():
                if ".." in n.split("/"):
                    n = Path(os.path.relpath(c, base.resolve())).as_posix()
                return c, n
    if first.exists():
        raise FileNotFoundError(f"{first} is not a regular file")
    raise FileNotFoundError(f"not found under {root}")


def _convex(q: np.ndarray) -> bool:
    e = np.roll(q, -1, axis=0) - q
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    scale = float(np.abs(e).max()) ** 2
    return bool(np.all(cross > 1e-9 * scale) or np.all(cross < -1e-9 * scale))


def check_part(p: AnnotatedPart, width: int, height: int, *, bounds_tol: float = 0.005,
               board_tol: float = 0.01) -> tuple[str, str] | np.ndarray:
    """Geometry and class checks of one part (no relations to other parts).

    Returns:
        the canonical (4, 2) quad when valid, else ``(error, message)``.
    """
    if p.part not in vocab.PART_CLASSES:
        return "unknown_class", (f"class {p.part!r} is not a signscale part class (known: "
                                 f"{', '.join(vocab.PART_CLASSES)}); map it with --label-map")
    if p.frame not in vocab.FRAMES:
        return "bad_frame", f"frame {p.frame!r} is not one of {', '.join(vocab.FRAMES)}"
    if p.frame == "board" and p.part not in vocab.BOARD_PARTS:
        return "bad_frame", f"a {p.part} cannot be in the board frame (only {', '.join(vocab.BOARD_PARTS)})"
    q = np.asarray(p.quad, dtype=float)
    if q.ndim != 2 or q.shape[1] != 2 or len(q) != 4:
        n = len(q) if q.ndim == 2 else q.size
        return "vertex_count", f"a quad needs exactly 4 vertices, got {n}"
    if not np.all(np.isfinite(q)):
        return "non_finite", "quad has NaN or infinite coordinates"
    if p.frame == "image":
        tx, ty = bounds_tol * width, bounds_tol * height
        bad = (q[:, 0] < -tx) | (q[:, 0] > width + tx) | (q[:, 1] < -ty) | (q[:, 1] > height + ty)
        if bad.any():
            x, y = q[int(np.argmax(bad))]
            return "out_of_bounds", (f"vertex ({x:.1f}, {y:.1f}) is outside the {width}×{height} image "
                                     f"(tolerance {bounds_tol:.1%})")
    else:
        bad = np.any((q < -board_tol) | (q > 1 + board_tol), axis=1)
        if bad.any():
            return "out_of_bounds", f"board-frame vertex outside [0, 1] (tolerance {board_tol}): {q.round(4).tolist()}"
    area_min = 1e-8 if p.frame == "board" else 0.5
    if abs(quad_area(q)) < area_min and is_simple_quad(q):
        return "zero_area", f"quad has zero area ({abs(quad_area(q)):.3g})"
    if not is_simple_quad(q):
        return "self_intersecting", "quad is self-intersecting (vertices out of order?)"
    q = order_corners(q)
    if abs(quad_area(q)) < area_min:
        return "zero_area", f"quad has zero area ({abs(quad_area(q)):.3g})"
    if not _convex(q):
        return "non_convex", "quad is not convex (or has three collinear corners)"
    if p.part == "board":
        try:
            attribute_aspect(p.attributes)
        except FrameError as exc:
            return "bad_attribute", str(exc)
    return q


def validate_set(aset: AnnotationSet, images_root: str | Path | None = None, *, file: str = "",
                 bounds_tol: float = 0.005, board_tol: float = 0.01) -> ValidationResult:
    """Check every image and part of ``aset``; see the module docstring for the checks.

    Args:
        aset: parsed annotations (not modified).
        images_root: folder the image names are relative to; None skips the image-file checks
            (then every image needs a positive width and height in the annotation).
        file: the annotation file name recorded in issues.
        bounds_tol: allowed overshoot outside the image, as a fraction of width/height (keep
            below 0.01: Ultralytics refuses normalised coordinates beyond 1.01).
        board_tol: allowed overshoot outside [0, 1] of board-frame coordinates.

    Returns:
        a :class:`ValidationResult` whose ``valid`` set holds copies of the valid parts (canonical
        corner order, groups assigned) for the valid images.
    """
    root = Path(images_root) if images_root is not None else None
    out = AnnotationSet(source_format=aset.source_format, meta=dict(aset.meta))
    res = ValidationResult(out, file=file)
    seen_images: set[str] = set()
    seen_files: dict[Path, str] = {}  # the file found → the image name that took it
    for im in aset.images:
        given = shown = name = str(im.image).replace("\\", "/")
        # issues name the image as given until its file is found, then by the name it is kept under
        issue = lambda err, msg, pid=None: res.issues.append(Issue(file, shown, pid, err, msg))  # noqa: E731
        if not name:
            issue("image_missing", "image entry without a file name")
            continue
        name = _tidy(name)  # ./a.jpg and sub//a.jpg are a.jpg; a name with .. is resolved by its file
        if name in seen_images:
            issue("duplicate_image", f"image {name!r} is annotated more than once; only the first entry is kept")
            continue
        seen_images.add(name)
        width, height = int(im.width or 0), int(im.height or 0)
        if root is not None:
            try:
                path, found_as = resolve_image(root, name)
            except PathEscapeError as exc:
                issue("unsafe_path", f"image path refused: {exc}")
                continue
            except (FileNotFoundError, OSError, RuntimeError) as exc:
                issue("image_missing", f"image {name!r}: {exc}")
                continue
            try:
                w, h, fmt, trailing = inspect_image(path)
                digest = sha256_file(path)
            except ImageError as exc:
                issue("image_unreadable", f"image {name!r}: {exc}")
                continue
            except OSError as exc:
                issue("image_unreadable", f"image {name!r}: {exc.strerror or exc}")
                continue
            if width <= 0 or height <= 0:
                width, height = w, h
            elif (width, height) != (w, h):
                hint = " (EXIF orientation swaps the sides)" if (width, height) == (h, w) else ""
                issue("image_size_mismatch", f"annotated as {width}×{height} px but the image is {w}×{h} px{hint}")
                continue
            if found_as != name:  # Label Studio upload prefix stripped, or a name with .. resolved
                if found_as in seen_images:
                    issue("duplicate_image", f"image {found_as!r} is annotated more than once")
                    continue
                name = found_as
                seen_images.add(name)
            if path in seen_files:  # another name of a file already annotated (images/a.jpg and a.jpg)
                issue("duplicate_image", f"image {given!r} is the file of image {seen_files[path]!r}, annotated "
                                         "before; only the first entry is kept")
                continue
            seen_files[path] = shown = name
            res.images[name] = ImageInfo(name, path, digest, w, h, fmt, trailing)
        elif width <= 0 or height <= 0:
            issue("missing_size", "image width/height unknown (no size in the annotation and no image root)")
            continue

        checked: list[AnnotatedPart] = []
        seen_ids: set[str] = set()
        for p in im.parts:
            if p.part_id in seen_ids:
                issue("duplicate_id", f"part id {p.part_id!r} is used more than once in this image", p.part_id)
                continue
            seen_ids.add(p.part_id)
            r = check_part(p, width, height, bounds_tol=bounds_tol, board_tol=board_tol)
            if isinstance(r, tuple):
                issue(r[0], f"{p.part} {p.part_id!r}: {r[1]}", p.part_id)
                continue
            checked.append(AnnotatedPart(p.part_id, p.part, r, p.frame, p.sign_id, p.board_id, bool(p.occluded),
                                         dict(p.attributes)))
        invalid_ids = seen_ids - {p.part_id for p in checked}
        cand = ImageAnnotation(name, width, height, checked)
        assign_groups(cand)
        boards = {p.part_id for p in checked if p.part == "board"}
        kept = []
        for p in checked:
            if p.part in vocab.BOARD_PARTS:
                if p.board_id is None:
                    issue("board_missing", f"{p.part} {p.part_id!r} lies in no valid board "
                          f"(and has no board id)", p.part_id)
                    continue
                if p.board_id not in boards:
                    why = ("is invalid (see its own issue)" if p.board_id in invalid_ids
                           else "is not a board part of this image")
                    issue("board_missing", f"{p.part} {p.part_id!r}: its board {p.board_id!r} {why}", p.part_id)
                    continue
            kept.append(p)
        cand.parts = kept
        out.images.append(cand)
    return res


def merge_results(results: list[ValidationResult]) -> ValidationResult:
    """Concatenate per-file results; an image name already taken by an earlier file becomes a
    ``duplicate_image`` issue and its parts are dropped."""
    fmt = results[0].valid.source_format if results else "native"
    merged = ValidationResult(AnnotationSet(source_format=fmt))
    owner: dict[str, str] = {}
    file_owner: dict[Path, tuple[str, str]] = {}  # image file → (annotation file, image name)
    for r in results:
        merged.issues.extend(r.issues)
        for im in r.valid.images:
            info = r.images.get(im.image)
            if im.image in owner:
                merged.issues.append(Issue(r.file, im.image, None, "duplicate_image",
                                           f"image {im.image!r} is also annotated in {owner[im.image]!r}; "
                                           f"the first one is kept"))
                continue
            if info is not None and info.path in file_owner:
                f, n = file_owner[info.path]
                merged.issues.append(Issue(r.file, im.image, None, "duplicate_image",
                                           f"image {im.image!r} is the file of image {n!r}, also annotated in "
                                           f"{f!r}; the first one is kept"))
                continue
            owner[im.image] = r.file
            if info is not None:
                file_owner[info.path] = (r.file, im.image)
            merged.valid.images.append(im)
            if im.image in r.images:
                merged.images[im.image] = r.images[im.image]
    return merged
