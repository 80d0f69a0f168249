"""Asset flows: ``signscale asset rebuild DIR`` and the per-sign asset task of the bulk build.

* :func:`make_asset_task` — a Prefect task: one sign (a ``StructureSpec`` or the sizing
  engine's ``SignEstimate``) → ``DIR/assets/<sign_id>.glb`` (atomic) + its ``signals`` row.
* :func:`rebuild_assets_flow` — regenerates every asset of a run folder from its (edited)
  ``signs.parquet`` / ``parts.parquet`` with :func:`signscale.assemble.rebuild.rebuild_from_tables`,
  rewrites ``signals.parquet`` / ``signals.xodr.xml``, sets ``signs.asset``, appends
  ``stage='assemble'`` failures, and publishes its report as the markdown artifact
  ``asset-rebuild``.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from signscale import schema
from signscale.assemble import (StructureSpec, asset_glb, board_texture, signal_record, signals_xml,
                                spec_from_estimate)
from signscale.assemble.rebuild import check_sign_id, rebuild_from_tables
from signscale.workspace import RunDir, safe_join


@task(name="make-asset", cache_policy=NO_CACHE)
def make_asset_task(source: Any, run_dir: str, texture: np.ndarray | None = None,
                    geo: dict | None = None, sign_code: str | None = None) -> dict:
    """Build one sign's GLB into ``run_dir/assets/<sign_id>.glb`` and return its summary.

    Args:
        source: a :class:`~signscale.assemble.StructureSpec` or a
            :class:`~signscale.size.model.SignEstimate` (converted by ``spec_from_estimate``).
        run_dir: the run folder (:class:`~signscale.workspace.RunDir`).
        texture: optional RGB board texture (:func:`~signscale.assemble.board_texture`).
        geo: optional ``{"lat", "lon", "heading_deg"}`` (from :func:`~signscale.assemble.geo_place`)
            stored in the asset's extras and the signal row.
        sign_code: optional 標識令 number for the OpenDRIVE type/subtype.

    Returns:
        ``{"sign_id", "asset" (path relative to run_dir), "bytes", "seconds", "signal" (a
        ``signals`` row)}``.

    Raises:
        SpecError: the sign cannot be assembled (the caller records a failure row).
    """
    t0 = time.perf_counter()
    spec = source if isinstance(source, StructureSpec) else spec_from_estimate(source)
    if geo:
        spec = replace(spec, lat=geo.get("lat"), lon=geo.get("lon"), heading_deg=geo.get("heading_deg"))
    check_sign_id(spec.sign_id)
    run = RunDir(Path(run_dir))
    glb = asset_glb(spec, texture=texture)
    schema.atomic_write_bytes(run.asset(spec.sign_id), glb)
    return {"sign_id": spec.sign_id, "asset": run.asset_rel(spec.sign_id), "bytes": len(glb),
            "seconds": round(time.perf_counter() - t0, 4), "signal": signal_record(spec, sign_code=sign_code)}


def _texture_loader(images: str):
    """``(sign_row, spec) -> RGB texture`` reading the photo under ``images`` (local folder)."""
    from signscale.build.load import decode_image

    root = Path(images)
    if not root.is_dir():
        raise FileNotFoundError(f"images folder not found: {images} (needed for --texture)")

    def load(row: dict, spec: StructureSpec) -> np.ndarray:
        quad = row.get("board_quad")
        if quad is None:
            raise ValueError("signs.board_quad is null: no board quad to rectify")
        path = safe_join(root, str(row.get("image") or ""))
        img = decode_image(path.read_bytes(), str(row.get("image")))
        return board_texture(img.bgr, quad, spec, channels="bgr")

    return load


@task(name="rebuild-assets", cache_policy=NO_CACHE)
def rebuild_task(run_dir: str, texture: bool, images: str | None, design_catalog: str | None) -> dict:
    """Read the run's tables, rebuild, write the outputs; returns the report dict."""
    from signscale.build.run import BuildLock
    from signscale.catalogs import load_design_catalog

    t0 = time.perf_counter()
    run = RunDir(Path(run_dir))
    if not run.signs.is_file():
        raise FileNotFoundError(f"{run.signs} not found: {run_dir} is not a signscale build folder")
    if texture and not images:
        raise ValueError("--texture needs --images DIR: the folder the run's signs.image paths are relative to")
    with BuildLock(run):
        signs = schema.read_table(run.signs, "signs").to_pylist()
        parts = schema.read_table(run.parts, "parts").to_pylist() if run.parts.is_file() else []
        designs = {}
        if any(r.get("design_id") for r in signs):
            designs = {r.design_id: r for r in load_design_catalog(design_catalog)}
        res = rebuild_from_tables(signs, parts, designs,
                                  texture_for=_texture_loader(images) if texture else None)
        for sid, glb in res.assets.items():
            schema.atomic_write_bytes(run.asset(sid), glb)
        removed = []
        for sid in res.failed_ids:
            if sid in res.assets:
                continue  # a duplicate row failed; the first row's asset stands
            p = run.asset(sid)
            if p.is_file():  # the old GLB no longer matches the table
                p.unlink()
                removed.append(run.asset_rel(sid))
        changed = False
        for r in signs:
            new = run.asset_rel(r["sign_id"]) if r.get("sign_id") in res.assets else None
            if r.get("asset") != new:
                r["asset"] = new
                changed = True
        if changed:
            schema.write_table(signs, run.signs, "signs")
        schema.write_table(res.signals, run.signals, "signals")
        schema.atomic_write_text(run.signals_xml, signals_xml(res.signals))
        if res.failures:
            old = schema.read_table(run.failures, "failures").to_pylist() if run.failures.is_file() else []
            keep = [f for f in old if f.get("stage") != "assemble"]
            schema.write_table(keep + res.failures, run.failures, "failures")
    return {"run_dir": str(run.root), "signs": len(signs), "rebuilt": len(res.assets),
            "assets": sorted(run.asset_rel(s) for s in res.assets), "skipped": res.skipped,
            "failures": res.failures, "conflicts": res.conflicts, "removed_assets": removed,
            "textured": bool(texture), "seconds": round(time.perf_counter() - t0, 3)}


def _markdown(report: dict) -> str:
    lines = [f"# asset rebuild → `{report['run_dir']}`", "", "| metric | value |", "|---|---|"]
    for k in ("signs", "rebuilt", "textured", "seconds"):
        lines.append(f"| {k} | {report[k]} |")
    lines.append(f"| skipped | {len(report['skipped'])} |")
    lines.append(f"| failures | {len(report['failures'])} |")
    if report["failures"]:
        lines += ["", "| error | message |", "|---|---|"]
        lines += [f"| {f['error']} | {f['message'].replace('|', '/')} |" for f in report["failures"]]
    if report["conflicts"]:
        lines += ["", "Table conflicts (the signs value was used):", ""] + [f"- {c}" for c in report["conflicts"]]
    return "\n".join(lines)


@flow(name="asset-rebuild")
def rebuild_assets_flow(run_dir: str, texture: bool = False, images: str | None = None,
                        design_catalog: str | None = None) -> dict:
    """Regenerate ``run_dir/assets/<sign_id>.glb`` from the run's edited tables.

    Args:
        run_dir: a folder written by ``signscale build``.
        texture: put the rectified board photo on each board front (needs ``images``).
        images: the image folder the run's ``signs.image`` paths are relative to.
        design_catalog: design catalog file (default: the bundled one).

    Returns:
        ``{"run_dir", "signs", "rebuilt", "assets", "skipped", "failures", "conflicts",
        "removed_assets", "textured", "seconds"}``.
    """
    report = rebuild_task(run_dir, texture, images, design_catalog)
    create_markdown_artifact(markdown=_markdown(report), key="asset-rebuild",
                             description="signscale asset rebuild report")
    return report
