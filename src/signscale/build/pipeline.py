"""One image end to end: load → detect → size → assemble → table rows.

:func:`process_image` never raises for a bad item: every problem becomes a failure row with
the stage it happened in (``load``, ``camera``, ``detect``, ``size``, ``assemble``; a worker
process that dies on an image is recorded as ``worker`` by :mod:`.workers`).
"""

from __future__ import annotations

import hashlib
import os
import sys
import threading
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..assemble.spec import SIGN_LEVEL, basis_detail_json
from ..hashing import stat_stamp, sha256_file_stamped
from ..workspace import RunDir
from .cameras import CameraTable
from .inputs import InputItem, content_key, read_bytes, read_failure
from .load import MAX_BYTES, ImageLoadError, decode_image

STAGES = ("load", "camera", "detect", "size", "assemble")


@dataclass
class BuildContext:
    """Everything a worker needs to process images (loaded once per worker process)."""

    run: RunDir
    models_dir: Path
    cameras: CameraTable
    texture: bool = False
    camera_height_m: float = 1.5
    #: :func:`files_digest` of the detector, catalog and calibration files as the build process
    #: saw them when it keyed the work ("" : not checked)
    files: str = ""

    def resources(self, refresh: bool = False) -> dict[str, Any]:
        """Detectors and catalogs, loaded lazily once per process and shared by threads
        (``refresh``: see :func:`load_resources`)."""
        return load_resources(self.models_dir, refresh)

    def check_resources(self) -> None:
        """Once per batch, on the worker: forget this process's detectors and catalogs when
        their files changed since it loaded them (a long-lived worker: a Dask worker, a warm
        pool, after a model promotion), so the batch loads the current ones; and refuse a batch
        when those files are not the ones the build keyed its work with
        (:class:`ResourcesChangedError`), rather than record results of one model as done
        with another."""
        forget_stale_resources(self.models_dir)
        if self.files:
            here = files_digest(self.models_dir)
            if here != self.files:
                raise ResourcesChangedError(
                    f"the detector, catalog or calibration files under {self.models_dir} on this worker are "
                    f"not the ones the build started with (digest {here[:12]} against {self.files[:12]}): "
                    "a model promoted during the build, or a Dask worker with other files; rerun the build")

    def for_items(self, items) -> "BuildContext":
        """This context with only the camera rows of ``items`` (each has ``.rel``): what is
        sent with a batch to a worker process or Dask worker, whatever the camera file's size."""
        return replace(self, cameras=self.cameras.subset(it.rel for it in items))


def _result_files(models_dir: Path) -> list[Path]:
    """The files whose content decides an image's results: the detectors, the catalogs that
    loading reads and the sizing calibration."""
    from ..catalogs.io import default_catalog_path
    from ..size.config import calibration_path

    return [Path(models_dir) / f"{stage}.onnx" for stage in ("scene", "board", "structure")] + \
        [default_catalog_path("parts"), default_catalog_path("design"), calibration_path()]


class ResourcesChangedError(RuntimeError):
    """A worker's detector, catalog or calibration files are not the build's."""


def _file_digests(models_dir: Path) -> Iterator[tuple[str, bytes]]:
    """(name, sha256 or ``absent``) of each of :func:`_result_files`, hashed once per process
    while their stat stamps stay (:func:`~signscale.hashing.sha256_file_stamped`)."""
    for f in _result_files(models_dir):
        yield f.name, sha256_file_stamped(f).encode() if f.is_file() else b"absent"


def files_digest(models_dir: Path) -> str:
    """The content of the files that decide an image's results, as one digest."""
    h = hashlib.sha256()
    for name, digest in _file_digests(models_dir):
        h.update(f"{name}\0".encode() + digest)
    return h.hexdigest()


def settings_digest(models_dir: Path, texture: bool = False, camera_height_m: float = 1.5) -> str:
    """What, besides an image and its camera row, decides its results: the detector files,
    the catalogs and the sizing calibration (by content), ``texture``, the camera height
    prior and the package version (a release's code; while developing, ``--force``). A build
    records it per image (the work key, :func:`signscale.build.run.work_key`). The files are
    hashed once per process while their stat stamps stay (:func:`~signscale.hashing.sha256_file_stamped`)."""
    from .. import __version__

    h = hashlib.sha256(f"signscale {__version__}\0texture {texture}\0camera_height {camera_height_m!r}\0".encode())
    for name, digest in _file_digests(models_dir):
        h.update(f"{name}\0".encode())
        h.update(digest)
    return h.hexdigest()


_RESOURCES: dict[str, tuple[tuple, dict[str, Any]]] = {}  # models folder → (files' stamp, resources)


def _stamp(models_dir: Path) -> tuple:
    return tuple(stat_stamp(f.stat()) if f.is_file() else None for f in _result_files(models_dir))


def pin_process_threads(n: int = 1) -> None:
    """Size this process's native thread pools for a build worker: ``n`` OpenCV threads, and
    ``n`` OpenMP threads for what starts OpenMP later (``OMP_NUM_THREADS``, unless set). The
    detectors' onnxruntime sessions take their own ``intra_op_threads`` (1 by default).

    A build worker is one of many running at once (one per core), so OpenCV's own pool, one
    thread per core of the machine in every worker, only oversubscribes the cores: measured on
    the bundled samples (one process, 64 images), 76.0–76.6 CPU ms per image with OpenCV's
    2 threads on 2 cores against 68.8–69.9 with one; the same results."""
    import cv2

    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    cv2.setNumThreads(int(n))


_DASK_PINNED = threading.Event()


def pin_threads_on_dask_worker() -> bool:
    """:func:`pin_process_threads` (one thread) once per process when this runs in a Dask
    worker, whose processes the cluster started without it (the local worker processes pin
    theirs when they start, :mod:`.workers`; the build process itself is left as it is).
    Returns whether this process is a Dask worker."""
    if _DASK_PINNED.is_set():
        return True
    distributed = sys.modules.get("distributed")  # imported by every Dask worker, else not one
    if distributed is None:
        return False
    try:
        distributed.get_worker()
    except ValueError:  # not inside a worker
        return False
    pin_process_threads(1)
    _DASK_PINNED.set()
    return True


def forget_stale_resources(models_dir: Path) -> bool:
    """Drop this process's cached resources of ``models_dir`` when their files changed since
    they were loaded (their stat stamps); the next :func:`load_resources` loads them afresh.
    Returns whether they were dropped."""
    entry = _RESOURCES.get(str(models_dir))
    if entry is None or entry[0] == _stamp(models_dir):
        return False
    _RESOURCES.pop(str(models_dir), None)
    return True


def load_resources(models_dir: Path, refresh: bool = False) -> dict[str, Any]:
    """The detectors of ``models_dir`` and the catalogs, loaded once per process (cached).

    ``refresh`` (once per build, not per image): load them afresh when the files changed since
    (their stat stamps: :func:`~signscale.hashing.stat_stamp`), so a long-lived process picks
    up a promoted model or a recompiled catalog."""
    key = str(models_dir)
    entry = _RESOURCES.get(key)
    if entry is not None and refresh and entry[0] != _stamp(models_dir):
        entry = None
    if entry is None:
        stamp = _stamp(models_dir)  # before loading: files changed meanwhile are loaded next time
        from ..catalogs import load_design_catalog, load_parts_catalog
        from ..detect.onnx import load_detectors
        from ..size import SizingConfig

        res = {"stages": load_detectors(models_dir), "parts_catalog": load_parts_catalog(),
               "design_catalog": load_design_catalog(), "sizing_config": SizingConfig.default()}
        _RESOURCES[key] = entry = (stamp, res)
    return entry[1]


@dataclass
class ImageResult:
    key: str
    image: str
    sha256: str | None
    signs: list[dict] = field(default_factory=list)
    parts: list[dict] = field(default_factory=list)
    signals: list[dict] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)
    assets: dict[str, bytes] = field(default_factory=dict)  # asset path (relative to the run) → GLB
    seconds: dict[str, float] = field(default_factory=dict)


def fail_result(res: ImageResult, stage: str, error: str, message: str) -> ImageResult:
    res.failures.append({"image": res.image, "stage": stage, "error": error,
                         "message": message.strip().splitlines()[0][:500] if message.strip() else error,
                         "input_sha256": res.sha256})
    return res


def _iv(iv, attr: str = "value"):
    v = None if iv is None else getattr(iv, attr)
    return None if v is None else float(v)


def sign_row(est, image: str, sha: str, asset: str | None, camera_source: str, geo: dict | None) -> dict:
    """The ``signs`` row of one SignEstimate."""
    board = next((p for p in est.parts if p.part == "board"), None)
    quad = None if board is None or board.quad is None else [float(v) for v in np.asarray(board.quad).reshape(-1)]
    row = {
        "image": image, "sign_id": est.sign_id,
        "road_class": est.road_class, "structure_type": est.structure_type, "design_id": est.design_id,
        "basis": est.basis, "distance_m": _iv(est.distance),
        "asset": asset, "status": est.status, "size_class": est.size_class,
        "char_height_mm": est.char_height_mm, "confidence": est.confidence,
        "camera_source": camera_source, "board_quad": quad,
        "basis_detail": basis_detail_json(est.basis_detail),
        "lat": (geo or {}).get("lat"), "lon": (geo or {}).get("lon"), "heading_deg": (geo or {}).get("heading_deg"),
        "input_sha256": sha,
    }
    for dim, (col, _) in SIGN_LEVEL.items():  # each with its interval: what the asset is made from
        iv = getattr(est, dim, None)
        row.update({col: _iv(iv), f"{col[:-2]}_lo_m": _iv(iv, "lo"), f"{col[:-2]}_hi_m": _iv(iv, "hi")})
    return row


def part_rows(est) -> list[dict]:
    """The ``parts`` rows of one SignEstimate (detected and design-inferred parts)."""
    out = []
    for p in est.parts:
        row: dict[str, Any] = {"sign_id": est.sign_id, "part_id": p.part_id, "part": p.part, "source": p.source,
                               "confidence": None if p.confidence is None else float(p.confidence),
                               "x1": None, "y1": None, "x2": None, "y2": None, "quad": None}
        if p.quad is not None:
            q = np.asarray(p.quad, dtype=float).reshape(4, 2)
            row.update(x1=float(q[:, 0].min()), y1=float(q[:, 1].min()), x2=float(q[:, 0].max()),
                       y2=float(q[:, 1].max()), quad=[float(v) for v in q.reshape(-1)])
        for dim in ("width", "height", "diameter", "length"):
            iv = p.dims.get(dim)
            row[f"{dim}_m"] = _iv(iv)
            row[f"{dim}_lo_m"] = _iv(iv, "lo")
            row[f"{dim}_hi_m"] = _iv(iv, "hi")
        out.append(row)
    return out


def process_image(item: InputItem, ctx: BuildContext) -> ImageResult:
    """Run the whole pipeline on one input; bad input becomes failure rows, never an exception."""
    import time

    res = ImageResult(key=item.rel, image=item.rel, sha256=None)
    if item.problem:
        return fail_result(res, "load", "unreadable", f"{item.rel}: {item.problem}")
    t0 = time.perf_counter()
    try:
        data = read_bytes(item, MAX_BYTES)
    except Exception as exc:
        why = read_failure(item, exc)
        if why is None:
            raise
        return fail_result(res, "load", "unreadable", f"{item.rel}: {why}")
    res.sha256, res.key = content_key(item.rel, data)
    try:
        img = decode_image(data, item.rel)
    except ImageLoadError as exc:
        return fail_result(res, "load", exc.kind, str(exc))
    except Exception as exc:  # a decoder's own error: this image's row, the batch goes on
        return fail_result(res, "load", "decode_error", f"{item.rel}: {type(exc).__name__}: {exc}")
    del data
    res.seconds["load"] = time.perf_counter() - t0

    try:
        camera = ctx.cameras.camera_for(item.rel, img.width, img.height, img.exif)
    except ValueError as exc:
        return fail_result(res, "camera", "bad_camera", str(exc))

    t0 = time.perf_counter()
    try:
        r = ctx.resources()
        from ..detect.onnx import TwoStageConfig

        # sign ids: <first 16 hex of the input key>-<k>, boards left to right → stable across runs
        observations = r["stages"].detect(img.bgr, TwoStageConfig(sign_id_prefix=res.key[:16]))
    except Exception as exc:  # a failing stage is recorded, the batch goes on
        return fail_result(res, "detect", type(exc).__name__, f"{exc}\n{traceback.format_exc(limit=1)}")
    res.seconds["detect"] = time.perf_counter() - t0
    horizon, horizon_found = None, False
    for obs in observations:
        t0 = time.perf_counter()
        try:
            if not horizon_found:  # once per photo, for all its signs
                from ..size.estimate import photo_horizon

                horizon, horizon_found = photo_horizon(img.bgr, camera, r["sizing_config"]), True
            est = estimate_detected_sign(obs, camera, r["parts_catalog"], r["design_catalog"], img.bgr,
                                         camera_height_m=ctx.camera_height_m, config=r["sizing_config"],
                                         horizon=horizon)
        except Exception as exc:
            fail_result(res, "size", type(exc).__name__, f"sign {obs.sign_id}: {exc}")
            continue
        res.seconds["size"] = res.seconds.get("size", 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()
        asset = None
        geo = None
        if est.status != "failed":
            try:
                asset, glb, geo, signal = _assemble(est, img, obs, ctx)
                res.assets[asset] = glb
                res.signals.append(signal)
            except Exception as exc:
                fail_result(res, "assemble", type(exc).__name__, f"sign {obs.sign_id}: {exc}")
                asset = None
        res.seconds["assemble"] = res.seconds.get("assemble", 0.0) + time.perf_counter() - t0
        if not any(p.part == "board" for p in est.parts):
            # a sign the engine could not size (e.g. edge-on) still records the board it was
            # detected from, so every signs row has its parts rows
            from ..size.model import PartEstimate

            est.parts.insert(0, PartEstimate(obs.board.part_id, "board", obs.board.source, obs.board.confidence,
                                             obs.board.quad, {}))
        res.signs.append(sign_row(est, item.rel, res.sha256, asset, camera.source, geo))
        res.parts.extend(part_rows(est))
    return res


#: Search bands (px, in order) of the corner refinement tried again on a detected board whose
#: quad the sizing engine refused as off the board's edges (the detector's own refinement
#: searches 5–9 px). Chosen on the validation scenes (seed 6001, 200 scenes: 62 refused quads;
#: 25 px alone rescued 31, 12 then 25 px 36, 15 / 25 / 40 px 39 at a quarter more time).
QUAD_RESCUE_SEARCH_PX = (12.0, 25.0)
#: A refined-again quad is sized only when the engine's quad check is conclusive (``consistent``)
#: and every inside strip is at least this much board colour (the first check asks 40 %). On the
#: validation scenes 6 of the 36 rescued quads were below 60 %, 3 of them 20–58 % off in size;
#: on the real street photos (no guide board) the plain rescue turned 4 refused false boards
#: into phantom assets, an unchecked one and two below 60 % among them.
QUAD_RESCUE_MIN_INSIDE = 0.6


def requad(obs, quad):
    """``obs`` with board quad ``quad``: its board-frame parts are moved to the image frame
    through the old quad's homography (they were found on the old quad's rectified crop)."""
    from ..geometry.homography import apply_homography, board_homography

    h = board_homography(obs.board.quad)
    parts = [replace(o, quad=apply_homography(h, o.quad), frame="image") if o.frame == "board" else o
             for o in obs.parts]
    attrs = {**obs.board.attributes, "quad_source": "rescued"}  # its own dict: obs keeps its attributes
    return replace(obs, board=replace(obs.board, quad=np.asarray(quad, float), frame="image", attributes=attrs),
                   parts=parts)


def estimate_detected_sign(obs, camera, parts_catalog, design_catalog, image, **sizing):
    """:func:`signscale.size.estimate_sign` of a detected sign, with one rescue: a board quad the
    engine refuses as off the board's edges (``failed:board_quad_off_edges``) is refined again
    from where it is with the wider search bands of :data:`QUAD_RESCUE_SEARCH_PX`, and the first
    refined quad the engine accepts with a clear check (:data:`QUAD_RESCUE_MIN_INSIDE`) is sized
    (``basis_detail.quad_rescue``: the band, the refused quad and why it was refused). Otherwise
    the refusal stands, with the bands tried and why each was not taken. ``sizing``: the keyword
    arguments of :func:`signscale.size.estimate_sign` (``camera_height_m``, ``config``, ``horizon``)."""
    from ..detect.corners import refine_board_quad
    from ..size import estimate_sign

    est = estimate_sign(obs, camera, parts_catalog, design_catalog, image, **sizing)
    if est.basis != "failed:board_quad_off_edges" or image is None:
        return est
    tried = []
    for search in QUAD_RESCUE_SEARCH_PX:
        res = refine_board_quad(image, obs.board.quad, search_px=search)
        if res.status != "refined":
            tried.append({"search_px": search, "outcome": f"not refined: {res.reason}"})
            continue
        again = estimate_sign(requad(obs, res.quad), camera, parts_catalog, design_catalog, image, **sizing)
        if again.status == "failed":
            tried.append({"search_px": search, "outcome": again.basis})
            continue
        check = again.basis_detail.get("board_quad_check") or {}
        verdict = check.get("verdict")
        # edges whose strips leave the photo are not checked (inside None); none checked: not clear
        inside = min((e["inside"] for e in (check.get("edges") or {}).values() if e.get("inside") is not None),
                     default=0.0)
        if verdict != "consistent":
            tried.append({"search_px": search, "outcome": f"quad check {verdict}"})
            continue
        if inside < QUAD_RESCUE_MIN_INSIDE:
            tried.append({"search_px": search, "outcome": f"quad check {verdict}, least inside board colour "
                                                         f"{inside:.2f} < {QUAD_RESCUE_MIN_INSIDE}"})
            continue
        again.basis_detail["quad_rescue"] = {
            "search_px": search, "tried_before": tried, "refused_quad": np.round(obs.board.quad, 2).tolist(),
            "refused_because": est.basis_detail.get("error"),
            "corner_shift_px": [round(float(v), 2) for v in res.shift_px]}
        return again
    est.basis_detail["quad_rescue"] = {"tried": tried}
    return est


def _assemble(est, img, obs, ctx: BuildContext):
    from ..assemble import asset_glb, geo_place, read_exif_gps, signal_record, spec_from_estimate

    geo = None
    gps = read_exif_gps(img.exif) if img.exif.get("GPS") else None
    if gps and est.tvec is not None:
        lat, lon, heading = geo_place(gps["lat"], gps["lon"], gps.get("heading_deg"), est.tvec)
        geo = {"lat": lat, "lon": lon, "heading_deg": heading}
    spec = spec_from_estimate(est, **({"lat": geo["lat"], "lon": geo["lon"], "heading_deg": geo["heading_deg"]}
                                      if geo else {}))
    texture = None
    if ctx.texture:
        from ..assemble import board_texture

        # the quad the sign was sized on (a refused quad refined again differs from obs's)
        quad = next((p.quad for p in est.parts if p.part == "board" and p.quad is not None), obs.board.quad)
        texture = board_texture(img.bgr, quad, spec)
    rel = ctx.run.asset_rel(est.sign_id)
    glb = asset_glb(spec, texture=texture)
    signal = signal_record(spec, geo=geo)
    return rel, glb, geo, signal
