"""The dashboard site: one page per section, plots and thumbnails, and the summary.

:func:`build_site` takes already-loaded inputs (:mod:`signscale.report.inputs` dataclasses, so
tests can pass synthetic tables), computes every section and writes the site into a
:class:`signscale.workspace.DashboardDir` with atomic writes:

* ``index.html`` — the few numbers that matter, each linking to its section;
* ``annotations.html`` — counts per class / split / source tool, box size and aspect
  distributions, class co-occurrence, invalid items with reasons, near-duplicate images across
  splits (perceptual hash);
* ``detectors.html`` — metrics per class over model versions (registry / evaluation tables),
  confusion matrices, the worst images with annotated vs detected boxes;
* ``mistakes.html`` — likely annotation mistakes ranked (:mod:`signscale.report.matching`);
* ``sizing.html`` — errors against truth per dimension, vs distance, board size and road
  class, interval coverage, fail-safe usage, the worst signs with their basis;
* ``runs.html`` — throughput and failures by stage over time;
* ``summary.json`` — the summary dict returned by :func:`build_site`.

A section without inputs says which option provides them instead of failing.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .. import schema, vocab
from ..workspace import DashboardDir, PathEscapeError, safe_join
from . import annotations as ann_mod
from . import detectors as det_mod
from . import html as H
from . import matching, plots, runs as runs_mod, sizing as size_mod, thumbs
from .inputs import DatasetInputs, ModelsInputs, RunInputs


@dataclass
class SiteOptions:
    """Limits of the generated pages.

    Attributes:
        max_thumbs: thumbnails per gallery (worst images, mistakes, worst signs, duplicates).
        max_rows: rows per HTML table (the full tables stay in the inputs).
        thumb_size: longer side of a thumbnail, px.
        phash_distance: near-duplicate threshold, bits of 64.
        match: thresholds of the annotation ↔ detection comparison.
    """

    max_thumbs: int = 24
    max_rows: int = 100
    thumb_size: int = 320
    phash_distance: int = 6
    match: matching.MatchConfig = field(default_factory=matching.MatchConfig)


#: colours of the mistake kinds (the same as the ``.tag`` classes of the stylesheet)
KIND_COLOURS = {"missing": "#b9770e", "spurious": "#8e44ad", "misplaced": "#2471a3", "mislabelled": "#c0392b"}


class _Writer:
    """Writes plots and thumbnails under the site folder with unique, safe names."""

    def __init__(self, site: DashboardDir):
        self.site = site
        self.used: set[str] = set()
        self.files = 0

    def _name(self, stem: str, ext: str) -> str:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "-", stem).strip("-.")[:80] or "x"
        name, k = base, 1
        while f"{name}.{ext}" in self.used:
            k += 1
            name = f"{base}-{k}"
        self.used.add(f"{name}.{ext}")
        return f"{name}.{ext}"

    def png(self, stem: str, data: bytes) -> str:
        name = self._name(stem, "png")
        schema.atomic_write_bytes(self.site.img / name, data)
        self.files += 1
        return f"img/{name}"

    def jpg(self, stem: str, data: bytes) -> str:
        name = self._name(stem, "jpg")
        schema.atomic_write_bytes(self.site.thumbs / name, data)
        self.files += 1
        return f"thumbs/{name}"


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", s).strip("-").lower() or "x"


def _loader(ds: DatasetInputs) -> Callable[[str], np.ndarray] | None:
    if ds.images_root is None:
        return None
    root = ds.images_root
    return lambda name: thumbs.read_image(safe_join(root, name))


def _safe_thumb(w: _Writer, stem: str, load, image: str, shapes, focus, size) -> str | None:
    if load is None:
        return None
    try:
        img = load(image)
    except (OSError, PathEscapeError):
        return None
    return w.jpg(stem, thumbs.render(img, shapes, focus=focus, size=size))


def _s(v: Any) -> str:
    """Text cell: '' for None / NaN."""
    return v if isinstance(v, str) else ""


def _f(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(x) else x


# ================================================================ annotations
@dataclass
class _DatasetWork:
    """What the sections share about one dataset."""

    ds: DatasetInputs
    boxes: pd.DataFrame
    findings: pd.DataFrame | None = None
    problems: list[str] = field(default_factory=list)


def _annotations_one(dw: _DatasetWork, w: _Writer, opt: SiteOptions) -> tuple[str, dict]:
    ds, boxes = dw.ds, dw.boxes
    slug = _slug(ds.name)
    c = ann_mod.counts(ds.annotations, ds.splits)
    inv = ann_mod.invalid_summary(ds.invalid)
    out: list[str] = []
    # near duplicates
    dup_html, n_cross, n_dups = "", 0, 0
    load = _loader(ds)
    if load is not None and c["images"]:
        names = sorted(set(ds.annotations.column("image").to_pylist()))
        root = ds.images_root
        hashes, hp = ann_mod.hash_images(names, lambda n: thumbs.read_grey(safe_join(root, n), reduce=4))
        dw.problems += hp[:20]
        dups = ann_mod.near_duplicates(hashes, ds.splits, opt.phash_distance)
        n_dups = int(len(dups))
        n_cross = int(dups["cross_split"].sum()) if n_dups else 0
        cross = dups[dups["cross_split"]] if n_dups else dups
        if len(cross):
            cells = []
            for r in cross.head(opt.max_thumbs // 2).itertuples(index=False):
                a = _safe_thumb(w, f"dup-{slug}-{r.image_a}", load, r.image_a, [], None, opt.thumb_size // 2)
                b = _safe_thumb(w, f"dup-{slug}-{r.image_b}", load, r.image_b, [], None, opt.thumb_size // 2)
                imgs = "".join(f'<img src="{H.esc(x)}" alt="{H.esc(n)}" style="width:49%;display:inline-block">'
                               for x, n in ((a, r.image_a), (b, r.image_b)) if x)
                cells.append(f'<div class="thumb">{imgs}<div class="t">{H.esc(r.image_a)} ({H.esc(r.split_a)}) ↔ '
                             f'{H.esc(r.image_b)} ({H.esc(r.split_b)})</div><div class="d">hash distance '
                             f'{int(r.distance)} bits</div></div>')
            dup_html = (f"<p>{n_cross} near-duplicate pair(s) span two splits — the same scene is in training "
                        f"and evaluation data, which inflates the scores. Re-split or drop one image of each pair."
                        f"</p><div class=\"thumbs\">{''.join(cells)}</div>" +
                        H.table(["image A", "split A", "image B", "split B", "bits"],
                                [(r.image_a, r.split_a, r.image_b, r.split_b, int(r.distance))
                                 for r in cross.head(opt.max_rows).itertuples(index=False)],
                                numeric=[False] * 4 + [True], scroll=True))
        else:
            dup_html = f"<p>No near-duplicate images across splits ({n_dups} within a split).</p>"
    else:
        dup_html = "<p class=\"muted\">No images folder: near-duplicate search skipped.</p>"
    tone = "bad" if n_cross else "good"
    out.append('<div class="cards">' + "".join([
        H.card("images", H.fmt(c["images"])), H.card("annotated parts", H.fmt(c["parts"])),
        H.card("invalid items", H.fmt(inv["n"]), "dropped by validation", "#inv-" + slug, "warn" if inv["n"] else ""),
        H.card("cross-split duplicates", H.fmt(n_cross), f"≤ {opt.phash_distance} bits of 64", "#dup-" + slug, tone),
        H.card("occluded parts", H.fmt(c["occluded"])),
    ]) + "</div>")
    figs = []
    if c["parts"]:
        classes = [k for k, v in c["per_class"].items() if v["parts"]]
        splits = [s for s in c["per_split"] if c["per_split"][s]["images"]]
        series = {s: [c["per_split"][s]["parts"].get(k, 0) for k in classes] for s in splits} or \
                 {"parts": [c["per_class"][k]["parts"] for k in classes]}
        figs.append(H.figure(w.png(f"ann-{slug}-classes", plots.bars(classes, series, "Parts per class and split",
                                                                      "parts")),
                             "Annotated parts per class, by the content-hash split of their image."))
        figs.append(H.figure(w.png(f"ann-{slug}-images", plots.bars(
            classes, {"images": [c["per_class"][k]["images"] for k in classes]}, "Images containing each class",
            "images", w=4.2)), "Images holding at least one part of the class."))
        labels, co = ann_mod.cooccurrence(ds.annotations)
        if labels:
            figs.append(H.figure(w.png(f"ann-{slug}-cooc", plots.heatmap(co, labels, labels, "Class co-occurrence",
                                                                        w=4.6, h=3.9)),
                                 "Images holding both classes (diagonal: images holding the class)."))
        if len(boxes):
            rel = {k: boxes.loc[boxes["part"] == k, "rel_size"] for k in classes}
            asp = {k: boxes.loc[boxes["part"] == k, "aspect"] for k in classes}
            figs.append(H.figure(w.png(f"ann-{slug}-size", plots.hists(rel, "Box size", "sqrt(box area / image area)",
                                                                      log_x=True)),
                                 "Image-frame bounding box size relative to the image (board-frame parts mapped "
                                 "through their board)."))
            figs.append(H.figure(w.png(f"ann-{slug}-aspect", plots.hists(asp, "Box aspect", "width / height",
                                                                        log_x=True, vline=1.0)),
                                 "Bounding box aspect ratio per class (log scale)."))
    out.append(f'<div class="figs">{"".join(figs)}</div>')
    # tables: per class / per split / per source
    if c["parts"]:
        splits = [s for s in c["per_split"]]
        rows = [(k, v["parts"], v["images"], *[c["per_split"][s]["parts"].get(k, 0) for s in splits])
                for k, v in c["per_class"].items() if v["parts"]]
        rows.append(("images", "", c["images"], *[c["per_split"][s]["images"] for s in splits]))
        out.append("<h3>Per class and split</h3>" + H.table(["class", "parts", "images", *splits], rows,
                                                           numeric=[False] + [True] * (2 + len(splits))))
        out.append("<h3>Per source tool</h3>" + H.table(
            ["source format", "images", "parts"],
            [(k, v["images"], v["parts"]) for k, v in sorted(c["per_source"].items())], numeric=[False, True, True]))
    # invalid items
    out.append(f'<h3 id="inv-{slug}">Invalid items ({inv["n"]})</h3>')
    if ds.invalid is None:
        out.append('<p class="muted">No invalid.parquet (written by <code>signscale convert</code>).</p>')
    elif inv["n"] == 0:
        out.append("<p>Every converted item passed validation.</p>")
    else:
        out.append(H.table(["error", "items"], list(inv["by_error"].items()), numeric=[False, True]))
        rows = ds.invalid.slice(0, opt.max_rows).to_pylist()
        out.append(H.table(["file", "image", "part", "error", "reason"],
                           [(Path(r["file"]).name, r["image"], r["part_id"] or "", r["error"], r["message"]) for r in rows],
                           scroll=True))
        if inv["n"] > opt.max_rows:
            out.append(f'<p class="muted">{inv["n"] - opt.max_rows} more rows in invalid.parquet.</p>')
    out.append(f'<h3 id="dup-{slug}">Near-duplicate images across splits</h3>{dup_html}')
    summ = {"images": c["images"], "parts": c["parts"], "invalid": inv["n"], "invalid_by_error": inv["by_error"],
            "cross_split_duplicates": n_cross, "near_duplicates": n_dups,
            "per_split_images": {s: v["images"] for s, v in c["per_split"].items()},
            "per_class_parts": {k: v["parts"] for k, v in c["per_class"].items()}, "per_source": c["per_source"]}
    return "".join(out), summ


# ================================================================ detectors
def _detector_models(models: ModelsInputs | None, w: _Writer, opt: SiteOptions) -> tuple[str, dict]:
    if models is None:
        return H.note("No models folder given: pass <code>--registry MODELS_DIR</code> (the folder holding "
                      "<code>registry.parquet</code>) to plot metrics over model versions."), {}
    hist = det_mod.history(models.registry, models.evaluation)
    out, summ = [], {}
    if hist.empty:
        out.append(H.note(f"{H.esc(models.root)}: no model metrics in the registry or evaluation tables."))
    for stage in [s for s in ("scene", "board") if s in set(hist["stage"])] + \
            sorted(set(hist["stage"]) - {"scene", "board"}):
        tab = det_mod.per_class_table(hist, stage, "map50")
        if tab.empty:
            continue
        classes = [c for c in tab.columns if c not in ("version", "model_id")]
        xl = [f"v{v}" for v in tab["version"]]
        out.append(f"<h3>{H.esc(stage)} stage: {len(tab)} model version(s)</h3>")
        fig = H.figure(w.png(f"det-{stage}-history", plots.lines(xl, {c: tab[c].to_numpy(float) for c in classes},
                                                                 f"{stage}: AP50 per class over model versions",
                                                                 "AP50", ylim=(0, 1.02), w=6.0)),
                       "AP50 (mAP50 for 'all') per class of each model version, oldest first.")
        conf = det_mod.latest_confusion(models.evaluation, models.registry, stage)
        figs = [fig]
        if conf is not None:
            mid, labels, m = conf
            figs.append(H.figure(w.png(f"det-{stage}-confusion", plots.heatmap(
                m, labels, labels, f"{stage}: confusion ({mid[:24]})", "true", "predicted", w=4.6, h=3.9,
                normalise_cols=True)),
                f"Confusion matrix of {mid} on its evaluation split (counts; colour = share of the true class)."))
        out.append(f'<div class="figs">{"".join(figs)}</div>')
        meta = hist[(hist["stage"] == stage)].drop_duplicates("model_id").set_index("model_id")
        rows = []
        for r in tab.itertuples(index=False):
            d = r._asdict()
            rows.append((f"v{d['version']}", d["model_id"], str(meta.loc[d["model_id"], "created_at"])[:19],
                         bool(meta.loc[d["model_id"], "promoted"]), *[_f(d.get(c)) for c in classes]))
        out.append(H.table(["version", "model", "created", "promoted", *[f"AP50 {c}" for c in classes]], rows,
                           numeric=[False, False, False, False] + [True] * len(classes), scroll=True))
        last = tab.iloc[-1]
        prom = meta.index[meta["promoted"]].tolist()
        summ[stage] = {"versions": int(len(tab)), "latest": str(last["model_id"]),
                       "latest_map50": _f(last.get("all")), "promoted": prom[0] if prom else None}
        if prom:
            pr = tab[tab["model_id"] == prom[0]]
            summ[stage]["promoted_map50"] = _f(pr.iloc[0].get("all")) if len(pr) else None
    return "".join(out), summ


def _worst_images(dw: _DatasetWork, w: _Writer, opt: SiteOptions) -> tuple[str, dict]:
    ds, f = dw.ds, dw.findings
    slug = _slug(ds.name)
    scores = matching.image_scores(f)
    out = []
    seen = set(f["gt_part"].dropna()) | set(f["det_part"].dropna())
    labels = [c for c in vocab.PART_CLASSES if c in seen]
    m = matching.confusion(f, labels)
    figs = [H.figure(w.png(f"det-{slug}-confusion", plots.heatmap(m, labels + ["background"], labels + ["background"],
                                                                  f"{ds.name}: detections vs annotations", "annotated",
                                                                  "detected", normalise_cols=True)),
                     f"Current detections against this dataset's annotations (IoU ≥ {opt.match.iou}, "
                     f"confidence ≥ {opt.match.conf}).")]
    if len(scores):
        figs.append(H.figure(w.png(f"det-{slug}-f1", plots.hists({"images": scores["f1"]}, "Per-image F1", "F1",
                                                                 bins=20, range_=(0, 1))),
                             "Distribution of the per-image F1 of detections against annotations."))
    out.append(f'<div class="figs">{"".join(figs)}</div>')
    load = _loader(ds)
    worst = scores[scores["error"] > 0].head(opt.max_thumbs)
    cells = []
    by_img = {k: g for k, g in f[f["image"].isin(set(worst["image"]))].groupby("image")}
    for r in worst.itertuples(index=False):
        g = by_img.get(r.image)
        shapes = []
        if g is not None:
            for x in g.itertuples(index=False):  # labels only on the disagreements, to keep it legible
                bad = x.kind != "ok"
                if not math.isnan(x.gx1):
                    shapes.append(thumbs.box_shape((x.gx1, x.gy1, x.gx2, x.gy2), thumbs.ANNOTATED,
                                                   x.gt_part if bad else ""))
                if not math.isnan(x.dx1):
                    shapes.append(thumbs.box_shape((x.dx1, x.dy1, x.dx2, x.dy2), thumbs.DETECTED,
                                                   f"{x.det_part} {x.confidence:.2f}" if bad else "", dashed=True))
        src = _safe_thumb(w, f"worst-{slug}-{r.image}", load, r.image, shapes, None, opt.thumb_size)
        cells.append(H.thumb(src, r.image, f"F1 {r.f1:.2f} · {r.tp} matched, {r.fn} missed, {r.fp} false",
                             f"{r.image}: annotated vs detected boxes"))
    if cells:
        out.append("<h3>Worst images</h3>" + H.legend([("annotated", "#28aa3c"), ("detected (dashed)", "#f05a1e")]) +
                   f'<div class="thumbs">{"".join(cells)}</div>')
    n = len(scores)
    return "".join(out), {"images_compared": int(n), "mean_f1": float(scores["f1"].mean()) if n else None,
                          "images_with_errors": int((scores["error"] > 0).sum()) if n else 0}


# ================================================================ mistakes
def _mistakes_one(dw: _DatasetWork, w: _Writer, opt: SiteOptions) -> tuple[str, dict]:
    ds = dw.ds
    slug = _slug(ds.name)
    mk = matching.mistakes(dw.findings)
    kinds = {k: int((mk["kind"] == k).sum()) for k in matching.MISTAKE_KINDS}
    out = ['<div class="cards">' + "".join(H.card(k, H.fmt(v), tone="warn" if v else "good")
                                           for k, v in kinds.items()) + "</div>"]
    if mk.empty:
        out.append("<p>The detector agrees with every annotation of this dataset.</p>")
        return "".join(out), {"total": 0, **kinds}
    cls = mk["gt_part"].fillna(mk["det_part"])
    classes = [c for c in vocab.PART_CLASSES if c in set(cls)] + sorted(set(cls) - set(vocab.PART_CLASSES))
    series = {k: [int(((mk["kind"] == k) & (cls == c)).sum()) for c in classes] for k in matching.MISTAKE_KINDS}
    out.append('<div class="figs">' + H.figure(w.png(f"mis-{slug}-kinds", plots.bars(
        classes, series, "Likely mistakes per class", "items", stacked=True,
        colours=[KIND_COLOURS[k] for k in matching.MISTAKE_KINDS])),
        "Findings per class (annotated class, or detected class for missing annotations).") + "</div>")
    load = _loader(ds)
    cells = []
    for i, r in enumerate(mk.head(opt.max_thumbs).itertuples(index=False)):
        shapes, boxes = [], []
        if not math.isnan(r.gx1):
            shapes.append(thumbs.box_shape((r.gx1, r.gy1, r.gx2, r.gy2), thumbs.ANNOTATED, r.gt_part))
            boxes.append((r.gx1, r.gy1, r.gx2, r.gy2))
        if not math.isnan(r.dx1):
            shapes.append(thumbs.box_shape((r.dx1, r.dy1, r.dx2, r.dy2), thumbs.DETECTED,
                                           f"{r.det_part} {r.confidence:.2f}", dashed=True))
            boxes.append((r.dx1, r.dy1, r.dx2, r.dy2))
        b = np.array(boxes)
        focus = (b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())
        src = _safe_thumb(w, f"mis-{slug}-{i}-{r.image}", load, r.image, shapes, focus, opt.thumb_size)
        what = {"missing": f"detected {r.det_part} ({r.confidence:.2f}) has no annotation",
                "spurious": f"annotated {r.gt_part} {r.part_id}: nothing detected there",
                "misplaced": f"annotated {r.gt_part} {r.part_id}: detection overlaps only IoU {r.iou:.2f}",
                "mislabelled": f"annotated {r.gt_part} {r.part_id}, detected {r.det_part} ({r.confidence:.2f})"}[r.kind]
        cells.append(H.thumb(src, f"#{i + 1} {r.image}",
                             f'<span class="tag {r.kind}">{r.kind}</span> score {r.score:.2f}<br>{H.esc(what)}',
                             f"{r.kind} in {r.image}"))
    out.append("<h3>Re-check first</h3>" + H.legend([("annotated", "#28aa3c"), ("detected (dashed)", "#f05a1e")]) +
               f'<div class="thumbs">{"".join(cells)}</div>')
    rows = [(i + 1, r.kind, r.image, _s(r.part_id), _s(r.gt_part), _s(r.det_part), _f(r.confidence), _f(r.iou),
             r.score) for i, r in enumerate(mk.head(opt.max_rows).itertuples(index=False))]
    out.append(f"<h3>Ranked list (top {len(rows)} of {len(mk)})</h3>" + H.table(
        ["rank", "kind", "image", "part id", "annotated", "detected", "confidence", "IoU", "score"], rows,
        numeric=[True, False, False, False, False, False, True, True, True], scroll=True))
    return "".join(out), {"total": int(len(mk)), **kinds}


# ================================================================ sizing
def _truth_for(run: RunInputs, datasets: list[DatasetInputs]) -> DatasetInputs | None:
    if run.signs is None or not run.signs.num_rows:
        return None
    names = set(run.signs.column("image").to_pylist())
    best, n_best = None, 0
    for ds in datasets:
        if ds.truth is None:
            continue
        n = len(names & set(ds.truth.column("image").to_pylist()))
        if n > n_best:
            best, n_best = ds, n
    return best


_DIM_LABEL = {"board_width": "board width", "board_height": "board height", "column_diameter": "column diameter",
              "column_height": "column height", "clearance": "clearance", "distance": "distance"}


def _sizing_one(run: RunInputs, truth_ds: DatasetInputs | None, w: _Writer, opt: SiteOptions) -> tuple[str, dict]:
    slug = _slug(run.name)
    out = []
    signs = run.signs
    sdf = signs.select(["status", "basis"]).to_pandas()
    n = len(sdf)
    status = sdf["status"].value_counts()
    fs = float(status.get("fallback", 0) / n) if n else None
    basis_kind = sdf["basis"].astype(str).str.split(":").str[0]
    cards = [H.card("signs", H.fmt(n)), H.card("fail-safe usage", H.pct(fs), "status fallback (design catalog)",
                                               tone="warn" if fs and fs > 0.2 else ""),
             H.card("failed", H.fmt(int(status.get("failed", 0))), "status failed",
                    tone="bad" if status.get("failed", 0) else "")]
    figs = [H.figure(w.png(f"size-{slug}-status", plots.bars(list(status.index.astype(str)),
                                                             {"signs": status.to_numpy()}, "Sign status", "signs",
                                                             w=3.6, h=3.0)), "Status of the estimated signs."),
            H.figure(w.png(f"size-{slug}-basis", plots.bars(list(basis_kind.value_counts().index),
                                                            {"signs": basis_kind.value_counts().to_numpy()},
                                                            "Scale basis", "signs", w=3.6, h=3.0)),
                     "Where the scale came from: parts (references), design (fail-safe) or failed.")]
    summ: dict[str, Any] = {"signs": n, "fail_safe_rate": fs, "status": {str(k): int(v) for k, v in status.items()}}
    if truth_ds is None:
        out.append('<div class="cards">' + "".join(cards) + "</div>")
        out.append(f'<div class="figs">{"".join(figs)}</div>')
        out.append(H.note("No ground truth for this run's images: pass a synthetic dataset folder (with "
                          "<code>truth.parquet</code>) holding the same images with <code>--datasets</code>."))
        return "".join(out), summ
    matched, counts = size_mod.match_truth(signs, truth_ds.truth)
    err = size_mod.errors(matched)
    s = size_mod.summary(err, signs, counts)
    summ.update({"truth_dataset": truth_ds.name, "matched": counts["matched"], "missed_truth": counts["missed_truth"],
                 "dimensions": s["dimensions"]})
    bw = s["dimensions"].get("board_width", {})
    bh = s["dimensions"].get("board_height", {})
    cards[1:1] = [
        H.card("board width error", H.pct(bw.get("median_abs_rel")), f"median |rel|, p90 {H.pct(bw.get('p90_abs_rel'))}"),
        H.card("board height error", H.pct(bh.get("median_abs_rel")), f"median |rel|, p90 {H.pct(bh.get('p90_abs_rel'))}"),
        H.card("90 % interval coverage", H.pct(bw.get("coverage")), "board width (target 90 %)",
               tone="good" if (bw.get("coverage") or 0) >= 0.85 else "warn"),
        H.card("matched to truth", f"{counts['matched']}/{counts['truth']}", f"{counts['unmatched_signs']} unmatched signs",
               tone="warn" if counts["missed_truth"] else "")]
    out.append('<div class="cards">' + "".join(cards) + "</div>")
    e = err.copy()
    board = {_DIM_LABEL[d]: e.loc[e["dimension"] == d, "rel_error"] for d in ("board_width", "board_height")}
    figs.insert(0, H.figure(w.png(f"size-{slug}-hist-board", plots.hists(board, "Board size error", "relative error",
                                                                         vline=0.0)),
                            "(estimate − truth) / truth of the board width and height."))
    other = {_DIM_LABEL[d]: e.loc[e["dimension"] == d, "rel_error"] for d in
             ("column_diameter", "column_height", "clearance", "distance") if (e["dimension"] == d).any()}
    if other:
        figs.insert(1, H.figure(w.png(f"size-{slug}-hist-other", plots.hists(other, "Other dimensions", "relative error",
                                                                             vline=0.0)),
                                "Relative error of the column, clearance and distance estimates."))
    bwe = e[e["dimension"] == "board_width"].merge(matched[["image", "sign_id", "distance_true", "board_width_true",
                                                            "road_class", "structure_type"]], on=["image", "sign_id"])
    if len(bwe):
        figs.append(H.figure(w.png(f"size-{slug}-vs-distance", plots.scatter_binned(
            bwe["distance_true"], bwe["rel_error"], "Board width error vs distance", "true distance (m)",
            "relative error", groups=bwe["road_class"].astype(str))), "Each point a sign; line: binned median."))
        figs.append(H.figure(w.png(f"size-{slug}-vs-size", plots.scatter_binned(
            bwe["board_width_true"], bwe["rel_error"], "Board width error vs board size", "true board width (m)",
            "relative error", groups=bwe["structure_type"].astype(str))), "Coloured by structure type."))
        rb = size_mod.binned(err, matched, "board_width", "road_class")
        if len(rb):
            figs.append(H.figure(w.png(f"size-{slug}-by-road", plots.band(
                rb["bin"].tolist(), rb["median"], rb["p10"], rb["p90"], "|Board width error| per road class",
                "|relative error|", counts=rb["n"].tolist(), w=4.0)), "Median with the 10–90 % range."))
    out.append(f'<div class="figs">{"".join(figs)}</div>')
    rows = [(_DIM_LABEL.get(d, d), v["n"], H.pct(v["median_abs_rel"]), H.pct(v["p90_abs_rel"]), H.pct(v["median_rel"]),
             v["mae_m"], H.pct(v["coverage"]) if v["coverage"] is not None else "–") for d, v in s["dimensions"].items()]
    out.append("<h3>Errors per dimension</h3>" + H.table(
        ["dimension", "n", "median |rel|", "p90 |rel|", "bias (median rel)", "mean |error| (m)", "interval coverage"],
        rows, numeric=[False, True, True, True, True, True, True]))
    worst = size_mod.worst(matched, opt.max_thumbs)
    load = _loader(truth_ds)
    tq = truth_ds.truth.select(["image", "sign_id", "board_quad"]).to_pandas()
    tq = {(a, b): q for a, b, q in tq.itertuples(index=False)}
    sq = signs.select(["image", "sign_id", "board_quad"]).to_pandas()
    sq = {(a, b): q for a, b, q in sq.itertuples(index=False)}
    cells, trows = [], []
    for r in worst.itertuples(index=False):
        shapes, pts = [], []
        for q, col, lab, dash in ((tq.get((r.image, r.truth_sign_id)), thumbs.TRUTH, "truth", False),
                                  (sq.get((r.image, r.sign_id)), thumbs.ESTIMATED, "estimate", True)):
            if q is not None and len(q) == 8:
                shapes.append(thumbs.quad_shape(q, col, lab, dash))
                pts.append(np.asarray(q, dtype=float).reshape(4, 2))
        focus = None
        if pts:
            a = np.vstack(pts)
            focus = (a[:, 0].min(), a[:, 1].min(), a[:, 0].max(), a[:, 1].max())
        src = _safe_thumb(w, f"size-{slug}-{r.sign_id}", load, r.image, shapes, focus, opt.thumb_size)
        detail = (f"width {r.board_width_est:.2f} m (true {r.board_width_true:.2f}) · height {r.board_height_est:.2f} m "
                  f"(true {r.board_height_true:.2f})<br>basis <code>{H.esc(r.basis)}</code> · {H.esc(r.status)}")
        cells.append(H.thumb(src, f"{r.sign_id} ({r.image})", detail, f"sign {r.sign_id}"))
        trows.append((r.image, r.sign_id, r.status, r.basis, H.pct(r.score), r.board_width_est, r.board_width_true,
                      r.board_height_est, r.board_height_true, _f(r.distance_true), r.basis_summary))
    if cells:
        out.append("<h3>Worst signs</h3>" + H.legend([("truth", "#28aa3c"), ("estimate (dashed)", "#1e6ec8")]) +
                   f'<div class="thumbs">{"".join(cells)}</div>')
        out.append(H.table(["image", "sign", "status", "basis", "max |rel|", "width est", "width true", "height est",
                            "height true", "distance", "basis detail"], trows,
                           numeric=[False] * 4 + [True] * 6 + [False], scroll=True))
    return "".join(out), summ


# ================================================================ runs
def _runs_one(run: RunInputs, w: _Writer, opt: SiteOptions) -> tuple[str, dict]:
    slug = _slug(run.name)
    s = runs_mod.summary(run.signs, run.failures, run.report, run.batches)
    out = ['<div class="cards">' + "".join([
        H.card("inputs", H.fmt(s["images"])), H.card("signs", H.fmt(s["signs"])),
        H.card("failures", H.fmt(s["failures"]), ", ".join(f"{k} {v}" for k, v in s["failures_by_stage"].items()),
               tone="bad" if s["failures"] else "good"),
        H.card("throughput", f"{H.fmt(s['images_per_s'])} img/s", "inputs / batch processing time"),
        H.card("wall throughput", f"{H.fmt(s['wall_images_per_s'])} img/s", "first batch start → last commit"),
        H.card("batches", H.fmt(s["batches"]))]) + "</div>"]
    tl = runs_mod.timeline(run.batches)
    figs = []
    if len(tl):
        figs.append(H.figure(w.png(f"run-{slug}-throughput", plots.timeseries(
            tl["committed_at"], {"images/s": tl["images_per_s"]}, "Throughput per batch", "inputs / s")),
            "Inputs per second of processing, per committed batch."))
        figs.append(H.figure(w.png(f"run-{slug}-cumulative", plots.timeseries(
            tl["committed_at"], {"inputs": tl["cumulative"]}, "Inputs committed over time", "inputs")),
            "Cumulative inputs at each batch commit."))
        stage_cols = [c for c in tl.columns if c.startswith("stage_")]
        if stage_cols:
            tot = {c[len("stage_"):-2]: float(tl[c].sum()) for c in stage_cols}
            figs.append(H.figure(w.png(f"run-{slug}-stages", plots.bars(list(tot), {"seconds": list(tot.values())},
                                                                         "Time per stage", "seconds (summed)", w=4.0)),
                                 "Processing time summed over all batches, per pipeline stage."))
        fo = runs_mod.failures_over_time(run.batch_failures, run.batches)
        if fo.shape[1]:
            figs.append(H.figure(w.png(f"run-{slug}-failures-time", plots.timeseries(
                fo.index, {c: fo[c].to_numpy() for c in fo.columns}, "Failures by stage over time", "failures",
                kind="stacked")), "Failure rows of the batches committed in each time bin, by stage."))
    elif run.report:
        out.append(H.note("No batch commit records (<code>.batches/*.done.json</code>): timings from report.json only."))
    if s["failures_by_stage"]:
        figs.append(H.figure(w.png(f"run-{slug}-failures", plots.bars(list(s["failures_by_stage"]),
                                                                      {"failures": list(s["failures_by_stage"].values())},
                                                                      "Failures by stage", "failures", w=4.0)),
                             "Rows of failures.parquet per stage."))
    out.append(f'<div class="figs">{"".join(figs)}</div>')
    if s["failures_by_error"]:
        out.append("<h3>Failures by error</h3>" + H.table(["error", "failures"], list(s["failures_by_error"].items()),
                                                         numeric=[False, True]))
    if run.failures is not None and run.failures.num_rows:
        rows = run.failures.select(["image", "stage", "error", "message"]).slice(0, opt.max_rows).to_pylist()
        out.append(f"<h3>Failure rows (first {len(rows)} of {run.failures.num_rows})</h3>" + H.table(
            ["image", "stage", "error", "message"], [tuple(r.values()) for r in rows], scroll=True))
    return "".join(out), s


# ================================================================ assembly
def prepare(datasets: list[DatasetInputs], opt: SiteOptions) -> list[_DatasetWork]:
    """Image-frame boxes and (where detections exist) findings of each dataset."""
    work = []
    for ds in datasets:
        boxes, p = ann_mod.image_boxes(ds.annotations)
        dw = _DatasetWork(ds, boxes, problems=list(ds.problems) + p[:20])
        if ds.detections is not None:
            dw.findings, fp = matching.find(boxes, ds.detections, opt.match)
            dw.problems += fp
        work.append(dw)
    return work


def build_site(out: str | Path, datasets: list[DatasetInputs] | None = None, runs: list[RunInputs] | None = None,
               models: ModelsInputs | None = None, options: SiteOptions | None = None,
               problems: list[str] | None = None) -> dict[str, Any]:
    """Write the whole site into ``out`` and return the summary (also ``summary.json``).

    Args:
        problems: extra input problems to show on the summary page (e.g. folders that could
            not be read at all).

    Returns:
        ``{"generated_at", "out", "pages": {section: path}, "inputs": {...}, "annotations": {dataset:
        {...}}, "detectors": {"models": {stage: {...}}, "datasets": {dataset: {...}}}, "mistakes":
        {dataset: {...}}, "sizing": {run: {...}}, "runs": {run: {...}}, "problems": [...],
        "files": n, "seconds": s, "timings": {step: s}}``.
    """
    t0 = time.perf_counter()
    opt = options or SiteOptions()
    datasets, runs = list(datasets or []), list(runs or [])
    site = DashboardDir(Path(out))
    site.root.mkdir(parents=True, exist_ok=True)
    w = _Writer(site)
    generated = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    timings: dict[str, float] = {}
    tick = [time.perf_counter()]

    def lap(name: str) -> None:
        now = time.perf_counter()
        timings[name] = round(now - tick[0], 3)
        tick[0] = now

    work = prepare(datasets, opt)
    lap("prepare")
    summary: dict[str, Any] = {"generated_at": generated, "out": str(site.root), "inputs": {
        "datasets": [str(d.root or d.name) for d in datasets], "runs": [str(r.root or r.name) for r in runs],
        "models": str(models.root) if models is not None else None},
        "annotations": {}, "detectors": {"models": {}, "datasets": {}}, "mistakes": {}, "sizing": {}, "runs": {}}
    all_problems = list(problems or [])
    for dw in work:
        all_problems += [f"dataset {dw.ds.name}: {p}" for p in dw.problems]
    for r in runs:
        all_problems += [f"run {r.name}: {p}" for p in r.problems]
    if models is not None:
        all_problems += [f"models {models.name}: {p}" for p in models.problems]
    pages: dict[str, str] = {}

    def write(section: str, title: str, body: str) -> None:
        schema.atomic_write_text(site.page(section), H.page(section, title, body, generated))
        pages[section] = str(site.page(section))

    hint_ds = H.note("No dataset given: pass <code>--datasets DATASET_DIR ...</code> (folders written by "
                     "<code>signscale convert</code> or <code>signscale synth</code>).")
    # annotations
    body = []
    for dw in work:
        html_, s = _annotations_one(dw, w, opt)
        summary["annotations"][dw.ds.name] = s
        body.append(f"<h2>{H.esc(dw.ds.name)}</h2>{html_}")
    write("annotations", "Annotations", "".join(body) if body else hint_ds)
    lap("annotations")
    # detectors
    body = ['<h2>Model versions</h2>']
    html_, s = _detector_models(models, w, opt)
    body.append(html_)
    summary["detectors"]["models"] = s
    for dw in work:
        if dw.findings is None:
            continue
        html_, s = _worst_images(dw, w, opt)
        summary["detectors"]["datasets"][dw.ds.name] = s
        body.append(f"<h2>{H.esc(dw.ds.name)}: detections vs annotations</h2>{html_}")
    if work and all(dw.findings is None for dw in work):
        body.append(H.note("No detections for the datasets: the dashboard runs the current ONNX detector when a "
                           "models folder with <code>scene.onnx</code> is given (<code>--registry</code>), or put a "
                           "<code>detections.parquet</code> (schema <code>detections</code>) in the dataset folder."))
    write("detectors", "Detectors", "".join(body))
    lap("detectors")
    # mistakes
    body = [H.note("Annotated parts the current detector strongly disagrees with, as FiftyOne's mistakenness: "
                   "<b>missing</b> (a confident detection without annotation), <b>spurious</b> (an annotation "
                   "nothing was detected on), <b>misplaced</b> (same class, poor overlap), <b>mislabelled</b> "
                   "(good overlap, other class). Highest score first: re-check those first.")]
    any_m = False
    for dw in work:
        if dw.findings is None:
            continue
        any_m = True
        html_, s = _mistakes_one(dw, w, opt)
        summary["mistakes"][dw.ds.name] = s
        body.append(f"<h2>{H.esc(dw.ds.name)}</h2>{html_}")
    if not any_m:
        body.append(hint_ds if not work else H.note("No detections for any dataset (see the Detectors page)."))
    write("mistakes", "Likely annotation mistakes", "".join(body))
    lap("mistakes")
    # sizing
    body = []
    for r in runs:
        if r.signs is None:
            continue
        html_, s = _sizing_one(r, _truth_for(r, datasets), w, opt)
        summary["sizing"][r.name] = s
        body.append(f"<h2>{H.esc(r.name)}</h2>{html_}")
    hint_run = H.note("No run given: pass <code>--runs RUN_DIR ...</code> (folders written by "
                      "<code>signscale build</code>).")
    write("sizing", "Sizing", "".join(body) if body else hint_run)
    lap("sizing")
    # runs
    body = []
    for r in runs:
        html_, s = _runs_one(r, w, opt)
        summary["runs"][r.name] = s
        body.append(f"<h2>{H.esc(r.name)}</h2>{html_}")
    write("runs", "Bulk runs", "".join(body) if body else hint_run)
    lap("runs")
    summary["problems"] = all_problems
    write("index", "Summary", _index_body(summary, hint_ds, hint_run, models is None))
    summary["pages"] = pages
    summary["files"] = w.files + len(pages) + 1
    summary["seconds"] = round(time.perf_counter() - t0, 3)
    summary["timings"] = timings
    schema.atomic_write_json(site.summary, summary)
    return summary


def _index_body(s: dict, hint_ds: str, hint_run: str, no_models: bool) -> str:
    out = []
    if not s["annotations"] and not s["runs"] and no_models:
        out.append(H.note("Nothing to show yet. Pass what to look at: <code>signscale dashboard --out DIR "
                          "--datasets DATASET_DIR ... --runs RUN_DIR ... --registry MODELS_DIR</code>."))
    cards = []
    for name, a in s["annotations"].items():
        cards += [H.card(f"{name}: images", H.fmt(a["images"]), f"{H.fmt(a['parts'])} parts", "annotations.html"),
                  H.card(f"{name}: invalid items", H.fmt(a["invalid"]), "dropped by validation", "annotations.html",
                         "warn" if a["invalid"] else ""),
                  H.card(f"{name}: split leakage", H.fmt(a["cross_split_duplicates"]), "near-duplicates across splits",
                         "annotations.html", "bad" if a["cross_split_duplicates"] else "good")]
    for stage, d in s["detectors"]["models"].items():
        v = d.get("promoted_map50", d.get("latest_map50"))
        cards.append(H.card(f"{stage} detector mAP50", H.fmt(v), f"{d.get('promoted') or d['latest']} · "
                                                                f"{d['versions']} version(s)", "detectors.html"))
    for name, d in s["detectors"]["datasets"].items():
        cards.append(H.card(f"{name}: detector F1", H.fmt(d["mean_f1"]), f"mean per image, "
                                                                          f"{d['images_with_errors']} images with errors",
                            "detectors.html"))
    for name, m in s["mistakes"].items():
        cards.append(H.card(f"{name}: likely mistakes", H.fmt(m["total"]),
                            ", ".join(f"{k} {m[k]}" for k in matching.MISTAKE_KINDS if m[k]), "mistakes.html",
                            "warn" if m["total"] else "good"))
    for name, z in s["sizing"].items():
        dims = z.get("dimensions", {})
        if "board_width" in dims:
            cards.append(H.card(f"{name}: board width error", H.pct(dims["board_width"]["median_abs_rel"]),
                                f"median |rel| · coverage {H.pct(dims['board_width']['coverage'])}", "sizing.html"))
        cards.append(H.card(f"{name}: fail-safe usage", H.pct(z.get("fail_safe_rate")), f"{H.fmt(z['signs'])} signs",
                            "sizing.html"))
    for name, r in s["runs"].items():
        cards.append(H.card(f"{name}: throughput", f"{H.fmt(r['images_per_s'])} img/s",
                            f"{H.fmt(r['images'])} inputs", "runs.html"))
        cards.append(H.card(f"{name}: failures", H.fmt(r["failures"]),
                            ", ".join(f"{k} {v}" for k, v in r["failures_by_stage"].items()) or "none", "runs.html",
                            "bad" if r["failures"] else "good"))
    if cards:
        out.append(f'<div class="cards">{"".join(cards)}</div>')
    links = "".join(f'<li><a href="{k}.html">{H.esc(v)}</a></li>' for k, v in H.SECTIONS[1:])
    out.append(f"<h2>Sections</h2><ul>{links}</ul>")
    ins = s["inputs"]
    out.append("<h2>Inputs</h2>" + H.table(["kind", "folder"], [("dataset", d) for d in ins["datasets"]] +
                                           [("run", r) for r in ins["runs"]] +
                                           ([("models", ins["models"])] if ins["models"] else [])))
    if not ins["datasets"]:
        out.append(hint_ds)
    if not ins["runs"]:
        out.append(hint_run)
    out.append(H.problems(s["problems"]))
    return "".join(out)


def summary_markdown(s: dict[str, Any]) -> str:
    """The summary as Markdown (the Prefect artifact of the dashboard flow)."""
    lines = [f"# signscale dashboard — {s['out']}", "", f"Generated {s['generated_at']}; open `index.html`.", ""]
    if s["annotations"]:
        lines += ["## Annotations", "", "| dataset | images | parts | invalid | cross-split duplicates |",
                  "|---|---|---|---|---|"]
        lines += [f"| {k} | {a['images']} | {a['parts']} | {a['invalid']} | {a['cross_split_duplicates']} |"
                  for k, a in s["annotations"].items()]
        lines.append("")
    if s["detectors"]["models"]:
        lines += ["## Detectors", "", "| stage | versions | promoted | mAP50 |", "|---|---|---|---|"]
        lines += [f"| {k} | {d['versions']} | {d.get('promoted') or '–'} | "
                  f"{H.fmt(d.get('promoted_map50', d.get('latest_map50')))} |" for k, d in s["detectors"]["models"].items()]
        lines.append("")
    if s["mistakes"]:
        lines += ["## Likely annotation mistakes", "", "| dataset | total | " + " | ".join(matching.MISTAKE_KINDS) + " |",
                  "|---|---|" + "---|" * len(matching.MISTAKE_KINDS)]
        lines += [f"| {k} | {m['total']} | " + " | ".join(str(m[x]) for x in matching.MISTAKE_KINDS) + " |"
                  for k, m in s["mistakes"].items()]
        lines.append("")
    if s["sizing"]:
        lines += ["## Sizing", "", "| run | signs | matched | board width median |rel| | coverage | fail-safe |",
                  "|---|---|---|---|---|---|"]
        for k, z in s["sizing"].items():
            bw = z.get("dimensions", {}).get("board_width", {})
            lines.append(f"| {k} | {z['signs']} | {z.get('matched', '–')} | {H.pct(bw.get('median_abs_rel'))} | "
                         f"{H.pct(bw.get('coverage'))} | {H.pct(z.get('fail_safe_rate'))} |")
        lines.append("")
    if s["runs"]:
        lines += ["## Bulk runs", "", "| run | inputs | signs | failures | img/s |", "|---|---|---|---|---|"]
        lines += [f"| {k} | {H.fmt(r['images'])} | {H.fmt(r['signs'])} | {H.fmt(r['failures'])} | "
                  f"{H.fmt(r['images_per_s'])} |" for k, r in s["runs"].items()]
        lines.append("")
    if s.get("problems"):
        lines += ["## Input problems", ""] + [f"- {p}" for p in s["problems"][:30]]
    if not (s["annotations"] or s["runs"] or s["detectors"]["models"]):
        lines.append("Nothing to show: pass `--datasets`, `--runs` and/or `--registry`.")
    return "\n".join(lines) + "\n"
