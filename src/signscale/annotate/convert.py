"""Conversion pipeline (library side of ``signscale convert``): files in → validated set + datasets out.

Steps (each a function, so the Prefect flow can wrap them as tasks):

1. :func:`plan` — the annotation files of ``src`` (a file, or a folder searched recursively
   for ``*.xml`` (cvat) / ``*.json`` (the others); for ``native`` a folder holding
   ``annotations.json`` means just that file) and, per file, the folder its image names are
   relative to: ``images`` when given; else for ``native`` the file's folder (or its
   ``meta.images_root``), for ``labelme`` the ``src`` folder, for the others the file's
   folder. LabelMe image names get the JSON's sub-folder of ``src`` prepended (also under
   ``images``, whose tree then mirrors the JSONs'), as LabelMe's ``imagePath`` is relative to
   the JSON: ``../images/a.jpg`` of ``annotations/a.json`` is ``images/a.jpg``.
2. :func:`load_and_validate` — read one file (a malformed file becomes one ``malformed_file``
   issue) and validate it against its images (:func:`signscale.annotate.validate.validate_set`).
3. :func:`signscale.annotate.validate.merge_results` — one set; an image annotated in two files
   keeps the first.
4. :func:`write_native_set` — ``DatasetDir(out)``: the temporaries a killed run left removed,
   images linked into ``images/``, the valid set
   as ``annotations.json`` (native, ``meta.images_root = "images"``) and
   ``annotations.parquet`` (schema ``annotations``), the issues as ``invalid.parquet`` (schema
   ``invalid``).
5. :func:`write_datasets` — the YOLO scene, scene-pose and board-crop datasets
   (:mod:`signscale.annotate.yolo`).
6. :func:`build_report` — the report dict (also written to ``DatasetDir.report``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from .. import schema, vocab
from ..workspace import DatasetDir, PathEscapeError, safe_join
from . import coco, cvat, labelme, labelstudio, native, yolo
from .common import AnnotationFileError, Issue, ReadResult, parse_json, read_text
from .labels import LabelMap, as_label_map
from .model import AnnotationSet
from .validate import ValidationResult, merge_results, validate_set

FORMATS: tuple[str, ...] = ("native", "cvat", "labelstudio", "labelme", "coco")
_EXT = {"native": ".json", "cvat": ".xml", "labelstudio": ".json", "labelme": ".json", "coco": ".json"}
#: files a conversion writes that are not annotations: the report, and the crop listings of the
#: board and structure datasets (beside their data.yaml; a LabelMe windows.json elsewhere is one)
_OWN_FILES = {"convert_report.json", "crops.json", "windows.json"}


class ConvertError(ValueError):
    """The conversion cannot start (unknown format, no input files, bad label map)."""


@dataclass(frozen=True)
class SourceFile:
    """One annotation file and the folder its image names are relative to."""

    path: Path
    images_root: Path
    prefix: str = ""  # LabelMe: sub-folder of the JSON inside src, prepended to image names
    #: why the file is not read (a link to a file outside src), or None
    refused: str | None = None
    #: an issue of the file that does not stop its reading (a native images_root refused), or None
    note: str | None = None


def _reader(fmt: str) -> Callable[[str, str, LabelMap], ReadResult]:
    if fmt == "native":
        return lambda text, name, lm: native.loads_result(text, name)
    return {"cvat": cvat.loads, "labelstudio": labelstudio.loads, "labelme": labelme.loads, "coco": coco.loads}[fmt]


def _native_root(path: Path) -> tuple[Path, str | None]:
    """The image root of a native file: its folder, or ``meta.images_root`` inside it; and why
    an ``images_root`` that leaves the file's folder was refused (the folder is used then).

    An unreadable, oversized or malformed file gets its folder (reading it again in
    :func:`load_and_validate` reports the problem as one ``malformed_file`` issue).
    """
    rel = None
    try:
        doc = parse_json(read_text(path), str(path))  # size-capped, nesting-safe
        meta = doc.get("meta") if isinstance(doc, dict) else None
        rel = meta.get("images_root") if isinstance(meta, dict) else None
        if isinstance(rel, str) and rel:
            return safe_join(path.parent, rel), None
    except AnnotationFileError:
        pass
    except PathEscapeError:
        return path.parent, (f"meta.images_root {rel!r} leaves the folder of {path.name} and is not followed: "
                             f"images are looked up in {path.parent} (pass --images DIR to name their folder)")
    return path.parent, None


def plan(src: str | Path, fmt: str, images: str | Path | None = None,
         exclude: str | Path | None = None) -> list[SourceFile]:
    """The files to read and their image roots (see module docstring).

    Raises:
        ConvertError: unknown format, missing ``src``, or no matching files.
    """
    if fmt not in FORMATS:
        raise ConvertError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    src = Path(src)
    if not src.exists():
        raise ConvertError(f"source {src} does not exist")
    img_root = Path(images) if images is not None else None
    if img_root is not None and not img_root.is_dir():
        raise ConvertError(f"--images {img_root} is not a folder")
    if src.is_file():
        files = [src]
    elif fmt == "native" and (src / "annotations.json").is_file():
        files = [src / "annotations.json"]
    else:
        ex = Path(exclude).resolve() if exclude is not None else None
        files = []
        for f in sorted(src.rglob(f"*{_EXT[fmt]}")):
            rel = f.relative_to(src)
            own = f.name in _OWN_FILES and (f.name == "convert_report.json" or (f.parent / "data.yaml").is_file())
            if any(part.startswith(".") for part in rel.parts) or own or not f.is_file():
                continue
            if ex is not None and ex != src.resolve() and (ex == f.resolve() or ex in f.resolve().parents):
                continue
            if fmt != "native" and f.name == "annotations.json" and (f.parent / "convert_report.json").exists():
                continue  # a signscale dataset folder inside src
            files.append(f)
    if not files:
        raise ConvertError(f"no {fmt} annotation files ({_EXT[fmt]}) found in {src}")
    out = []
    inside = src.resolve() if src.is_dir() else None
    for f in files:
        if inside is not None and inside not in f.resolve().parents:
            out.append(SourceFile(f, f.parent, refused=f"{f} is a link to {f.resolve()}, outside {src}: not read"))
            continue
        if fmt == "labelme" and src.is_dir():
            # imagePath is relative to its JSON file: with --images, the image tree mirrors the JSONs'
            prefix = f.parent.relative_to(src).as_posix()
            out.append(SourceFile(f, img_root if img_root is not None else src, "" if prefix == "." else prefix))
        elif img_root is not None:
            out.append(SourceFile(f, img_root))
        elif fmt == "native":
            root, note = _native_root(f)
            out.append(SourceFile(f, root, note=note))
        else:
            out.append(SourceFile(f, f.parent))
    return out


def _prefixed(name: str, prefix: str) -> str:
    """LabelMe image name (relative to its JSON file's folder ``prefix``) relative to the image
    root: ``../images/a.jpg`` of ``annotations/a.json`` is ``annotations/../images/a.jpg``,
    which validation resolves by its file (links on the way included) and keeps as
    ``images/a.jpg``. Absolute names, and names that leave the root, are left for validation to
    refuse."""
    n = name.replace("\\", "/")
    if not prefix or not n or n.startswith("/") or (len(n) > 1 and n[1] == ":"):
        return n
    return f"{prefix}/{n}"


def _malformed(name: str, fmt: str, message: str) -> ValidationResult:
    res = ValidationResult(AnnotationSet(source_format=fmt), file=name)
    res.issues.append(Issue(name, "", None, "malformed_file", message))
    return res


def load_and_validate(source: SourceFile, fmt: str, label_map: LabelMap | None = None,
                      bounds_tol: float = 0.005) -> tuple[ValidationResult, dict[str, int]]:
    """Read and validate one file.

    Returns:
        (validation result with the reader's issues first, ignored-label counts).
    """
    lm = label_map or LabelMap()
    name = str(source.path)
    if source.refused:
        return _malformed(name, fmt, source.refused), {}
    try:
        rr = _reader(fmt)(read_text(source.path), name, lm)
    except AnnotationFileError as exc:
        return _malformed(name, fmt, str(exc)), {}
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, RecursionError) as exc:
        # a parseable file whose structure the reader did not expect (e.g. a number where a list belongs)
        return _malformed(name, fmt, f"{name}: unexpected {fmt} structure ({type(exc).__name__}: {exc})"), {}
    if source.prefix:
        for im in rr.annotations.images:
            im.image = _prefixed(im.image, source.prefix)
        for iss in rr.issues:
            iss.image = _prefixed(iss.image, source.prefix)
    res = validate_set(rr.annotations, source.images_root, file=name, bounds_tol=bounds_tol)
    res.issues[:0] = rr.issues
    if source.note:
        res.issues.insert(0, Issue(name, "", None, "unsafe_path", source.note))
    return res, dict(rr.ignored)


def write_native_set(merged: ValidationResult, out: str | Path, sources: Iterable[str | Path] = ()
                     ) -> dict[str, Any]:
    """Write images, ``annotations.json``, ``annotations.parquet`` and ``invalid.parquet`` to ``out``.

    ``sources``: the annotation files read. Where ``out``'s ``annotations.json`` is one of them
    (a native dataset converted in place), it is kept as it is: it holds the invalid parts too,
    for the annotator to fix, and a conversion never replaces what it read.

    Returns:
        ``{"annotations": path, "annotations_table": path, "invalid": path, "images": path,
        "annotations_kept": whether annotations.json was the source and kept}``.
    """
    ds = DatasetDir(Path(out))
    kept = ds.annotations.resolve() in {Path(f).resolve() for f in sources}
    ds.root.mkdir(parents=True, exist_ok=True)
    # what a killed conversion left half-written: temporaries whose writer is gone
    schema.remove_stale_temporaries(ds.root, [p.name for p in ds.converted()])
    for folder in {safe_join(ds.images, name).parent for name in merged.images}:
        schema.remove_stale_temporaries(folder)
    for name, info in merged.images.items():
        yolo.place_image(info.path, safe_join(ds.images, name))
    aset = merged.valid
    aset.meta = {**{k: v for k, v in aset.meta.items() if k != "images_root"}, "images_root": "images",
                 "source_format": aset.source_format}
    if not kept:
        native.save(aset, ds.annotations)
    schema.write_table(native.to_table(aset), ds.annotations_table, "annotations")
    schema.write_table([i.to_dict() for i in merged.issues], ds.invalid, "invalid")
    return {"annotations": str(ds.annotations), "annotations_table": str(ds.annotations_table),
            "invalid": str(ds.invalid), "images": str(ds.images), "annotations_kept": kept}


def write_datasets(merged: ValidationResult, out: str | Path, long_side: int = 640) -> dict[str, Any]:
    """Write the four YOLO datasets (scene, scene pose, board crops, structure windows) into
    ``DatasetDir(out)``; returns their summaries."""
    ds = DatasetDir(Path(out))
    sums = yolo.write_scene_datasets(merged.valid, merged.images, ds.yolo_scene, ds.yolo_scene_pose)
    sums["board"] = yolo.write_board_dataset(merged.valid, merged.images, ds.yolo_board, long_side=long_side)
    sums["structure"] = yolo.write_structure_dataset(merged.valid, merged.images, ds.yolo_structure)
    return sums


def build_report(merged: ValidationResult, *, src: str, fmt: str, out: str, files: list[str],
                 ignored: dict[str, int], datasets: dict[str, Any] | None = None,
                 outputs: dict[str, Any] | None = None) -> dict[str, Any]:
    """The conversion report (JSON-serialisable).

    Keys: ``source``, ``format``, ``out``, ``files`` (read), ``malformed_files``, ``images``
    (valid images), ``images_without_parts`` (valid images with no part: negatives, also in
    ``notes``), ``valid_parts``, ``invalid_parts`` (part-level issues), ``invalid_images``
    (image-level issues), ``invalid`` (every issue: ``file, image, part_id, error, message``),
    ``errors`` (count per error kind), ``per_class`` (valid parts per class), ``per_split``
    (``{split: {"images": n, "parts": {class: n}}}`` by the content-hash split),
    ``ignored_labels``, ``datasets`` (summaries), ``outputs`` (paths), ``notes``.
    """
    per_class = {c: 0 for c in vocab.PART_CLASSES}
    per_split = {s: {"images": 0, "parts": {c: 0 for c in vocab.PART_CLASSES}} for s in yolo.SPLITS}
    for im in merged.valid.images:
        info = merged.images.get(im.image)
        split = yolo.split_of(info.sha256) if info else None
        if split:
            per_split[split]["images"] += 1
        for p in im.parts:
            per_class[p.part] = per_class.get(p.part, 0) + 1
            if split:
                per_split[split]["parts"][p.part] += 1
    issues = [i.to_dict() for i in merged.issues]
    notes = []
    for key, d in (datasets or {}).items():
        notes += [f"{key}: {n}" for n in d.get("notes", [])]
        notes += [f"{key}: board {f['board_id']} of {f['image']} not rectified: {f['message']}"
                  for f in d.get("failed", [])]
    empty = [im.image for im in merged.valid.images if not im.parts]
    if empty:
        notes.append(f"{len(empty)} image(s) have no parts and train as photos without signs (negatives): check "
                     f"they were annotated ({', '.join(empty[:3])}{', ...' if len(empty) > 3 else ''})")
    if (outputs or {}).get("annotations_kept"):
        notes.append(f"annotations.json is the source read and is kept as it is (converted in place): "
                     f"its {len(issues)} invalid item(s) stay in it to be fixed; annotations.parquet holds the valid set")
    return {
        "source": src, "format": fmt, "out": out, "files": files,
        "malformed_files": sum(1 for i in issues if i["error"] == "malformed_file"),
        "images": len(merged.valid.images),
        "images_without_parts": len(empty),
        "valid_parts": sum(per_class.values()),
        "invalid_parts": sum(1 for i in issues if i["part_id"] is not None),
        "invalid_images": sum(1 for i in issues if i["part_id"] is None and i["error"] != "malformed_file"),
        "invalid": issues,
        "errors": dict(Counter(i["error"] for i in issues)),
        "per_class": per_class, "per_split": per_split, "ignored_labels": ignored,
        "datasets": datasets or {}, "outputs": outputs or {}, "notes": notes,
    }


def report_markdown(report: dict[str, Any], max_rows: int = 200) -> str:
    """A Markdown rendering of the report (for the Prefect artifact)."""
    lines = [f"# Annotation conversion: {report['format']} → {report['out']}", "",
             f"- files read: {len(report['files'])} (malformed: {report['malformed_files']})",
             f"- valid images: {report['images']}, valid parts: {report['valid_parts']}",
             f"- invalid parts: {report['invalid_parts']}, invalid images: {report['invalid_images']}", "",
             "| class | valid parts | " + " | ".join(yolo.SPLITS) + " |", "|---|---|" + "---|" * len(yolo.SPLITS)]
    for c, n in report["per_class"].items():
        lines.append(f"| {c} | {n} | " + " | ".join(str(report["per_split"][s]["parts"].get(c, 0))
                                                   for s in yolo.SPLITS) + " |")
    lines.append("| images | " + str(report["images"]) + " | " +
                 " | ".join(str(report["per_split"][s]["images"]) for s in yolo.SPLITS) + " |")
    if report["errors"]:
        lines += ["", "| error | count |", "|---|---|"] + [f"| {k} | {v} |" for k, v in sorted(report["errors"].items())]
    if report["invalid"]:
        lines += ["", "## Invalid items", "", "| file | image | part | error | message |", "|---|---|---|---|---|"]
        for i in report["invalid"][:max_rows]:
            msg = str(i["message"]).replace("|", "\\|")
            lines.append(f"| {Path(i['file']).name} | {i['image']} | {i['part_id'] or ''} | {i['error']} | {msg} |")
        if len(report["invalid"]) > max_rows:
            lines.append(f"| … | | | | {len(report['invalid']) - max_rows} more in invalid.parquet |")
    if report["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    return "\n".join(lines) + "\n"


def convert(src: str | Path, fmt: str, out: str | Path, images: str | Path | None = None,
            label_map: LabelMap | dict | str | Path | None = None, long_side: int = 640) -> dict[str, Any]:
    """Run the whole conversion without Prefect (see module docstring); returns the report.

    Raises:
        ConvertError: the run cannot start (bad format, no files, bad label map).
    """
    try:
        lm = as_label_map(label_map)
    except ValueError as exc:
        raise ConvertError(str(exc)) from None
    sources = plan(src, fmt, images, exclude=out)
    results, ignored = [], Counter()
    for s in sources:
        r, ign = load_and_validate(s, fmt, lm)
        results.append(r)
        ignored.update(ign)
    merged = merge_results(results)
    outputs = write_native_set(merged, out, [s.path for s in sources])
    datasets = write_datasets(merged, out, long_side)
    report = build_report(merged, src=str(src), fmt=fmt, out=str(out), files=[str(s.path) for s in sources],
                          ignored=dict(ignored), datasets=datasets, outputs=outputs)
    schema.atomic_write_json(DatasetDir(Path(out)).report, report)
    return report
