#!/usr/bin/env bash
# Set up signscale on a fresh clone: a virtual environment in .venv with the package installed.
#   scripts/setup.sh            runtime only (build / demo: onnxruntime, no torch)
#   scripts/setup.sh --full     + training (torch, ultralytics), Dask, test tools, and the system
#                               packages the tests use (Japanese font, Chromium, Node modules)
set -euo pipefail
cd "$(dirname "$0")/.."
FULL=0
[ "${1:-}" = "--full" ] && FULL=1
PY=${PYTHON:-python3}

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip wheel setuptools >/dev/null

if [ "$FULL" = 1 ]; then
  # torch and torchvision first and together. The CPU build of torch (a 190 MB wheel, ~0.9 GB
  # installed) where pip can find it (this machine's wheel folder carries 2.13.0+cpu); PyPI's
  # default build carries CUDA (~5.5 GB installed), more than small CI disks hold. PyPI's
  # torchvision is built for CUDA torch: beside CPU torch its compiled ops cannot load and
  # signscale.detect.torchvision_ops stands in for the one Ultralytics calls (nms).
  # (installed is asked of pip's metadata: beside CPU torch, `import torchvision` fails by design)
  if ! python -c "import importlib.metadata as m; m.version('torch'); m.version('torchvision')" >/dev/null 2>&1; then
    python -m pip install -q --no-cache-dir "torch==2.13.0+cpu" "torchvision==0.28.0" 2>/dev/null \
      || python -m pip install -q --no-cache-dir "torch==2.14.1" "torchvision==0.29.1" 2>/dev/null \
      || python -m pip install -q --no-cache-dir "torch>=2.2,<=2.14.1" "torchvision>=0.17,<=0.29.1"
  fi
  python -m pip install -q --no-cache-dir -e ".[train,dask,dev]"
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    need=()
    fc-list 2>/dev/null | grep -qi ipagothic || need+=(fonts-ipafont-gothic)
    command -v chromium >/dev/null || need+=(chromium)
    command -v node >/dev/null || need+=(nodejs npm)
    if [ ${#need[@]} -gt 0 ]; then
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    fi
  fi
  if [ -f package.json ] && command -v npm >/dev/null; then
    if [ -f package-lock.json ]; then npm ci --silent --no-audit --no-fund >/dev/null; else npm install --silent --no-audit --no-fund >/dev/null; fi
  fi
else
  python -m pip install -q --no-cache-dir -e .
fi
echo "signscale set up in $(pwd)/.venv"
