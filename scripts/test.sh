#!/usr/bin/env bash
# Set up everything the test suite needs (scripts/setup.sh --full) and run it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --full
exec .venv/bin/python -m pytest -q "$@"
