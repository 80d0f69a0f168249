"""Benchmark of the sizing engine (issue 6) on held-out synthetic scenes.

Usage::

    python bench/bench_sizing.py [--n 500] [--seed 6006] [--calib-n 200] [--calib-seed 6001]
                                 [--calibrate] [--cache DIR] [--workers 2] [--detections FILE]
                                 [--fit-pitch]

What it does, in one run:

1. renders (or reuses, in ``--cache``) two synthetic sets with ``flows.synthesize.synthesize``:
   a **validation** set (``--calib-seed``) and the **held-out test** set (``--seed``);
2. ``--calibrate``: sizes the validation set with calibration factor 1 and fits the factors
   k_ok / k_fallback so that 90 % of |log(estimate / truth)| fall within k · 1.645 σ (σ = the
   engine's own 1-σ), board width and height pooled (the fail-safe's cases come from the clean
   set plus a 30 %-corrupted copy of it, as it rarely triggers on clean scenes); writes
   ``data/sizing_calibration.json``;
3. sizes the test set with the (fitted) calibration in these modes, all **oracle parts**
   (annotations, so sizing error is measured apart from detection error):

   * ``signscale`` — :func:`signscale.size.estimate_sign` (through the bulk build's
     :func:`signscale.build.pipeline.estimate_detected_sign`: a detected quad refused as off the
     board's edges is refined again with wider bands) with the camera of each image from
     the set's camera file ``cameras.csv`` (written by the synth, or here from the truth's
     camera columns for sets rendered before: the intrinsics and the ``mount`` — ``vehicle``
     for dash cameras, ``handheld`` for phones — as a user would give them, read by
     :func:`signscale.build.cameras.read_camera_file`), the photo, and the documented
     camera-height prior 1.5 m (not the scene's true camera height);
   * ``signscale, mount not given`` — the same cameras without the ``mount`` (the pitch from
     the board's tilt only, as for a user who gives no camera kind);
   * ``signscale, no intrinsics`` — camera None;
   * ``catalog prior`` — baseline: median board W and H of the design records of the sign's
     (true) road class;
   * ``paper, no fail-safe`` — baseline: :func:`signscale.size.estimate_no_failsafe` (the most
     confident reference only, fixed H300/H500, road class from the colour);
   * ``… 30 % corrupted`` — both methods again with 30 % of the reference parts corrupted
     (half of those: one box edge shifted by 25–60 % of the box size; the other half:
     relabelled as another reference class), same corruption for both;

4. prints a markdown table and writes it to ``bench/results/sizing.md`` (plus
   ``bench/results/sizing.json`` with every number), with what lies beyond the p90 bar's
   tolerance for the first method (:func:`p90_breakdown`: a wrong size class, a board quad
   that misses part of the board, a right class off for another reason; across those, the cut
   boards, :func:`quad_inset`).

``--set FIELD=JSON`` (repeatable) overrides a :class:`~signscale.size.SizingConfig` field for
the test-set runs, for A/B comparisons (``--set cut_censor=true``).

``--detections FILE`` (hook for the detected-parts bar, needs trained detectors): a
``detections`` table (schema ``detections``) of the test images is used instead of the
annotations; parts are grouped with the board whose image quad contains their centre
(board-frame parts only when the image has one board).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO))

from signscale import schema  # noqa: E402
from signscale.annotate import native  # noqa: E402
from signscale.catalogs import load_design_catalog, load_parts_catalog  # noqa: E402
from signscale.catalogs.design_rules import STK_DIAMETERS_MM  # noqa: E402
from signscale.build.cameras import read_camera_file  # noqa: E402
from signscale.build.pipeline import estimate_detected_sign  # noqa: E402
from signscale.geometry.camera import Camera  # noqa: E402
from signscale.geometry.quad import quad_sides  # noqa: E402
from signscale.size import SizingConfig, estimate_no_failsafe, observations_from_annotations  # noqa: E402
from signscale.size.config import Z90, calibration_path  # noqa: E402
from signscale.size.model import Observation, SignObservation  # noqa: E402
from signscale.workspace import DatasetDir  # noqa: E402

REF_KINDS = ("arrow", "route_shield", "text_line")


def camera_file(ds: DatasetDir) -> Path:
    """The set's camera file (``cameras.csv``); written from the truth's camera columns
    (:func:`signscale.synth.batch.write_camera_file`) when the set was rendered without one."""
    path = Path(ds.root) / "cameras.csv"
    if not path.is_file():
        from signscale.synth.batch import write_camera_file
        write_camera_file(schema.read_table(ds.truth, "truth"), path)
    return path


def ensure_dataset(root: Path, n: int, seed: int, workers: int) -> DatasetDir:
    ds = DatasetDir(root)
    if ds.truth.is_file() and ds.annotations.is_file():
        rep = json.loads((root / "synth_report.json").read_text()) if (root / "synth_report.json").is_file() else {}
        if rep.get("n_requested") == n and rep.get("seed") == seed:
            camera_file(ds)
            return ds
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from flows.synthesize import synthesize
    t0 = time.perf_counter()
    synthesize(str(root), n, seed, workers=workers)
    print(f"[bench] rendered {n} scenes (seed {seed}) in {time.perf_counter() - t0:.0f}s", file=sys.stderr)
    camera_file(ds)
    return ds


def corrupt(obs: SignObservation, rng: np.random.Generator, frac: float = 0.3) -> SignObservation:
    """A copy of ``obs`` with ``frac`` of its reference parts corrupted (see module doc)."""
    parts = []
    for p in obs.parts:
        q = Observation(p.part, p.quad.copy(), p.frame, p.confidence, p.source, p.part_id, dict(p.attributes))
        if p.part in REF_KINDS and rng.random() < frac:
            if rng.random() < 0.5:
                w = q.quad[1, 0] - q.quad[0, 0]
                h = q.quad[3, 1] - q.quad[0, 1]
                k = rng.uniform(0.25, 0.6) * (1 if rng.random() < 0.5 else -1)
                edge = rng.integers(4)
                if edge == 0:
                    q.quad[[1, 2], 0] += k * w
                elif edge == 1:
                    q.quad[[2, 3], 1] += k * h
                elif edge == 2:
                    q.quad[[0, 3], 0] -= k * w
                else:
                    q.quad[[0, 1], 1] -= k * h
                q.attributes["corrupted"] = "shifted_edge"
            else:
                others = [c for c in REF_KINDS if c != p.part]
                q.part = str(rng.choice(others))
                q.attributes["corrupted"] = f"mislabelled_{p.part}"
        parts.append(q)
    return SignObservation(obs.sign_id, obs.board, parts, obs.image_width, obs.image_height)


def observations_from_detections(path: Path) -> dict[str, list[SignObservation]]:
    """Detected parts grouped into signs per image (see module doc)."""
    from signscale.geometry.quad import Quad
    t = schema.read_table(path, "detections").to_pylist()
    by_img: dict[str, list[dict]] = {}
    for r in t:
        by_img.setdefault(r["image"], []).append(r)
    out: dict[str, list[SignObservation]] = {}
    for img, rows in by_img.items():
        def quad(r):
            return np.asarray(r["quad"], float).reshape(4, 2) if r.get("quad") else Quad.from_box(
                r["x1"], r["y1"], r["x2"], r["y2"]).points
        boards = [r for r in rows if r["part"] == "board"]
        signs = [SignObservation(f"{img}-{b['det_id']}", Observation("board", quad(b), "image", b["confidence"],
                                                                     "detected", b["det_id"]), [], 0, 0) for b in boards]
        for r in rows:
            if r["part"] == "board" or not signs:
                continue
            o = Observation(r["part"], quad(r), r["frame"], r["confidence"], "detected", r["det_id"])
            if r["frame"] == "board":
                if len(signs) == 1:
                    signs[0].parts.append(o)
                continue
            c = o.quad.mean(axis=0)
            best = min(signs, key=lambda s: float(np.linalg.norm(s.board.quad.mean(axis=0) - c)))
            best.parts.append(o)
        out[img] = signs
    return out


def detection_cache_path(ds: DatasetDir, detector: Path) -> Path:
    """Where the detector's output on a rendered set is kept: next to the set, named by a hash
    of the model files (other models, other file). The detection *code* is not in the name:
    delete the file after changing it."""
    import hashlib
    h = hashlib.sha256()
    for f in sorted(Path(detector).glob("*.onnx")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return Path(ds.root) / f"detections-{h.hexdigest()[:12]}.pkl"


def quad_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two convex quads (image px)."""
    import cv2
    a, b = np.asarray(a, np.float32).reshape(4, 2), np.asarray(b, np.float32).reshape(4, 2)
    try:
        inter, _ = cv2.intersectConvexConvex(a, b)
    except cv2.error:
        return 0.0
    union = abs(cv2.contourArea(a)) + abs(cv2.contourArea(b)) - inter
    return float(inter / union) if union > 0 else 0.0


#: A detected board is the truth board it overlaps by at least this IoU (one to one, best first).
MATCH_IOU = 0.5


def match_boards(signs: list[SignObservation], truths: list[dict], stats: dict | None = None) -> list[tuple]:
    """Detected signs paired with the truth boards of their image by quad IoU (greedy, best first,
    one to one, IoU >= :data:`MATCH_IOU`). A detection without a truth board (a false board, a
    duplicate, or a quad covering part of a board or two boards) gets None: its size is not a
    sizing error but a detection error, counted in ``stats`` (``unmatched``; ``missed``: truth
    boards without a detection)."""
    iou = np.array([[quad_iou(s.board.quad, np.asarray(t["board_quad"]).reshape(4, 2)) for t in truths]
                    for s in signs]).reshape(len(signs), len(truths))
    out: dict[int, dict] = {}
    used: set[int] = set()
    for k in np.argsort(-iou, axis=None):
        i, j = divmod(int(k), len(truths))
        if iou[i, j] < MATCH_IOU:
            break
        if i in out or j in used:
            continue
        out[i] = truths[j]
        used.add(j)
    if stats is not None:
        stats["detected"] = stats.get("detected", 0) + len(signs)
        stats["matched"] = stats.get("matched", 0) + len(out)
        stats["unmatched"] = stats.get("unmatched", 0) + len(signs) - len(out)
        stats["missed"] = stats.get("missed", 0) + len(truths) - len(used)
    return [(s, out.get(i)) for i, s in enumerate(signs)]


def load_set(ds: DatasetDir, detections: Path | None = None, detector: Path | None = None,
             stats: dict | None = None):
    """(sign observation, truth row, photo) of every sign of a rendered set: its annotations, or
    the detections matched to the truth boards (:func:`match_boards`; ``stats`` gets the counts).
    Each truth row also holds, under ``camera``, the image's camera from the set's camera file
    (:func:`camera_file`), which is what the engine is given."""
    import pickle

    import cv2
    aset = native.load(ds.annotations)
    cams = read_camera_file(camera_file(ds))
    truth = {r["sign_id"]: r for r in schema.read_table(ds.truth, "truth").to_pylist()}
    for r in truth.values():
        r["camera"] = cams.camera_for(r["image"], int(r["image_width"]), int(r["image_height"]))
    dets = observations_from_detections(detections) if detections else None
    stages, cache = None, None
    if detector is not None:  # the shipped two-stage pipeline, as the bulk build runs it
        cache = detection_cache_path(ds, detector)
        dets = pickle.loads(cache.read_bytes()) if cache.is_file() else {}
        if dets:
            print(f"[bench] detections from {cache}", file=sys.stderr)
        else:
            from signscale.detect.onnx import load_detectors
            stages = load_detectors(detector, intra_op_threads=2)
    items = []
    for im in aset.images:
        img = cv2.imread(str(ds.images / im.image), cv2.IMREAD_COLOR)
        if stages is not None:
            dets[im.image] = stages.detect(img)
        signs = dets.get(im.image, []) if dets is not None else observations_from_annotations(im)
        for s in signs:
            s.image_width, s.image_height = im.width, im.height
        if dets is None:
            pairs = [(s, truth.get(s.sign_id)) for s in signs]
        else:
            pairs = match_boards(signs, [t for t in truth.values() if t["image"] == im.image], stats)
        items += [(s, tr, img) for s, tr in pairs if tr is not None]
    if stages is not None:
        tmp = cache.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(dets))
        tmp.replace(cache)
    return items


def camera_of(tr, mount: bool = True) -> Camera:
    """The camera the engine is given for a truth row: the camera file's (``tr['camera']``), or
    ``mount=False``: the same intrinsics without what the camera is (no pitch prior)."""
    cam = tr.get("camera") or Camera(tr["fx"], tr["fy"], tr["cx"], tr["cy"], int(tr["image_width"]),
                                     int(tr["image_height"]), "truth")
    if not mount:
        from dataclasses import replace as _replace
        cam = _replace(cam, mount="unknown", pitch_deg=None, pitch_sigma_deg=None)
    return cam


def true_pitch_roll(tr) -> tuple[float, float]:
    """The camera's true pitch (above the horizon) and roll in degrees, from the truth's
    board-to-camera rotation (boards are plumb: the board's y axis is gravity, down)."""
    import cv2
    up = -cv2.Rodrigues(np.asarray(tr["rvec"], float))[0][:, 1]
    return math.degrees(math.asin(float(np.clip(up[2], -1, 1)))), math.degrees(math.atan2(-up[0], -up[1]))


def fit_pitch(truth_rows: list[dict]) -> dict:
    """The pitch prior per camera mount (``--fit-pitch``): mean and standard deviation of the
    true pitch and the roll's standard deviation over the validation images of each mount
    (one per image; the values go into :class:`SizingConfig` by hand, with this provenance)."""
    from signscale.synth.params import CAMERA_MOUNTS
    by: dict[str, list[tuple[float, float]]] = {}
    seen = set()
    for tr in truth_rows:
        if tr["image"] in seen:
            continue
        seen.add(tr["image"])
        by.setdefault(CAMERA_MOUNTS.get(tr["camera_model"], "unknown"), []).append(true_pitch_roll(tr))
    out = {}
    for mount, v in sorted(by.items()):
        a = np.array(v)
        out[mount] = {"pitch_deg": round(float(a[:, 0].mean()), 2), "pitch_sigma_deg": round(float(a[:, 0].std()), 2),
                      "roll_sigma_deg": round(float(np.sqrt(np.mean(a[:, 1] ** 2))), 2),
                      "pitch_range_deg": [round(float(a[:, 0].min()), 2), round(float(a[:, 0].max()), 2)],
                      "n_images": int(len(a))}
    return out


def rel_err(est, true) -> float:
    return float(abs(est / true - 1.0))


def pipe_index(d_m: float) -> int:
    return int(np.argmin([abs(d_m * 1000 - s) for s in STK_DIAMETERS_MM]))


def quad_extent(quad, truth_quad) -> dict:
    """Mean top/bottom and left/right side lengths of a sign's (detected) board quad over the
    truth quad's: ``{"qw": ratio, "qh": ratio}`` (1.0 for a quad on the board)."""
    def sides(q):
        top, right, bottom, left = quad_sides(np.asarray(q, dtype=float).reshape(4, 2))
        return 0.5 * (top + bottom), 0.5 * (right + left)
    (w, h), (tw, th) = sides(quad), sides(truth_quad)
    return {"qw": w / tw if tw > 0 else None, "qh": h / th if th > 0 else None}


#: How close an error must follow its quad's extent error to be put down to the quad (relative).
EXTENT_MATCH = 0.05

#: A quad edge lying more than this fraction of the board inside the true board (:func:`quad_inset`)
#: counts as a cut board: on the validation scenes, every one looked at (12) was a board partly
#: hidden by a tree or a pole in front, whose detected quad stops at the occluder.
INSET_TOL = 0.08


def quad_inset(quad, truth_quad) -> float | None:
    """How far the (sized) quad's edge that lies deepest inside the true board lies inside
    it, as a fraction of the board (its u or v in the truth board's frame; 0 for a quad on the
    board, negative when every edge lies outside). None when the truth quad is degenerate."""
    from signscale.geometry.homography import apply_homography, board_homography

    try:
        to_uv = np.linalg.inv(board_homography(np.asarray(truth_quad, dtype=float).reshape(4, 2)))
    except (ValueError, np.linalg.LinAlgError):
        return None
    uv = apply_homography(to_uv, np.asarray(quad, dtype=float).reshape(4, 2))  # TL, TR, BR, BL
    insets = (0.5 * (uv[0, 1] + uv[1, 1]), 1.0 - 0.5 * (uv[1, 0] + uv[2, 0]),
              1.0 - 0.5 * (uv[2, 1] + uv[3, 1]), 0.5 * (uv[0, 0] + uv[3, 0]))
    out = float(max(insets))
    return out if math.isfinite(out) else None


def p90_breakdown(rows: list[dict], tol: float) -> dict:
    """Per axis, how many sized signs are within ``tol`` and what the others are: a wrong size
    class, a quad that misses part of the board (or takes in more: the error follows the quad's
    extent error), or a right class off for another reason (the fused size, its snap to the
    class's standard sizes)."""
    ok = [r for r in rows if r.get("w") is not None]
    cut = [(r.get("q_inset") or 0.0) > INSET_TOL for r in ok]
    out: dict = {"tolerance": tol, "sized": len(ok), "cut_boards": int(sum(cut)), "inset_tolerance": INSET_TOL}
    for ax, est, true in (("w", "w", "tw"), ("h", "h", "th")):
        # cross-cutting: how many of those beyond tol, and of those within, are cut boards
        c = {"within": 0, "wrong_class": 0, "quad_extent": 0, "right_class_other": 0,
             "beyond_cut": 0, "within_uncut": 0}
        for r, is_cut in zip(ok, cut):
            e = r[est] / r[true]
            q = r.get("q" + ax)
            if abs(e - 1) > tol and is_cut:
                c["beyond_cut"] += 1
            if abs(e - 1) <= tol:
                c["within"] += 1
                c["within_uncut"] += not is_cut
            elif r.get("class_ok") is False:
                c["wrong_class"] += 1
            elif q is not None and abs(q - 1) > tol and abs(e / q - 1) < EXTENT_MATCH:
                c["quad_extent"] += 1
            else:
                c["right_class_other"] += 1
        out[ax] = c
    return out


def summarise(rows: list[dict], name: str) -> dict:
    ok = [r for r in rows if r.get("w") is not None]
    n = len(rows)
    ew = np.array([rel_err(r["w"], r["tw"]) for r in ok]) if ok else np.array([np.nan])
    eh = np.array([rel_err(r["h"], r["th"]) for r in ok]) if ok else np.array([np.nan])
    out = {"method": name, "signs": n, "sized": len(ok),
           "w_median": float(np.median(ew)), "w_p90": float(np.quantile(ew, 0.9)),
           "h_median": float(np.median(eh)), "h_p90": float(np.quantile(eh, 0.9))}
    cov = [r["cov"] for r in ok if r.get("cov") is not None]
    out["coverage90"] = float(np.mean(cov)) if cov else None
    cf = [r["cov"] for r in ok if r.get("cov") is not None and r.get("status") == "fallback"]
    out["coverage90_fallback"] = float(np.mean(cf)) if cf else None
    col = [r["col_ok"] for r in ok if r.get("col_ok") is not None]
    out["column_within_one_pipe"] = float(np.mean(col)) if col else None
    dist = [r["dist_err"] for r in ok if r.get("dist_err") is not None]
    out["distance_median"] = float(np.median(dist)) if dist else None
    clr = [r["clear_err"] for r in ok if r.get("clear_err") is not None]
    out["clearance_median_abs_m"] = float(np.median(clr)) if clr else None
    out["clearance_p90_abs_m"] = float(np.quantile(clr, 0.9)) if clr else None
    ccov = [r["clear_cov"] for r in ok if r.get("clear_cov") is not None]
    out["clearance_coverage90"] = float(np.mean(ccov)) if ccov else None
    st = {}
    for r in rows:
        st[r.get("status", "?")] = st.get(r.get("status", "?"), 0) + 1
    out["status"] = st
    cls = [r["class_ok"] for r in ok if r.get("class_ok") is not None]
    out["size_class_correct"] = float(np.mean(cls)) if cls else None
    return out


def run_ours(items, pc, dc, cfg, *, intrinsics=True, corrupt_seed=None, mount=True):
    rows, zs = [], {"ok": [], "fallback": []}
    rng = np.random.default_rng(corrupt_seed) if corrupt_seed is not None else None
    for s, tr, img in items:
        obs = corrupt(s, rng) if rng is not None else s
        cam = camera_of(tr, mount) if intrinsics else None
        e = estimate_detected_sign(obs, cam, pc, dc, img, camera_height_m=1.5, config=cfg)
        # the quad the sign was sized on (a refused quad refined again differs from the detector's)
        sized_quad = next((p.quad for p in e.parts if p.part == "board" and p.quad is not None), s.board.quad)
        r = {"status": e.status, "tw": tr["board_width_m"], "th": tr["board_height_m"],
             **quad_extent(s.board.quad, tr["board_quad"]), "q_inset": quad_inset(sized_quad, tr["board_quad"])}
        if e.board_width is not None:
            r["w"], r["h"] = e.board_width.value, e.board_height.value
            r["w_lo"], r["w_hi"], r["h_lo"], r["h_hi"] = (e.board_width.lo, e.board_width.hi,
                                                          e.board_height.lo, e.board_height.hi)
            r["cov"] = float(np.mean([e.board_width.lo <= tr["board_width_m"] <= e.board_width.hi,
                                      e.board_height.lo <= tr["board_height_m"] <= e.board_height.hi]))
            for iv, t in ((e.board_width, tr["board_width_m"]), (e.board_height, tr["board_height_m"])):
                sig = math.log(iv.hi / iv.value) / Z90
                if sig > 0:
                    zs.setdefault(e.status, []).append(abs(math.log(iv.value / t)) / sig)
            r["class_ok"] = (e.size_class == tr["size_class"] and e.road_class == tr["road_class"])
            if e.column_diameter is not None:
                r["col_ok"] = abs(pipe_index(e.column_diameter.value) - pipe_index(tr["column_diameter_m"])) <= 1
            if e.distance is not None:
                r["dist_err"] = rel_err(e.distance.value, tr["distance_m"])
            if e.clearance is not None:
                r["clear_err"] = abs(e.clearance.value - tr["clearance_m"])
                r["clear_cov"] = bool(e.clearance.lo <= tr["clearance_m"] <= e.clearance.hi)
        rows.append(r)
    return rows, zs


def run_baselines(items, pc, dc, corrupt_seed=None):
    prior = {}
    for rc in ("general", "expressway"):
        recs = [r for r in dc if r.road_class == rc]
        prior[rc] = (float(np.median([r.board_width_m for r in recs])), float(np.median([r.board_height_m for r in recs])))
    rows_p, rows_n = [], []
    rng = np.random.default_rng(corrupt_seed) if corrupt_seed is not None else None
    for s, tr, img in items:
        w, h = prior[tr["road_class"]]
        rows_p.append({"status": "prior", "w": w, "h": h, "tw": tr["board_width_m"], "th": tr["board_height_m"]})
        obs = corrupt(s, rng) if rng is not None else s
        e = estimate_no_failsafe(obs, camera_of(tr), pc, img)
        r = {"status": e.status, "tw": tr["board_width_m"], "th": tr["board_height_m"],
             **quad_extent(s.board.quad, tr["board_quad"])}
        if e.board_width is not None:
            r["w"], r["h"] = e.board_width.value, e.board_height.value
            r["class_ok"] = e.size_class == tr["size_class"] and e.road_class == tr["road_class"]
        rows_n.append(r)
    return rows_p, rows_n


def fit_calibration(zs: dict[str, list[float]], target: float = 0.9) -> dict[str, float]:
    out = {}
    for k in ("ok", "fallback"):
        z = np.array(zs.get(k, []))
        out[k] = float(np.clip(np.quantile(z, target) / Z90, 0.05, 20)) if len(z) >= 10 else 1.0
    # most fail-safe matches are exact (error 0), which would shrink k to nothing; the interval
    # is never made narrower than the candidates' own spread
    out["fallback"] = max(out["fallback"], 1.0)
    for k in ("ok", "fallback"):
        out[f"n_{k}"] = int(len(zs.get(k, [])))
    return out


#: Fail-safe temperatures tried by :func:`fit_fallback_temperature` (powers of two: the fit is coarse).
TEMPERATURES = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)


def interval_score(rows: list[dict], status: str = "fallback", alpha: float = 0.1) -> float | None:
    """Mean interval score (Winkler; a proper scoring rule for a central 1 − ``alpha`` interval)
    of the W and H intervals of the signs with ``status``, in log space: the interval's width
    plus 2 / alpha times how far the truth lies outside it. Lower is better: it rewards narrow
    intervals and punishes misses, so neither coverage nor width alone can win. None without
    such signs."""
    out = []
    for r in rows:
        if r.get("status") != status or r.get("w") is None:
            continue
        for lo, hi, t in ((r["w_lo"], r["w_hi"], r["tw"]), (r["h_lo"], r["h_hi"], r["th"])):
            l, u, y = math.log(lo), math.log(hi), math.log(t)
            out.append((u - l) + 2.0 / alpha * (max(l - y, 0.0) + max(y - u, 0.0)))
    return float(np.mean(out)) if out else None


def fit_temperature(items, pc, dc, cfg: SizingConfig, field: str, values, status: str, describe
                    ) -> tuple[float | None, dict]:
    """The one of ``values`` for ``cfg.<field>`` under which the ``status`` signs of ``items`` have
    the lowest interval score (:func:`interval_score`: it rewards the right size with a narrow
    interval and punishes a miss, so neither coverage nor narrowness alone wins), and per value
    tried that score and ``describe(rows)``. Ties go to the first in ``values``; None when there
    are no such signs (no value can then be told from another)."""
    seen: dict[str, dict] = {}
    best = (math.inf, None)
    for v in values:
        rows, _ = run_ours(items, pc, dc, replace(cfg, **{field: v}))
        score = interval_score(rows, status=status)
        if score is None:
            return None, seen
        seen["none" if v is None else f"{v:g}"] = {"interval_score": round(score, 3), **describe(rows)}
        if score < best[0]:
            best = (score, v)
    return best[1], seen


def fit_fallback_temperature(items, pc, dc, cfg: SizingConfig) -> tuple[float, dict]:
    """The one of :data:`TEMPERATURES` whose detected fail-safe intervals have the lowest
    interval score on ``items`` (:func:`fit_temperature`), and per temperature tried its score
    and coverage; 1.0 without fail-safe signs. The point estimates do not depend on the
    temperature."""
    t, seen = fit_temperature(items, pc, dc, cfg, "fallback_temperature_detected", TEMPERATURES, "fallback",
                              lambda rows: {"coverage": round(summarise(rows, "fit")["coverage90_fallback"], 3)})
    return (1.0 if t is None else t), seen


#: Snap temperatures tried by :func:`fit_snap_temperature` (None: the record counts, no structure), in
#: the order that wins a tie: no structure evidence first, then the weaker evidence.
SNAP_TEMPERATURES = (None, 16.0, 8.0, 4.0, 2.0, 1.0, 0.5)


def fit_snap_temperature(items, pc, dc, cfg: SizingConfig) -> tuple[float | None, dict]:
    """The one of :data:`SNAP_TEMPERATURES` for detected boards whose ``ok`` signs (the snapped
    ones) have the lowest interval score on ``items`` (:func:`fit_temperature`, as for the
    fail-safe's temperature), and per temperature tried that score and how many board widths
    and heights are within 8 % (the detected p90 bar's tolerance)."""
    def within(rows):
        br = p90_breakdown(rows, 0.08)
        return {"within_8pct_w": br["w"]["within"], "within_8pct_h": br["h"]["within"], "sized": br["sized"]}
    return fit_temperature(items, pc, dc, cfg, "snap_temperature_detected", SNAP_TEMPERATURES, "ok", within)


def fit_detected(items, cfg: SizingConfig) -> dict:
    """The detector's noise models the engine uses for detected parts, fitted on (validation)
    items (``--fit-detected``; the values go into :class:`SizingConfig` by hand, with this
    provenance):

    * ``corner_sigma_px``: the corner σ at which 90 % of the matched quads (quad check passed)
      have their aspect within ±1.645 σ_aspect of the truth (the corner errors are heavy-tailed,
      so a Gaussian σ is fitted to the aspect, which is what it is used for);
    * ``side_ratio_sigma``: q90 of |log(mean side ratio / true aspect)| over those quads / 1.645;
    * ``column_box_width`` / ``column_box_length``: median of log(box / truth) of the detected
      column boxes (width through each column's own depth, length in board heights, measured as
      the engine measures them: with the camera file's pitch prior and the photo's horizon, so
      along plumb lines), and their robust σ (1.4826 MAD);
    * ``aspect_mixture``: the engine's aspect of those quads (the homography's combined with the
      mean side ratio, as :func:`signscale.size.estimate.estimate_sign` computes it) against the
      truth, log(aspect / true aspect), fitted as a zero-mean two-component Gaussian mixture
      (:func:`fit_aspect_mixture`) → ``aspect_core_sigma``, ``aspect_outlier_sigma``,
      ``aspect_outlier_rate``.
    """
    from dataclasses import replace as _replace

    from signscale.geometry.rectify import BoardGeometryError, rectify_board
    from signscale.size.estimate import _with_side_ratio, sizing_pitch_prior
    from signscale.size.failsafe import measure_structure
    from signscale.size.references import board_colour, board_quad_check
    grid = (1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 3.0)
    zs = {g: [] for g in grid}
    dia, length, corner, side, aspect = [], [], [], [], []
    for s, tr, img in items:
        cam = camera_of(tr)
        size = (s.image_width, s.image_height)
        true_aspect = math.log(tr["board_width_m"] / tr["board_height_m"])
        try:
            plane = rectify_board(s.board.quad, cam, size, corner_sigma_px=cfg.corner_sigma_px, seed=cfg.seed)
        except BoardGeometryError:
            continue
        if board_quad_check(img, plane, board_colour(img, plane), cfg)["verdict"] == "off_edges":
            continue
        corner.append(np.abs(s.board.quad - np.asarray(tr["board_quad"]).reshape(4, 2)).ravel())
        sides = np.linalg.norm(s.board.quad - np.roll(s.board.quad, -1, axis=0), axis=1)
        side.append(abs(math.log((sides[0] + sides[2]) / (sides[1] + sides[3])) - true_aspect))
        aspect.append(math.log(_with_side_ratio(plane, cfg)[0].aspect) - true_aspect)
        for g in grid:
            pg = rectify_board(s.board.quad, cam, size, corner_sigma_px=g, seed=cfg.seed)
            zs[g].append(abs(math.log(pg.aspect) - true_aspect) / max(pg.aspect_sigma, 1e-9))
        prior = sizing_pitch_prior(cam, img, cfg)[0]  # as the engine measures with
        st = measure_structure(s.parts, plane, size, True, _replace(cfg, column_box_width=1.0, column_box_length=1.0),
                               pitch=prior)
        for c in st.columns:
            d = c.get("diameter_units", c["du"] * plane.aspect)
            if d > 0 and math.isfinite(d):
                dia.append(math.log(d * tr["board_height_m"] / tr["column_diameter_m"]))
            if c["full_length"] and c["dv"] > 0:
                length.append(math.log(c["dv"] * tr["board_height_m"] / tr["column_height_m"]))
    cov = {g: float(np.mean(np.array(z) <= Z90)) for g, z in zs.items()}
    best = min(grid, key=lambda g: (abs(cov[g] - 0.9), g))

    def model(x):
        x = np.array(x)
        m = float(np.median(x))
        return {"fraction": round(math.exp(m), 3), "sigma_log": round(float(1.4826 * np.median(np.abs(x - m))), 3),
                "n": int(len(x))}
    corner = np.concatenate(corner) if corner else np.zeros(1)
    return {"corner_sigma_px": best, "aspect_coverage_by_sigma": {str(g): round(c, 3) for g, c in cov.items()},
            "corner_error_px_per_axis": {"median": round(float(np.median(corner)), 2),
                                         "q90": round(float(np.quantile(corner, 0.9)), 2)},
            "n_boards": len(zs[grid[0]]), "column_box_width": model(dia), "column_box_length": model(length),
            "side_ratio_sigma": round(float(np.quantile(side, 0.9)) / Z90, 3) if side else None,
            "aspect_mixture": fit_aspect_mixture(aspect) if len(aspect) >= 10 else None}


def fit_aspect_mixture(errors, iters: int = 500) -> dict:
    """Zero-mean two-component Gaussian mixture of ``errors`` (log aspect errors) by EM:
    ``{"aspect_core_sigma", "aspect_outlier_sigma", "aspect_outlier_rate", "n", "abs_quantiles"}``
    (started at σ 0.04 / 0.3, weight 0.2; the core is the narrower component)."""
    e = np.asarray(errors, dtype=float)
    s1, s2, eps = 0.04, 0.3, 0.2
    for _ in range(iters):
        p1 = (1.0 - eps) * np.exp(-0.5 * (e / s1) ** 2) / s1
        p2 = eps * np.exp(-0.5 * (e / s2) ** 2) / s2
        r2 = p2 / np.maximum(p1 + p2, 1e-300)
        r1 = 1.0 - r2
        s1 = math.sqrt(float(np.sum(r1 * e ** 2) / max(np.sum(r1), 1e-12)))
        s2 = math.sqrt(float(np.sum(r2 * e ** 2) / max(np.sum(r2), 1e-12)))
        eps = float(np.mean(r2))
    if s1 > s2:
        s1, s2, eps = s2, s1, 1.0 - eps
    q = np.quantile(np.abs(e), [0.5, 0.75, 0.9, 0.95])
    return {"aspect_core_sigma": round(s1, 3), "aspect_outlier_sigma": round(s2, 3), "aspect_outlier_rate": round(eps, 3),
            "n": int(len(e)), "abs_quantiles": {k: round(float(v), 3) for k, v in zip(("q50", "q75", "q90", "q95"), q)}}


def pct(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f} %"


def metres(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f} m"


def markdown(results: list[dict], meta: dict) -> str:
    parts = f"detected parts ({meta['detections']})" if meta.get("detections") else "oracle parts (annotations)"
    lines = ["# Sizing benchmark (issue 6)", "",
             f"{meta['n_signs']} signs on {meta['n_images']} held-out synthetic images (seed {meta['seed']}), "
             f"{parts}; "
             f"calibration: {meta['calibration']}. Generated by `python bench/bench_sizing.py "
             f"{meta['argv']}` in {meta['wall_s']:.0f} s.", ""]
    m = meta.get("board_match")
    if m:
        lines += [f"Detected boards are matched to the truth boards by quad IoU >= {MATCH_IOU:g} (one to one): "
                  f"{m['matched']} of {m['detected']} detected boards matched and sized below; {m['unmatched']} "
                  f"without a truth board (false boards, duplicates, quads over part of a board) are detection "
                  f"errors, not sizing errors, and are left out; {m['missed']} truth boards were not detected.", ""]
    lines += [
             "| method | sized | W median | W p90 | H median | H p90 | 90 % interval coverage (fallback only) | column ±1 pipe | distance median | clearance median / p90 abs. error (90 % coverage) | size class correct | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        st = ", ".join(f"{k} {v}" for k, v in sorted(r["status"].items()))
        lines.append(f"| {r['method']} | {r['sized']}/{r['signs']} | {pct(r['w_median'])} | {pct(r['w_p90'])} | "
                     f"{pct(r['h_median'])} | {pct(r['h_p90'])} | {pct(r['coverage90'])} ({pct(r['coverage90_fallback'])}) | "
                     f"{pct(r['column_within_one_pipe'])} | {pct(r['distance_median'])} | {metres(r.get('clearance_median_abs_m'))} / {metres(r.get('clearance_p90_abs_m'))} "
                     f"({pct(r.get('clearance_coverage90'))}) | "
                     f"{pct(r['size_class_correct'])} | {st} |")
    b = results[0].get("p90_breakdown") if results else None
    if b and b["sized"]:
        lines += ["", f"## Beyond {b['tolerance'] * 100:g} %, the p90 bar ({results[0]['method']}, "
                  f"{b['sized']} sized signs)", "",
                  "| axis | within | wrong size class | quad misses part of the board (or more) | right class, other "
                  f"| of those beyond: a cut board (quad edge > {b['inset_tolerance']:.0%} inside) |",
                  "|---|---|---|---|---|---|"]
        for ax, label in (("w", "width"), ("h", "height")):
            c = b[ax]
            lines.append(f"| {label} | {c['within']} ({c['within'] / b['sized']:.1%}) | {c['wrong_class']} | "
                         f"{c['quad_extent']} | {c['right_class_other']} | {c['beyond_cut']} |")
        n_uncut = b["sized"] - b["cut_boards"]
        if b["cut_boards"] and n_uncut:
            lines += ["", f"{b['cut_boards']} of the {b['sized']} sized signs are cut boards (a detected quad edge more "
                      f"than {b['inset_tolerance']:.0%} of the board inside the true board; on the validation scenes, boards "
                      f"partly hidden by a tree or a pole in front, `INSET_TOL`); "
                      f"of the other {n_uncut}, {b['w']['within_uncut'] / n_uncut:.1%} of the widths and "
                      f"{b['h']['within_uncut'] / n_uncut:.1%} of the heights are within {b['tolerance'] * 100:g} %."]
    lines += ["", "## Bars", ""]
    for b in meta["bars"]:
        lines.append(f"- {'PASS' if b['pass'] else 'FAIL'}: {b['bar']} — {b['value']}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--seed", type=int, default=6006)
    ap.add_argument("--calib-n", type=int, default=200)
    ap.add_argument("--calib-seed", type=int, default=6001)
    ap.add_argument("--calibrate", action="store_true", help="fit and write data/sizing_calibration.json first")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "signscale-bench-sizing")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--detections", type=Path, default=None, help="detections table of the test images (hook)")
    ap.add_argument("--detector", type=Path, default=None,
                    help="models folder: size from the two-stage detector's output instead of the annotations")
    ap.add_argument("--calibrate-detected", action="store_true",
                    help="with --detector: fit the interval scale of detected signs (calibration_detected)")
    ap.add_argument("--fit-detected", action="store_true",
                    help="with --detector: fit the detected corner and column noise models on the validation set "
                         "(printed and written to <results>/fit_detected.json; SizingConfig holds the values)")
    ap.add_argument("--fit-pitch", action="store_true",
                    help="fit the camera-pitch prior of each mount on the validation set's true camera poses "
                         "(printed and written to <results>/fit_pitch.json; SizingConfig holds the values)")
    ap.add_argument("--results", type=Path, default=REPO / "bench" / "results")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=JSON",
                    help="override a SizingConfig field for the test-set runs (A/B), e.g. --set cut_margin=null")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    pc, dc = load_parts_catalog(), load_design_catalog()
    test = ensure_dataset(a.cache / f"test-{a.seed}-{a.n}", a.n, a.seed, a.workers)
    if a.calibrate:
        val = ensure_dataset(a.cache / f"val-{a.calib_seed}-{a.calib_n}", a.calib_n, a.calib_seed, a.workers)
        vitems = load_set(val)
        _, zs = run_ours(vitems, pc, dc, SizingConfig())
        # the fail-safe is rare on clean scenes: add its cases from a corrupted copy of the validation set
        _, zs_c = run_ours(vitems, pc, dc, SizingConfig(), corrupt_seed=a.calib_seed + 1)
        zs["fallback"] = zs.get("fallback", []) + zs_c.get("fallback", [])
        cal = fit_calibration(zs)
        doc = {"calibration_ok": cal["ok"], "calibration_fallback": cal["fallback"],
               "fitted_on": (f"bench/bench_sizing.py --calibrate: {len(vitems)} signs of synthetic validation set "
                             f"seed {a.calib_seed} (n={a.calib_n}), oracle parts, truth intrinsics; "
                             f"k = q90(|log err| / sigma) / 1.645 over board W and H; fallback cases from the clean "
                             f"set plus a 30 %-corrupted copy"),
               "n_ok": cal["n_ok"], "n_fallback": cal["n_fallback"], "seed": a.calib_seed, "target_coverage": 0.9}
        schema.atomic_write_json(calibration_path(), doc)
        print(f"[bench] calibration: {doc}", file=sys.stderr)
    if a.calibrate_detected:
        if a.detector is None:
            ap.error("--calibrate-detected needs --detector MODELS")
        val = ensure_dataset(a.cache / f"val-{a.calib_seed}-{a.calib_n}", a.calib_n, a.calib_seed, a.workers)
        vitems = load_set(val, detector=a.detector)
        snap, snaps = fit_snap_temperature(vitems, pc, dc, SizingConfig.default())
        _, zs = run_ours(vitems, pc, dc, SizingConfig(snap_temperature_detected=snap))
        k = fit_calibration(zs)["ok"]
        temp, temps = fit_fallback_temperature(vitems, pc, dc, replace(SizingConfig.default(), calibration_detected=k,
                                                                       snap_temperature_detected=snap))
        doc = json.loads(calibration_path().read_text()) if calibration_path().is_file() else {}
        doc.update({"calibration_detected": k, "n_detected": len(zs.get("ok", [])),
                    "snap_temperature_detected": snap, "snap_temperature_fit": snaps,
                    "fallback_temperature_detected": temp, "fallback_temperature_fit": temps,
                    "fitted_on_detected": (f"bench/bench_sizing.py --calibrate-detected: {len(vitems)} detected signs "
                                           f"of validation set seed {a.calib_seed} (n={a.calib_n}), detector "
                                           f"{a.detector}, the set's camera file (truth intrinsics and mount); "
                                           f"fallback temperature: the one of {list(TEMPERATURES)} with the lowest "
                                           f"interval score (Winkler, alpha 0.1, log W and H) of the fallback signs; "
                                           f"snap temperature: the one of {list(SNAP_TEMPERATURES)} with the lowest "
                                           f"interval score of the snapped (ok) signs, fitted first")})
        schema.atomic_write_json(calibration_path(), doc)
        print(f"[bench] detected calibration: {k:.3f} from {len(zs.get('ok', []))} signs, fallback temperature "
              f"{temp:g} ({temps}), snap temperature {snap} ({snaps})", file=sys.stderr)
    if a.fit_detected:
        if a.detector is None:
            ap.error("--fit-detected needs --detector MODELS")
        val = ensure_dataset(a.cache / f"val-{a.calib_seed}-{a.calib_n}", a.calib_n, a.calib_seed, a.workers)
        fit = fit_detected(load_set(val, detector=a.detector), SizingConfig.default())
        fit["fitted_on"] = f"validation set seed {a.calib_seed} (n={a.calib_n}), detector {a.detector}"
        print(json.dumps(fit, indent=1), file=sys.stderr)
        a.results.mkdir(parents=True, exist_ok=True)
        schema.atomic_write_json(a.results / "fit_detected.json", fit)
    if a.fit_pitch:
        val = ensure_dataset(a.cache / f"val-{a.calib_seed}-{a.calib_n}", a.calib_n, a.calib_seed, a.workers)
        fit = fit_pitch(schema.read_table(val.truth, "truth").to_pylist())
        fit["fitted_on"] = f"validation set seed {a.calib_seed} (n={a.calib_n}), true camera poses"
        print(json.dumps(fit, indent=1), file=sys.stderr)
        a.results.mkdir(parents=True, exist_ok=True)
        schema.atomic_write_json(a.results / "fit_pitch.json", fit)
    cfg = SizingConfig.default()
    if a.set:
        cfg = replace(cfg, **{k: json.loads(v) for k, v in (kv.split("=", 1) for kv in a.set)})
    match: dict = {}
    items = load_set(test, a.detections, a.detector, match)
    ours, _ = run_ours(items, pc, dc, cfg)
    ours_nok, _ = run_ours(items, pc, dc, cfg, intrinsics=False)
    ours_nom, _ = run_ours(items, pc, dc, cfg, mount=False)
    prior, nofs = run_baselines(items, pc, dc)
    ours_c, _ = run_ours(items, pc, dc, cfg, corrupt_seed=a.seed + 1)
    _, nofs_c = run_baselines(items, pc, dc, corrupt_seed=a.seed + 1)
    res = [summarise(ours, "signscale (intrinsics)"), summarise(ours_nok, "signscale (no intrinsics)"),
           summarise(prior, "baseline: catalog prior"), summarise(nofs, "baseline: paper, no fail-safe"),
           summarise(ours_c, "signscale, 30 % refs corrupted"), summarise(nofs_c, "paper no fail-safe, 30 % corrupted"),
           summarise(ours_nom, "signscale (intrinsics, camera mount not given)")]
    r0, rp, rc, rnc = res[0], res[2], res[4], res[5]
    med = max(r0["w_median"], r0["h_median"])
    # the bars: oracle parts median <= 2 %, p90 <= 6 %; detected parts median <= 3 %, p90 <= 8 %
    mode, bar_med, bar_p90 = ("detected", 0.03, 0.08) if (a.detections or a.detector) else ("oracle", 0.02, 0.06)
    r0["p90_breakdown"] = p90_breakdown(ours, bar_p90)  # what lies beyond the p90 bar's tolerance
    bars = [
        {"bar": f"{mode} W,H median |rel err| <= {bar_med:.0%}",
         "value": f"W {pct(r0['w_median'])}, H {pct(r0['h_median'])}", "pass": med <= bar_med},
        {"bar": f"{mode} W,H p90 <= {bar_p90:.0%}", "value": f"W {pct(r0['w_p90'])}, H {pct(r0['h_p90'])}",
         "pass": max(r0["w_p90"], r0["h_p90"]) <= bar_p90},
        {"bar": ">= 5x lower median error than the catalog prior",
         "value": f"{max(rp['w_median'], rp['h_median']) / max(med, 1e-9):.1f}x",
         "pass": max(rp["w_median"], rp["h_median"]) >= 5 * med},
        {"bar": "30 % corrupted: fail-safe at least halves the p90 of the no-fail-safe method",
         "value": f"p90 W {pct(rc['w_p90'])} vs {pct(rnc['w_p90'])}, H {pct(rc['h_p90'])} vs {pct(rnc['h_p90'])}",
         "pass": rc["w_p90"] <= 0.5 * rnc["w_p90"] and rc["h_p90"] <= 0.5 * rnc["h_p90"]},
        {"bar": "90 % intervals cover 85-95 %", "value": pct(r0["coverage90"]),
         "pass": r0["coverage90"] is not None and 0.85 <= r0["coverage90"] <= 0.95},
        {"bar": "column diameter within one standard pipe size >= 80 %", "value": pct(r0["column_within_one_pipe"]),
         "pass": (r0["column_within_one_pipe"] or 0) >= 0.8},
        {"bar": "distance median |rel err| <= 5 % with intrinsics", "value": pct(r0["distance_median"]),
         "pass": r0["distance_median"] is not None and r0["distance_median"] <= 0.05},
    ]
    meta = {"n_images": a.n, "n_signs": len(items), "seed": a.seed, "calibration": cfg.calibration_source,
            "argv": " ".join(argv if argv is not None else sys.argv[1:]), "wall_s": time.perf_counter() - t0,
            "bars": bars, "detections": str(a.detections or a.detector) if (a.detections or a.detector) else None,
            "board_match": match or None}
    md = markdown(res, meta)
    print(md)
    a.results.mkdir(parents=True, exist_ok=True)
    schema.atomic_write_text(a.results / "sizing.md", md)
    schema.atomic_write_json(a.results / "sizing.json", {"meta": meta, "results": res})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
