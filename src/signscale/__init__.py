"""signscale: metric, part-level 3D assets of overhead guide signs from single photos.

The package follows the paper's stages (see README, "Architecture"):
``annotate`` → ``detect`` → ``geometry`` / ``size`` → ``assemble`` → ``build``, over the
knowledge bases in ``catalogs`` and the tables owned by ``schema``.
"""

__version__ = "0.2.0"
