"""Synthetic guide-sign scenes with exact ground truth (the data engine).

Public API:

* :func:`signscale.synth.scene.render_scene` ``(seed, index, records, parts, config=None,
  debug=False) -> SceneResult`` — one scene, pure and deterministic
  (``numpy.random.default_rng([seed, index])``): JPEG bytes, native
  :class:`~signscale.annotate.model.ImageAnnotation`, ``truth`` / ``truth_parts`` rows.
* :func:`signscale.synth.batch.render_many` — many scenes in index order over a process pool
  (outputs independent of the worker count); :func:`signscale.synth.batch.results_to_tables`.
* :class:`signscale.synth.params.SceneConfig` / :class:`~signscale.synth.params.SceneRanges` —
  output size, nuisances on/off, and every documented random range.
* :func:`signscale.synth.layout.part_sizes`, :func:`~signscale.synth.layout.make_layout`,
  :func:`~signscale.synth.layout.rasterize` — board layouts in millimetres.
* :func:`signscale.synth.structure.build_structure` — 3D column / arm / board geometry of a
  design record (frames documented there).
* :func:`signscale.synth.fonts.find_font` — the Japanese font lookup (data/fonts, then system
  folders; Debian package ``fonts-ipafont-gothic``).

The annotation and truth conventions are documented in :mod:`signscale.synth.scene`; the
command ``signscale synth`` is :func:`flows.synthesize.synth_flow`.
"""

from .params import SceneConfig, SceneRanges
from .scene import SceneError, SceneResult, render_scene

__all__ = ["SceneConfig", "SceneError", "SceneRanges", "SceneResult", "render_scene"]
