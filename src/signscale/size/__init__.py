"""The sizing engine (paper §3.1–3.2 plus perspective, fail-safe and uncertainty).

Public API:

* :func:`estimate_sign` — one sign's :class:`SignEstimate` from its observations, camera,
  catalogs and (optionally) the photo;
* :func:`observations_from_annotations` — oracle mode: signs from an annotated image;
* :func:`estimate_no_failsafe` — the paper's single-reference method (benchmark baseline);
* :class:`SizingConfig` — settings and the fitted interval calibration.
"""

from .config import SizingConfig
from .estimate import estimate_no_failsafe, estimate_sign
from .model import Interval, Observation, PartEstimate, SignEstimate, SignObservation
from .oracle import observations_from_annotations

__all__ = ["Interval", "Observation", "PartEstimate", "SignEstimate", "SignObservation", "SizingConfig",
           "estimate_no_failsafe", "estimate_sign", "observations_from_annotations"]
