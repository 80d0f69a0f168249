"""Hermetic test environment: temp HOME/TMPDIR/PREFECT_HOME/YOLO_CONFIG_DIR, no network.

Set at import time, before any test module imports prefect, ultralytics or onnxruntime.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

_BASE = Path(tempfile.mkdtemp(prefix="signscale-tests-"))
# registered first, so it runs last: after Prefect's own atexit hooks that still use PREFECT_HOME
atexit.register(shutil.rmtree, _BASE, True)
for _name in ("home", "tmp", "prefect", "yolo", "mpl", "dask"):
    (_BASE / _name).mkdir()
os.environ.update({
    "HOME": str(_BASE / "home"),
    "TMPDIR": str(_BASE / "tmp"),
    "PREFECT_HOME": str(_BASE / "prefect"),
    "YOLO_CONFIG_DIR": str(_BASE / "yolo"),
    "MPLCONFIGDIR": str(_BASE / "mpl"),
    "DASK_TEMPORARY_DIRECTORY": str(_BASE / "dask"),
    "SIGNSCALE_HOME": str(_BASE / "home" / "signscale"),
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120",
    "DO_NOT_TRACK": "1",
    "YOLO_OFFLINE": "1",
    "YOLO_AUTOINSTALL": "false",
    "PREFECT_LOGGING_LEVEL": "WARNING",
})
tempfile.tempdir = None  # re-read TMPDIR

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def prefect_harness():
    """One Prefect test harness for the session (starting one costs ~13 s)."""
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def real_street_dir() -> Path:
    d = SHARED / "real-street"
    if not d.is_dir():
        pytest.skip("../shared/real-street not present")
    return d

