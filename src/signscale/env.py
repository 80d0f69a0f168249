"""Environment for offline, hermetic runs.

signscale never reaches the network: :func:`configure_offline` sets the variables below
(only where the user has not set them) before Prefect, Ultralytics or onnxruntime load.

=====================================  =================================================
variable                               why
=====================================  =================================================
``YOLO_OFFLINE=1``                     no import-time DNS probe in Ultralytics
``YOLO_AUTOINSTALL=false``             no pip installs during ONNX export
``YOLO_CONFIG_DIR``                    Ultralytics settings + local Arial.ttf (no font download)
``PREFECT_SERVER_ANALYTICS_ENABLED``   ``false``: no analytics, no "database is locked" noise
``DO_NOT_TRACK=1``                     no telemetry from any library that honours it
``PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS=90``   cold SQLite migrations take ~17 s
``MPLCONFIGDIR``                       matplotlib cache in a writable place
=====================================  =================================================
"""

from __future__ import annotations

import os
from pathlib import Path

DEFAULTS = {
    "YOLO_OFFLINE": "1",
    "YOLO_AUTOINSTALL": "false",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "1",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "90",
    "PREFECT_LOGGING_LEVEL": "WARNING",
}


def state_dir() -> Path:
    """Per-user folder for signscale's caches (``$SIGNSCALE_HOME`` or ``~/.cache/signscale``)."""
    root = os.environ.get("SIGNSCALE_HOME") or os.path.join(os.path.expanduser("~"), ".cache", "signscale")
    return Path(root)


def configure_offline() -> None:
    """Set the offline/hermetic defaults (never overriding values the user set)."""
    for k, v in DEFAULTS.items():
        os.environ.setdefault(k, v)
    base = state_dir()
    os.environ.setdefault("YOLO_CONFIG_DIR", str(base / "ultralytics"))
    os.environ.setdefault("MPLCONFIGDIR", str(base / "matplotlib"))
