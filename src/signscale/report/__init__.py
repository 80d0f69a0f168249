"""Dataset-quality dashboard: tables in → static HTML site with plots and thumbnails out.

Public API:

* :func:`signscale.report.inputs.load_dataset` / :func:`~signscale.report.inputs.load_run` /
  :func:`~signscale.report.inputs.load_models` — read the folders into table dataclasses;
* :func:`signscale.report.site.build_site` — write the site, return the summary dict;
  :func:`signscale.report.site.summary_markdown` — the summary as Markdown;
* pure computations on tables: :mod:`.annotations` (counts, boxes, co-occurrence, perceptual
  hash, near-duplicates), :mod:`.matching` (annotations vs detections: findings, mistakes,
  per-image scores, confusion), :mod:`.sizing` (truth join, errors, coverage), :mod:`.runs`
  (throughput, failures over time), :mod:`.detectors` (metrics over model versions);
* :mod:`.detections` — a ``detections`` table from the ONNX detector (for datasets without one);
* :mod:`.demo` — synthetic inputs (tests, benchmark, screenshots).

No Prefect here: ``flows/dashboard.py`` wires these functions into a flow.
"""
