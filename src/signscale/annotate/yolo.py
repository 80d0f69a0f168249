"""Ultralytics datasets from a validated annotation set, and reading them back.

Three datasets, each a folder with ``data.yaml``, ``images/{train,val,test}`` and
``labels/{train,val,test}`` (label file = image path with ``images`` → ``labels`` and the suffix
→ ``.txt``, as Ultralytics expects):

* **scene detection** (:func:`write_scene_datasets`, ``DatasetDir.yolo_scene``): one line
  ``cls cx cy w h`` (normalised) per scene part (classes :data:`signscale.vocab.SCENE_PARTS`),
  the box being the bounding box of the part's quad clipped to the image — the paper's method;
* **scene pose** (``DatasetDir.yolo_scene_pose``): the same boxes followed by the 4 corners
  TL, TR, BR, BL as keypoints ``x y v`` (normalised; v = 2, or 1 for parts flagged occluded),
  ``kpt_shape: [4, 3]``, ``flip_idx: [1, 0, 3, 2]`` (a horizontal flip swaps TL↔TR, BR↔BL).
  Corners are not clipped (validation keeps them within 0.5 % of the image), so
  :func:`read_pose_dataset` gives back every vertex (to ~1e-8 of the image size);
* **board crops** (:func:`write_board_dataset`, ``DatasetDir.yolo_board``): each valid board
  perspective-rectified to a fronto-parallel crop (long side 640 px by default; aspect from the
  board's ``aspect`` attribute = width / height, else estimated from the quad's mean side
  lengths), labelled with the boxes of its board-stage parts (classes
  :data:`signscale.vocab.BOARD_PARTS`) in the board frame, which is the crop's normalised frame
  (image-frame parts are mapped through the inverse board homography). ``crops.json`` lists,
  per crop: ``crop`` (path relative to the dataset), ``image``, ``board_id``, ``sign_id``,
  ``width``, ``height``, ``aspect``, ``aspect_source`` (``attribute`` | ``estimated``) and
  ``board_quad`` (image px), so detections on a crop map back to the photo.

* **structure windows** (:func:`write_structure_dataset`, ``DatasetDir.yolo_structure``): per
  valid board, the square structure window around its bounding box
  (:mod:`signscale.geometry.window`) resampled to ``size × size`` px (384 by default), labelled
  with the boxes of every column and arm of the photo that falls in it (classes
  :data:`signscale.vocab.STRUCTURE_PARTS`, clipped to the window; pieces under 1 px dropped).
  ``windows.json`` lists per crop: ``crop``, ``image``, ``board_id``, ``sign_id``, ``origin``,
  ``scale`` and ``roi`` (the exact photo ↔ crop mapping).

Split: by the SHA-256 of the image bytes — bucket ``int(sha[:8], 16) % 10``: 0–7 train, 8 val,
9 test — so a given image always lands in the same split whatever else is added; board crops
take the split of their photo. If a split is empty, ``data.yaml`` points ``val`` at the train
images (and leaves ``test`` out) rather than moving images, and the summary says so.

Images are hard-linked (copied when linking fails); a JPEG without its end-of-image marker is
re-encoded (EXIF orientation applied) because Ultralytics would otherwise rewrite it with a
warning. Each dataset is built in a temporary sibling folder and swapped into place, so no stale
files of an earlier run remain.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path, PurePosixPath
from typing import Any, Iterator

import numpy as np

from .. import schema, vocab
from .frames import FrameError, attribute_aspect, board_aspect, crop_size, part_in_board, rectify
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation
from .validate import ImageInfo, inspect_image

SPLITS: tuple[str, ...] = ("train", "val", "test")
KPT_SHAPE = (4, 3)
FLIP_IDX = (1, 0, 3, 2)
_FMT = "{:.8f}"


def split_of(sha256_hex: str) -> str:
    """Deterministic split of an image from its content hash (80/10/10 by bucket)."""
    bucket = int(sha256_hex[:8], 16) % 10
    return "train" if bucket < 8 else ("val" if bucket == 8 else "test")


def _umask() -> int:
    """The process's umask (read from /proc where it can be; setting it back at once elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _staged(target: Path) -> Iterator[Path]:
    """Build into a temporary sibling folder, then replace ``target`` with it.

    Staging folders left by a killed run (``.<name>.tmp-*``, ``.<name>.old-*``) are removed
    first, so reruns do not pile them up.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    for stale in list(target.parent.glob(f".{target.name}.tmp-*")) + list(target.parent.glob(f".{target.name}.old-*")):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    # mkdtemp makes it 0700; the dataset folder gets the mode any folder made here gets
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{os.getpid()}-{tmp.name[-8:]}"
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def place_image(src: Path, dst: Path, reencode: bool = False) -> None:
    """Hard-link ``src`` to ``dst`` (copy if linking fails); re-encode JPEGs flagged ``reencode``."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists() or dst.is_symlink():
        if dst.exists() and os.path.samefile(src, dst):
            return
        dst.unlink()
    if reencode:
        from PIL import Image, ImageOps

        buf = io.BytesIO()
        with Image.open(src) as im:
            ImageOps.exif_transpose(im).convert("RGB").save(buf, "JPEG", quality=95)
        schema.atomic_write_bytes(dst, buf.getvalue())
        return
    try:
        os.link(src, dst)
    except OSError:
        schema.atomic_copy(src, dst)


def _data_yaml(path: Path, final: Path, names: tuple[str, ...], counts: dict[str, int], pose: bool,
               title: str) -> list[str]:
    """Write ``path/data.yaml`` (``path:`` = the absolute final dataset folder); returns notes."""
    lines = [f"# {title}", "# written by signscale convert (signscale.annotate.yolo)",
             f"path: {json.dumps(str(Path(final).resolve()))}", "train: images/train"]
    notes = []
    if counts.get("val", 0):
        lines.append("val: images/val")
    else:
        lines.append("val: images/train  # the val split is empty: validating on train")
        notes.append("val split empty: data.yaml uses the train images for val")
    if counts.get("test", 0):
        lines.append("test: images/test")
    else:
        notes.append("test split empty: no test entry in data.yaml")
    lines.append("names:")
    lines += [f"  {i}: {json.dumps(n)}" for i, n in enumerate(names)]
    if pose:
        lines += [f"kpt_shape: [{KPT_SHAPE[0]}, {KPT_SHAPE[1]}]", f"flip_idx: [{', '.join(map(str, FLIP_IDX))}]",
                  "kpt_names:", '  0: ["tl", "tr", "br", "bl"]', '  1: ["tl", "tr", "br", "bl"]',
                  '  2: ["tl", "tr", "br", "bl"]']
    schema.atomic_write_text(path / "data.yaml", "\n".join(lines) + "\n")
    return notes


def _box(q: np.ndarray, w: float, h: float) -> tuple[float, float, float, float] | None:
    """Normalised (cx, cy, bw, bh) of the quad's bounding box clipped to a w × h frame."""
    x1, y1 = np.clip(q.min(axis=0), 0, [w, h])
    x2, y2 = np.clip(q.max(axis=0), 0, [w, h])
    if x2 - x1 <= 0 or y2 - y1 <= 0:
        return None
    return ((x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h)


def _dataset_name(image: str, used: set[str], sha: str) -> str:
    """Image path inside a split folder; label stems must be unique (x.jpg vs x.png)."""
    p = PurePosixPath(image)
    stem = str(p.with_suffix(""))
    if stem in used:
        stem = f"{stem}_{sha[:8]}"
    used.add(stem)
    return stem + p.suffix


def _empty_summary(path: Path, names: tuple[str, ...]) -> dict[str, Any]:
    return {"path": str(path), "images": {s: 0 for s in SPLITS},
            "instances": {s: {n: 0 for n in names} for s in SPLITS}, "notes": []}


def write_scene_datasets(aset: AnnotationSet, images: dict[str, ImageInfo], detect_dir: str | Path,
                         pose_dir: str | Path) -> dict[str, dict[str, Any]]:
    """Write the scene detection and scene pose datasets (see module docstring).

    Args:
        aset: a validated set (canonical quads, groups assigned).
        images: checked image files by image name (from validation); images not in it are skipped.
        detect_dir, pose_dir: dataset folders (replaced).

    Returns:
        ``{"scene": summary, "scene_pose": summary}``; a summary has ``path``, ``images``
        (per split), ``instances`` (per split and class) and ``notes``.
    """
    names = vocab.SCENE_PARTS
    cls = {n: i for i, n in enumerate(names)}
    detect_dir, pose_dir = Path(detect_dir), Path(pose_dir)
    sums = {"scene": _empty_summary(detect_dir, names), "scene_pose": _empty_summary(pose_dir, names)}
    with _staged(detect_dir) as dtmp, _staged(pose_dir) as ptmp:
        for s in SPLITS:
            for root in (dtmp, ptmp):
                (root / "images" / s).mkdir(parents=True)
                (root / "labels" / s).mkdir(parents=True)
        used: dict[str, set[str]] = {s: set() for s in SPLITS}
        for im in aset.images:
            info = images.get(im.image)
            if info is None:
                continue
            split = split_of(info.sha256)
            rel = _dataset_name(im.image, used[split], info.sha256)
            det_lines, pose_lines = [], []
            for p in im.parts:
                if p.part not in cls or p.frame != "image":
                    continue
                q = np.asarray(p.quad, dtype=float)
                box = _box(q, im.width, im.height)
                if box is None:
                    continue
                head = " ".join([str(cls[p.part])] + [_FMT.format(v) for v in box])
                det_lines.append(head)
                v = 1 if p.occluded else 2
                kp = " ".join(f"{_FMT.format(x / im.width)} {_FMT.format(y / im.height)} {v}" for x, y in q)
                pose_lines.append(f"{head} {kp}")
                for key in sums:
                    sums[key]["instances"][split][p.part] += 1
            for root, lines in ((dtmp, det_lines), (ptmp, pose_lines)):
                place_image(info.path, root / "images" / split / rel, info.jpeg_trailing)
                lab = root / "labels" / split / PurePosixPath(rel).with_suffix(".txt")
                lab.parent.mkdir(parents=True, exist_ok=True)
                lab.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
            for key in sums:
                sums[key]["images"][split] += 1
        counts = sums["scene"]["images"]
        sums["scene"]["notes"] = _data_yaml(dtmp, detect_dir, names, counts, False, "scene parts: boxes from the annotated quads")
        sums["scene_pose"]["notes"] = _data_yaml(ptmp, pose_dir, names, counts, True,
                                                 "scene parts: boxes + 4 corner keypoints TL, TR, BR, BL")
    for key, d in (("scene", detect_dir), ("scene_pose", pose_dir)):
        sums[key]["data_yaml"] = str(d / "data.yaml")
    return sums


def _read_image(path: Path) -> np.ndarray:
    import cv2

    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if img is None:
        raise OSError(f"cannot decode {path}")
    return img


def _safe_token(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s)[:80] or "board"


#: The longest crop file name, in bytes (file systems allow 255; a tag may follow).
_CROP_NAME_MAX = 200


def _crop_name(stem: str, image: str, board_id: str, used: set[str]) -> str:
    """The path of a board's crop in its split folder: ``<image stem>__<board id>.jpg``,
    unique in the dataset. Where two boards would share it (``a.jpg`` and ``a.png``; ids
    ``"b 1"`` and ``"b/1"``, which make the same token; ids alike in their first 80
    characters), or where the file name would be too long, a tag of the image name and board
    id is added, so no crop overwrites another."""
    p = PurePosixPath(f"{stem}__{_safe_token(board_id)}")
    tag = hashlib.sha256(f"{image}\0{board_id}".encode()).hexdigest()[:10]
    name = p.name
    if len(name.encode()) > _CROP_NAME_MAX:
        name = name.encode()[:_CROP_NAME_MAX - 11].decode("utf-8", "ignore") + "_" + tag
    rel = str(p.with_name(name))
    if rel in used:
        rel = f"{rel}_{tag}"
    used.add(rel)
    return rel + ".jpg"


def _split_folders(root: Path) -> None:
    for s in SPLITS:
        (root / "images" / s).mkdir(parents=True)
        (root / "labels" / s).mkdir(parents=True)


def _board_photos(aset: AnnotationSet, images: dict[str, ImageInfo], summ: dict[str, Any]
                  ) -> Iterator[tuple[ImageAnnotation, str, np.ndarray, list[AnnotatedPart], str]]:
    """``(image annotation, split, decoded photo, its image-frame boards, path stem)`` of every
    checked image with a board; a photo that cannot be decoded adds one ``failed`` entry per
    board to ``summ`` and is skipped."""
    for im in aset.images:
        info = images.get(im.image)
        boards = [p for p in im.parts if p.part == "board" and p.frame == "image"]
        if info is None or not boards:
            continue
        try:
            photo = _read_image(info.path)
        except OSError as exc:
            summ["failed"] += [{"image": im.image, "board_id": b.part_id, "message": str(exc)} for b in boards]
            continue
        yield im, split_of(info.sha256), photo, boards, str(PurePosixPath(im.image).with_suffix(""))


def _write_crop(root: Path, split: str, rel: str, crop: np.ndarray, labels: list[tuple[str, tuple]],
                cls: dict[str, int], summ: dict[str, Any], image: str, board_id: str, jpeg_quality: int) -> str | None:
    """Write one crop (JPEG) and its label file, count it in ``summ``; returns ``rel``, or None
    (with a ``failed`` entry) when the crop cannot be encoded."""
    import cv2

    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        summ["failed"].append({"image": image, "board_id": board_id, "message": "JPEG encoding failed"})
        return None
    dst = root / "images" / split / rel
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(buf.tobytes())
    lab = root / "labels" / split / PurePosixPath(rel).with_suffix(".txt")
    lab.parent.mkdir(parents=True, exist_ok=True)
    lab.write_text("".join(" ".join([str(cls[part])] + [_FMT.format(v) for v in box]) + "\n" for part, box in labels),
                   encoding="utf-8")
    for part, _ in labels:
        summ["instances"][split][part] += 1
    summ["images"][split] += 1
    summ["crops"] += 1
    return rel


def write_board_dataset(aset: AnnotationSet, images: dict[str, ImageInfo], board_dir: str | Path,
                        long_side: int = 640, jpeg_quality: int = 95) -> dict[str, Any]:
    """Write the rectified board-crop dataset (see module docstring).

    Returns:
        a summary like :func:`write_scene_datasets`' plus ``crops`` (count) and ``failed``
        (list of ``{image, board_id, message}`` for boards that could not be rectified).
    """
    names = vocab.BOARD_PARTS
    cls = {n: i for i, n in enumerate(names)}
    board_dir = Path(board_dir)
    summ = _empty_summary(board_dir, names)
    summ["crops"], summ["failed"] = 0, []
    crops: list[dict[str, Any]] = []
    used: set[str] = set()
    with _staged(board_dir) as tmp:
        _split_folders(tmp)
        for im, split, photo, boards, stem in _board_photos(aset, images, summ):
            for b in boards:
                try:
                    aspect = board_aspect(b)
                    size = crop_size(aspect, long_side)
                    crop = rectify(photo, b.quad, size)
                except (FrameError, np.linalg.LinAlgError, ValueError) as exc:
                    summ["failed"].append({"image": im.image, "board_id": b.part_id, "message": str(exc)})
                    continue
                labels = []
                for p in im.parts:
                    if p.part not in cls or p.board_id != b.part_id:
                        continue
                    try:
                        uv = part_in_board(p, b)
                    except (FrameError, np.linalg.LinAlgError):
                        continue
                    box = _box(uv, 1.0, 1.0) if np.all(np.isfinite(uv)) else None
                    if box is not None:
                        labels.append((p.part, box))
                rel = _write_crop(tmp, split, _crop_name(stem, im.image, b.part_id, used), crop, labels, cls, summ,
                                  im.image, b.part_id, jpeg_quality)
                if rel is None:
                    continue
                crops.append({"crop": f"images/{split}/{rel}", "image": im.image, "board_id": b.part_id,
                              "sign_id": b.sign_id, "width": size[0], "height": size[1], "aspect": aspect,
                              "aspect_source": "attribute" if attribute_aspect(b.attributes) else "estimated",
                              "board_quad": np.asarray(b.quad).tolist()})
        summ["notes"] = _data_yaml(tmp, board_dir, names, summ["images"], False,
                                   f"board parts on rectified board crops (long side {long_side} px)")
        schema.atomic_write_json(tmp / "crops.json", crops)
    summ["data_yaml"] = str(board_dir / "data.yaml")
    return summ


def write_structure_dataset(aset: AnnotationSet, images: dict[str, ImageInfo], structure_dir: str | Path,
                            size: int = 384, jpeg_quality: int = 95) -> dict[str, Any]:
    """Write the structure-window dataset (see module docstring).

    Returns:
        a summary like :func:`write_scene_datasets`' plus ``crops`` (count) and ``failed``
        (``{image, board_id, message}`` for photos that could not be read or encoded).
    """
    from ..geometry.window import structure_window

    names = vocab.STRUCTURE_PARTS
    cls = {n: i for i, n in enumerate(names)}
    structure_dir = Path(structure_dir)
    summ = _empty_summary(structure_dir, names)
    summ["crops"], summ["failed"] = 0, []
    windows: list[dict[str, Any]] = []
    used: set[str] = set()
    with _staged(structure_dir) as tmp:
        _split_folders(tmp)
        for im, split, photo, boards, stem in _board_photos(aset, images, summ):
            supports = [p for p in im.parts if p.part in cls and p.frame == "image"]
            for b in boards:
                q = np.asarray(b.quad, dtype=float)
                crop, win = structure_window(photo, (*q.min(axis=0), *q.max(axis=0)), size)
                labels = []
                for p in supports:
                    box = _box(win.to_crop(np.asarray(p.quad, dtype=float)), size, size)
                    if box is not None and min(box[2], box[3]) * size >= 1.0:  # pieces under 1 px dropped
                        labels.append((p.part, box))
                rel = _write_crop(tmp, split, _crop_name(stem, im.image, b.part_id, used), crop, labels, cls, summ,
                                  im.image, b.part_id, jpeg_quality)
                if rel is None:
                    continue
                windows.append({"crop": f"images/{split}/{rel}", "image": im.image, "board_id": b.part_id,
                                "sign_id": b.sign_id, "origin": list(win.origin), "scale": list(win.scale),
                                "roi": list(win.roi)})
        summ["notes"] = _data_yaml(tmp, structure_dir, names, summ["images"], False,
                                   f"supports (column, arm) in structure windows around each board ({size} px)")
        schema.atomic_write_json(tmp / "windows.json", windows)
    summ["data_yaml"] = str(structure_dir / "data.yaml")
    return summ


def _label_files(folder: Path) -> Iterator[tuple[str, Path, Path]]:
    for split in SPLITS:
        img_root = folder / "images" / split
        if not img_root.is_dir():
            continue
        for f in sorted(img_root.rglob("*")):
            if f.is_file() and not f.name.startswith("."):
                rel = f.relative_to(img_root).as_posix()
                yield rel, f, folder / "labels" / split / PurePosixPath(rel).with_suffix(".txt")


def read_pose_dataset(folder: str | Path, names: tuple[str, ...] = vocab.SCENE_PARTS) -> AnnotationSet:
    """Read a pose dataset written by :func:`write_scene_datasets` back into image-frame parts.

    The quads are the keypoints (pixels); a part with a keypoint of visibility 1 is occluded.
    Part ids are ``<class>-<k>``; image names are the paths inside the split folders.
    """
    out = AnnotationSet(source_format="yolo")
    for rel, img, lab in _label_files(Path(folder)):
        w, h, _, _ = inspect_image(img)
        im = ImageAnnotation(rel, w, h)
        rows = [ln.split() for ln in lab.read_text(encoding="utf-8").splitlines() if ln.strip()] if lab.is_file() else []
        for k, r in enumerate(rows):
            vals = np.asarray(r, dtype=float)
            kp = vals[5:].reshape(-1, 3)
            quad = kp[:, :2] * np.array([w, h])
            name = names[int(vals[0])]
            im.parts.append(AnnotatedPart(f"{name}-{k}", name, quad, "image", occluded=bool(np.any(kp[:, 2] == 1))))
        out.images.append(im)
    return out


def read_detect_dataset(folder: str | Path, names: tuple[str, ...] = vocab.SCENE_PARTS) -> AnnotationSet:
    """Read a detection dataset back: each box as an axis-aligned quad (pixels of its image)."""
    out = AnnotationSet(source_format="yolo")
    for rel, img, lab in _label_files(Path(folder)):
        w, h, _, _ = inspect_image(img)
        im = ImageAnnotation(rel, w, h)
        rows = [ln.split() for ln in lab.read_text(encoding="utf-8").splitlines() if ln.strip()] if lab.is_file() else []
        for k, r in enumerate(rows):
            c, cx, cy, bw, bh = (float(v) for v in r[:5])
            x1, y1, x2, y2 = (cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h
            name = names[int(c)]
            im.parts.append(AnnotatedPart(f"{name}-{k}", name, [[x1, y1], [x2, y1], [x2, y2], [x1, y2]], "image"))
        out.images.append(im)
    return out
