"""The ``signscale`` command line. Parses arguments and calls the flows in ``flows/``.

Every command exits 0 on success, or non-zero with a one-line reason on stderr. Bad items
inside a batch are not failures of the batch: they are rows in the run's failure table.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Callable

from .env import configure_offline


class UsageError(Exception):
    """A whole-run input is unusable (missing folder, unreadable catalog, ...)."""


def _cmd_demo(a: argparse.Namespace) -> int:
    from flows.build_assets import demo_flow
    demo_flow(out=str(a.out))
    return 0


def _cmd_synth(a: argparse.Namespace) -> int:
    from flows.synthesize import synth_flow
    report = synth_flow(out=str(a.out), n=a.n, seed=a.seed, width=a.width, height=a.height, workers=a.workers)
    print(f"{report['images']} image(s), {report['signs']} sign(s), {report['parts']} part(s) in {a.out} "
          f"({report['images_per_s']} img/s), {report['failures']} failed")
    return 0


def _check_out(a: argparse.Namespace) -> None:
    """``--out`` is a folder or can be made: a file in the way fails before any reading."""
    from signscale.workspace import check_output_folder
    if getattr(a, "out", None):
        check_output_folder(a.out)


def _cmd_convert(a: argparse.Namespace) -> int:
    from flows.convert_annotations import convert_flow
    report = convert_flow(src=str(a.src), fmt=a.from_, out=str(a.out),
                          images=str(a.images) if a.images else None,
                          label_map=str(a.label_map) if a.label_map else None)
    errors = ", ".join(f"{e} {n}" for e, n in sorted((report.get("errors") or {}).items()))
    line = (f"{report['images']} image(s), {report['valid_parts']} valid part(s), {len(report['invalid'])} invalid "
            f"item(s){f' ({errors})' if errors else ''}; report: {Path(a.out) / 'convert_report.json'}")
    if report.get("valid_parts", 0) or not report.get("invalid"):
        print(line)
        return 0
    print(f"signscale convert: nothing valid to convert: {line}", file=sys.stderr)
    return 1


def _train_arg(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``train --arg``; VALUE is parsed as YAML (numbers, booleans, strings)."""
    import yaml

    key, sep, value = text.partition("=")
    if not sep or not key.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (an Ultralytics train argument), got {text!r}")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: value is not valid YAML: {exc}") from None


def _cmd_train(a: argparse.Namespace) -> int:
    from flows.train_detector import train_flow
    train_flow(dataset=str(a.dataset), out=str(a.out), stage=a.stage, epochs=a.epochs, imgsz=a.imgsz,
               batch=a.batch, model=a.model, seed=a.seed, registry=str(a.registry) if a.registry else None,
               promote=a.promote, init=a.init, extra_args=dict(a.arg) if a.arg else None, threads=a.threads)
    return 0


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from flows.evaluate import evaluate_flow
    report = evaluate_flow(model=str(a.model), dataset=str(a.dataset), out=str(a.out) if a.out else None)
    sz = report.get("sizing")
    if sz and "dimensions" in sz:
        w = sz["dimensions"].get("board_width") or {}
        print(f"sizing on {sz['images']} photo(s) of the {sz['split']} split: {sz['counts']['matched']} of "
              f"{sz['counts']['truth']} true sign(s) matched, board width median |error| "
              f"{100 * w.get('median_abs_rel', float('nan')):.1f} %; build folder {sz['run']}")
    elif sz:
        print(f"sizing skipped: {sz['skipped']}")
    print(f"evaluation: {report['json']} and {report['parquet']}")
    return 0


def _check_build(a: argparse.Namespace) -> None:
    from signscale.build.run import preflight
    preflight(str(a.images), str(a.out), camera=str(a.camera) if a.camera else None,
              model=str(a.model) if a.model else None)


def _cmd_build(a: argparse.Namespace) -> int:
    from flows.build_assets import build, report_line
    report = build(images=str(a.images), out=str(a.out), camera=str(a.camera) if a.camera else None,
                        model=str(a.model) if a.model else None, workers=a.workers, dask=a.dask,
                        force=a.force, texture=a.texture, batch_size=a.batch_size, executor=a.executor,
                        keep_changed=a.keep_changed, rehash=a.rehash)
    if report is None:
        return 1
    print(report_line(report, str(a.out)))
    return 0


def _cmd_dashboard(a: argparse.Namespace) -> int:
    from flows.dashboard import dashboard_flow
    dashboard_flow(out=str(a.out), runs=[str(r) for r in a.runs], datasets=[str(d) for d in a.datasets],
                   registry=str(a.registry) if a.registry else None)
    return 0


def _cmd_serve(a: argparse.Namespace) -> int:
    from flows.serve import serve
    serve(images=a.images, out=a.out, annotations=str(a.annotations) if a.annotations else None,
          cron=a.cron, retrain_cron=a.retrain_cron, interval_s=a.interval)
    return 0


def _cmd_catalog(a: argparse.Namespace) -> int:
    from flows.catalogs import catalog_build_flow, catalog_validate
    if a.catalog_cmd == "build":
        report = catalog_build_flow(src=str(a.src) if a.src else None, out=str(a.out) if a.out else None)
        for c in report["catalogs"]:
            print(f"{c['src']} -> {c['out']} ({c['rows']} rows)")
        return 0
    problems = catalog_validate(str(a.file), kind=a.kind)
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        print(f"{a.file}: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    print(f"{a.file}: ok")
    return 0


def _cmd_asset(a: argparse.Namespace) -> int:
    from flows.assets import rebuild_assets_flow
    report = rebuild_assets_flow(run_dir=str(a.dir), texture=a.texture, images=str(a.images) if a.images else None,
                                 design_catalog=str(a.design_catalog) if a.design_catalog else None)
    print(f"{report['rebuilt']} asset(s) rebuilt in {report['run_dir']}/assets, {len(report['skipped'])} skipped, "
          f"{len(report['failures'])} failed")
    return 0


def _cmd_suggest(a: argparse.Namespace) -> int:
    from flows.suggest import suggest_flow
    report = suggest_flow(images=str(a.images), to=a.to, out=str(a.out), model=str(a.model) if a.model else None)
    failed = report.get("failed") or []
    named = "; ".join(f"{f['image']}: {f['error']}" for f in failed[:3]) + ("; ..." if len(failed) > 3 else "")
    print(f"{report['images']} image(s): {report['signs']} sign(s), {report['parts']} part(s) suggested, "
          f"{len(failed)} image(s) not read{f' ({named})' if failed else ''}; written: {', '.join(report['written'])}")
    return 0


def _cmd_retrain(a: argparse.Namespace) -> int:
    from flows.retrain import retrain_flow
    retrain_flow(annotations=str(a.annotations), registry=str(a.registry), epochs=a.epochs, imgsz=a.imgsz)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="signscale", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("demo", help="bundled images + shipped models + catalogs → assets and tables")
    s.add_argument("--out", type=Path, default=Path("demo-out"))
    s.set_defaults(fn=_cmd_demo)

    s = sub.add_parser("synth", help="synthetic guide-sign scenes with ground truth")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--n", type=int, required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--width", type=int, default=1280)
    s.add_argument("--height", type=int, default=720)
    s.add_argument("--workers", type=int, default=2, help="render processes (outputs do not depend on it)")
    s.set_defaults(fn=_cmd_synth)

    s = sub.add_parser("convert", help="annotations → validated native set + YOLO datasets")
    s.add_argument("src", type=Path)
    s.add_argument("--from", dest="from_", required=True, choices=["native", "cvat", "labelstudio", "labelme", "coco"])
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--images", type=Path)
    s.add_argument("--label-map", type=Path, help="JSON {tool label: signscale class}")
    s.set_defaults(fn=_cmd_convert, check=_check_out)

    s = sub.add_parser("train", help="CPU training of a part detector, ONNX export, registry row")
    s.add_argument("dataset", type=Path, help="a dataset folder written by convert/synth, or a YOLO data.yaml")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--stage", choices=["scene", "board", "structure", "all", "both"], default="all",
                   help="stage to train; all (default) = every stage the dataset has a YOLO set for; "
                        "both = all (its name from before the structure stage)")
    s.add_argument("--epochs", type=int, default=60)
    s.add_argument("--imgsz", type=int, default=None)
    s.add_argument("--batch", type=int, default=16)
    s.add_argument("--model", default="yolo11n")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--registry", type=Path)
    s.add_argument("--promote", choices=["if-none", "always", "never"], default="if-none",
                   help="promote the new model: when the stage has none yet (default), always, never")
    s.add_argument("--init", help="start from this registered model id (or best.pt) instead of random weights")
    s.add_argument("--threads", type=int, help="torch threads (default: every core; 1 is steadier on shared cores)")
    s.add_argument("--arg", type=_train_arg, action="append", metavar="KEY=VALUE",
                   help="an extra Ultralytics train argument (augmentation etc.), repeatable; recorded in the "
                        "registry row's params")
    s.set_defaults(fn=_cmd_train)

    s = sub.add_parser("evaluate", help="detection metrics (and sizing metrics where truth exists)")
    s.add_argument("--model", type=Path, required=True)
    s.add_argument("dataset", type=Path)
    s.add_argument("--out", type=Path)
    s.set_defaults(fn=_cmd_evaluate, check=_check_out)

    s = sub.add_parser("build", help="bulk sizing-to-mesh over an image folder")
    s.add_argument("images")
    s.add_argument("--out", required=True)
    s.add_argument("--camera", type=Path)
    s.add_argument("--model", type=Path, help="folder with scene.onnx and board.onnx (default: shipped)")
    s.add_argument("--workers", type=int, default=2, help="local worker processes (or threads), one per core")
    s.add_argument("--executor", choices=("processes", "threads"), default="processes",
                   help="where local batches run: worker processes (default; threads with --workers 1 or "
                        "memory:// inputs) or threads of this process")
    s.add_argument("--dask", help="address of a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
    s.add_argument("--force", action="store_true", help="redo images already done")
    s.add_argument("--keep-changed", action="store_true",
                   help="keep the results of images done with other settings (models, catalogs, calibration, "
                        "--texture, their camera row) instead of redoing them")
    s.add_argument("--rehash", action="store_true",
                   help="read and hash every input, also those whose size, times and inode (or object "
                        "version) are unchanged since an earlier build of --out hashed them")
    s.add_argument("--texture", action="store_true", help="put the rectified board photo on the asset")
    s.add_argument("--batch-size", type=int, default=64)
    s.set_defaults(fn=_cmd_build, check=_check_build)

    s = sub.add_parser("dashboard", help="static dataset-quality dashboard")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--runs", type=Path, nargs="*", default=[])
    s.add_argument("--datasets", type=Path, nargs="*", default=[])
    s.add_argument("--registry", type=Path)
    s.set_defaults(fn=_cmd_dashboard)

    s = sub.add_parser("serve", help="scheduled deployments against a Prefect server")
    s.add_argument("--images", required=True, help="image root: a folder or an fsspec URL")
    s.add_argument("--out", required=True, help="run folder: a folder or an fsspec URL")
    s.add_argument("--annotations", type=Path)
    s.add_argument("--cron", default="0 2 * * *")
    s.add_argument("--retrain-cron", default="0 3 * * *")
    s.add_argument("--interval", type=float, help="run every N seconds instead of the crons")
    s.set_defaults(fn=_cmd_serve)

    s = sub.add_parser("catalog", help="compile or validate the parts / design catalogs")
    csub = s.add_subparsers(dest="catalog_cmd", required=True)
    c = csub.add_parser("build", help="compile catalogs/*.csv → Parquet (after validation)")
    c.add_argument("--src", type=Path)
    c.add_argument("--out", type=Path)
    c = csub.add_parser("validate", help="check a parts or design catalog file")
    c.add_argument("file", type=Path)
    c.add_argument("--kind", choices=["parts", "design", "auto"], default="auto")
    s.set_defaults(fn=_cmd_catalog)

    s = sub.add_parser("asset", help="asset operations")
    asub = s.add_subparsers(dest="asset_cmd", required=True)
    c = asub.add_parser("rebuild", help="regenerate GLBs from an edited signs/parts.parquet")
    c.add_argument("dir", type=Path)
    c.add_argument("--texture", action="store_true", help="put the rectified board photo on each board front")
    c.add_argument("--images", type=Path, help="image folder the run's signs.image paths are relative to "
                                               "(needed with --texture)")
    c.add_argument("--design-catalog", type=Path, help="design catalog file (default: the bundled one)")
    s.set_defaults(fn=_cmd_asset)

    s = sub.add_parser("suggest", help="model predictions as pre-annotations for a labelling tool")
    s.add_argument("images", type=Path)
    s.add_argument("--to", required=True, choices=["cvat", "labelstudio", "labelme"])
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--model", type=Path)
    s.set_defaults(fn=_cmd_suggest, check=_check_out)

    s = sub.add_parser("retrain", help="retrain when the annotation set changed; promote if not worse")
    s.add_argument("annotations", type=Path)
    s.add_argument("--registry", type=Path, required=True)
    s.add_argument("--epochs", type=int, default=30)
    s.add_argument("--imgsz", type=int, default=None)
    s.set_defaults(fn=_cmd_retrain)
    return p


class _EngineCrashReportFilter(logging.Filter):
    """Drops from the console what would make a failed command's stderr more than its one line:
    Prefect's reports of a failed flow or task run (``Finished in state Failed(...)``, and the
    crash report with its traceback; a flow's own ``logger.error`` lines stay) and the ephemeral server's tracebacks of being cancelled as the
    process exits (``Error flushing events``, ``CancelledError``), which came on a loaded
    machine even after a run that succeeded.

    :func:`main` prints the one-line reason instead; the records still reach Prefect's API
    handler (the UI keeps the traceback), only the console copy is dropped.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.ERROR:
            return True
        if record.name.startswith(("prefect.flow_runs", "prefect.task_runs")):
            # the engine's reports of a failed run; a flow's own logger.error lines stay
            return not (record.exc_info is not None or str(record.msg).startswith("Finished in state"))
        exc = record.exc_info[1] if record.exc_info else None
        import asyncio

        cancelled = isinstance(exc, asyncio.CancelledError) or (exc is not None and any(
            isinstance(e, asyncio.CancelledError) for e in getattr(exc, "exceptions", ())))
        return not (record.name.startswith("prefect.server") and cancelled)


def _quiet_crash_reports() -> None:
    try:
        from prefect.logging.configuration import ensure_logging_setup
    except ImportError:  # pragma: no cover - prefect is a dependency
        return
    ensure_logging_setup()
    for h in logging.getLogger().handlers:
        if isinstance(h, logging.StreamHandler) and not any(isinstance(f, _EngineCrashReportFilter) for f in h.filters):
            h.addFilter(_EngineCrashReportFilter())


def main(argv: list[str] | None = None) -> int:
    configure_offline()
    args = build_parser().parse_args(argv)
    fn: Callable[[argparse.Namespace], int] = args.fn
    try:
        check = getattr(args, "check", None)
        if check is not None:  # the command's whole-run checks, before Prefect loads (seconds)
            check(args)
        _quiet_crash_reports()  # stderr of a failed run: exactly the one line printed below
        return fn(args)
    except KeyboardInterrupt:
        print("signscale: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # one-line reason for whole-run failures
        name = type(exc).__name__
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else name
        print(f"signscale {args.cmd}: {name}: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
