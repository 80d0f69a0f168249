#!/usr/bin/env bash
# Set up the runtime (no torch needed) and run the main job on the bundled defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/signscale demo "$@"
