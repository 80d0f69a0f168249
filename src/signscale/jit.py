"""The one switch for signscale's compiled loops (Numba).

Some hot per-image steps have, beside their NumPy form, a typed loop compiled by Numba
(``signscale.detect.corner_kernels``: the corner refinement's edge crossings and RANSAC;
``signscale.size.reference_kernels``: the stroke widths and the board-quad check's pixels).
:data:`ENABLED` says whether those loops are used:

* Numba is installed, and
* ``SIGNSCALE_JIT`` is not ``0`` (set it to ``0`` to run the NumPy forms, e.g. to compare).

Each compiled loop is cached on disk (``NUMBA_CACHE_DIR``, by default
``<signscale state dir>/numba``, see :func:`signscale.env.state_dir`), so they compile only the
first time they run on a machine (about 5 s for all of them) and later processes (build
workers, Dask workers) load them (about 0.4 s once per process, with Numba's import). The
NumPy forms stay the reference: the tests check that both give the same results.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import warnings
from types import ModuleType
from typing import Callable

from .env import state_dir

#: ``SIGNSCALE_JIT=0`` turns the compiled loops off.
ENV_VAR = "SIGNSCALE_JIT"

#: Whether the compiled loops run (Numba installed and not turned off). Numba itself is imported
#: only with the first module of compiled loops (:func:`kernels`), so processes that never run
#: one (the build process, the dashboard) do not load it (≈ 0.35 s and ≈ 100 MB with LLVM).
ENABLED = os.environ.get(ENV_VAR, "1").strip() != "0" and importlib.util.find_spec("numba") is not None
if ENABLED:
    # before Numba reads its configuration (at its import)
    os.environ.setdefault("NUMBA_CACHE_DIR", str(state_dir() / "numba"))


def kernels(module: str, compiled: bool | None = None) -> ModuleType | None:
    """The module of compiled loops ``module`` (e.g. ``"signscale.detect.corner_kernels"``) when
    they are to run (``compiled``, by default :data:`ENABLED`), imported, and Numba with it, on
    first use; else ``None``, and the callers run their NumPy forms. Also ``None`` (with one
    warning, and :data:`ENABLED` turned off for the process) when Numba is installed but cannot
    be imported (a NumPy newer than its build, an llvmlite that does not match it, a broken
    install)."""
    global ENABLED
    if not (ENABLED if compiled is None else compiled):
        return None
    try:
        return importlib.import_module(module)
    except Exception as exc:  # ImportError, or whatever a mismatched llvmlite raises at import
        if ENABLED:
            warnings.warn(f"the compiled loops are off: {module} cannot be imported ({exc}); "
                          "the NumPy forms run instead (the same results, slower)", RuntimeWarning, stacklevel=2)
        ENABLED = False
        return None


def kernel(fn: Callable) -> Callable:
    """Compile ``fn`` as a cached, GIL-free Numba loop (no fast-math: the float operations are
    those written, in the order written; NumPy's error model: a float division by zero gives
    inf or NaN as in the NumPy forms, it does not raise).

    A compiled loop's cache is keyed by its own source file only, so every function it calls
    must be in the same file (a copy there, not an import), or an edit elsewhere would leave
    stale machine code in the cache."""
    import numba

    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
