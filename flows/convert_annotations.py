"""``signscale convert`` as a Prefect flow: annotations → validated native set + YOLO datasets.

The flow only wires :mod:`signscale.annotate.convert`: plan the files, read and validate them
(one task per batch of files; a malformed file is one issue and the others continue), merge, write
the native set, write the YOLO datasets, write the report (``DatasetDir.report``) and publish it
as the markdown artifact ``convert-report``.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema
from signscale.annotate import convert as cv
from signscale.annotate.labels import LabelMap
from signscale.annotate.validate import ValidationResult, merge_results
from signscale.workspace import DatasetDir


#: files read and validated per task (a folder of thousands of LabelMe files is not thousands of task runs)
FILES_PER_TASK = 200


@task(cache_policy=NO_CACHE)
def read_validate_task(sources: list[cv.SourceFile], fmt: str,
                       label_map: LabelMap) -> list[tuple[ValidationResult, dict]]:
    return [cv.load_and_validate(s, fmt, label_map) for s in sources]


@task(cache_policy=NO_CACHE)
def write_native_task(merged: ValidationResult, out: str, sources: list[str]) -> dict:
    return cv.write_native_set(merged, out, sources)


@task(cache_policy=NO_CACHE)
def write_datasets_task(merged: ValidationResult, out: str, long_side: int) -> dict:
    return cv.write_datasets(merged, out, long_side)


@flow(name="convert-annotations", log_prints=False)
def convert_flow(src: str, fmt: str, out: str, images: str | None = None, label_map: str | None = None,
                 long_side: int = 640) -> dict:
    """Convert annotations (``src``: a file or folder) of format ``fmt`` into ``out``.

    Args:
        src: annotation file, or folder of files (see :func:`signscale.annotate.convert.plan`).
        fmt: ``native`` | ``cvat`` | ``labelstudio`` | ``labelme`` | ``coco``.
        out: dataset folder to write (``DatasetDir``).
        images: folder the image names are relative to (default: per format, see ``plan``).
        label_map: JSON file ``{tool label: class or null}`` overriding the default label map.
        long_side: long side in px of the rectified board crops.

    Returns:
        the report dict (:func:`signscale.annotate.convert.build_report`): at least
        ``valid_parts``, ``invalid`` (list of ``{file, image, part_id, error, message}``) and
        ``per_class``.

    Raises:
        ConvertError: the run cannot start (unknown format, no input files, bad label map).
    """
    try:
        lm = LabelMap.from_file(label_map)
    except ValueError as exc:
        raise cv.ConvertError(str(exc)) from None
    sources = cv.plan(src, fmt, images, exclude=out)
    results, ignored = [], Counter()
    for i in range(0, len(sources), FILES_PER_TASK):
        for r, ign in read_validate_task(sources[i:i + FILES_PER_TASK], fmt, lm):
            results.append(r)
            ignored.update(ign)
    merged = merge_results(results)
    outputs = write_native_task(merged, out, [str(s.path) for s in sources])
    datasets = write_datasets_task(merged, out, long_side)
    report = cv.build_report(merged, src=str(src), fmt=fmt, out=str(out), files=[str(s.path) for s in sources],
                             ignored=dict(ignored), datasets=datasets, outputs=outputs)
    schema.atomic_write_json(DatasetDir(Path(out)).report, report)
    create_markdown_artifact(key="convert-report", markdown=cv.report_markdown(report),
                             description=f"signscale convert {fmt} → {out}")
    return report
