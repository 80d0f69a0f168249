"""Helpers of the reliability tests (imported by the test modules; not a test module)."""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SIGNSCALE = [sys.executable, "-m", "signscale.cli"]


def cli_env(api_url: str) -> dict:
    """Environment of a `signscale` subprocess against the session's Prefect test server."""
    env = dict(os.environ)
    env["PREFECT_API_URL"] = api_url
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), str(REPO)])
    return env


def snapshot(root: Path) -> dict[str, str]:
    """{relative path: sha256 (files) | 'dir' | 'link -> target'} of everything under ``root``."""
    out: dict[str, str] = {}
    if not root.exists():
        return out
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink():
            out[rel] = f"link -> {os.readlink(p)}"
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
