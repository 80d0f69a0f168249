"""The one switch for signscale's compiled loops (Numba).

Some hot per-image steps have, beside their NumPy form, a typed loop compiled by Numba
(``signscale.detect.corner_kernels``). :data:`ENABLED` says whether those loops are used:

* Numba is importable, and
* ``SIGNSCALE_JIT`` is not ``0`` (set it to ``0`` to run the NumPy forms, e.g. to compare).

Each compiled loop is cached on disk (``NUMBA_CACHE_DIR``, by default
``<signscale state dir>/numba``, see :func:`signscale.env.state_dir`), so a process compiles a
loop only the first time it runs on a machine (about a second per loop) and later processes
(build workers, Dask workers) load it in milliseconds. The NumPy forms stay the reference: the
tests check that both give the same results.
"""

from __future__ import annotations

import os
from typing import Callable

from .env import state_dir

#: ``SIGNSCALE_JIT=0`` turns the compiled loops off.
ENV_VAR = "SIGNSCALE_JIT"

numba = None
if os.environ.get(ENV_VAR, "1").strip() != "0":
    # before Numba reads its configuration (at its import)
    os.environ.setdefault("NUMBA_CACHE_DIR", str(state_dir() / "numba"))
    try:
        import numba  # type: ignore[no-redef]
    except ImportError:  # pragma: no cover - numba is a dependency; a platform without its wheels
        numba = None

#: Whether the compiled loops run (Numba importable and not turned off).
ENABLED = numba is not None


def kernel(fn: Callable) -> Callable:
    """Compile ``fn`` as a cached, GIL-free Numba loop (no fast-math: the float operations are
    those written, in the order written); without Numba ``fn`` is returned as it is (the
    callers then use their NumPy forms, see :data:`ENABLED`)."""
    if numba is None:
        return fn
    return numba.njit(cache=True, nogil=True)(fn)
