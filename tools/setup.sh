#!/usr/bin/env bash
# One-step, idempotent set-up of a fresh machine (called by `make setup`, `make demo`, `make test`):
#   1. a Vulkan device for SAPIEN (Mesa lavapipe >= 24.3 on GPU-less machines; tools/setup_vulkan.sh)
#      and chromium for the HTML rendering test (tools/setup_chromium.sh), a C compiler for the
#      fused R_MP step (tools/setup_cc.sh)
#   2. the virtualenv .venv: torch==2.13.0 first (CPU build on local disk), then this package
#   3. the generated Drake Fetch in drake_models/fetch (regenerated only when stale)
# A second run only checks stamps and takes a few seconds.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.mpahrl-installed
TORCH_SPEC="torch==2.13.0"

bash tools/setup_vulkan.sh
bash tools/setup_chromium.sh
bash tools/setup_cc.sh

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV with $($PYTHON --version 2>&1)"
  "$PYTHON" -m venv "$VENV"
fi

want=$( (cat pyproject.toml; echo "$TORCH_SPEC") | sha256sum | cut -d' ' -f1)
have=$(cat "$STAMP" 2>/dev/null || true)
if [ "$want" != "$have" ]; then
  echo "[setup] installing $TORCH_SPEC, then mpahrl and its dependencies into $VENV"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v "is ignored" || true
  # torch first: anything that depends on torch must find it installed, or pip pulls a CUDA build.
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check "$TORCH_SPEC" 2>&1 | grep -v "is ignored" || true
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[dev]" 2>&1 | grep -v "is ignored" || true
  "$VENV/bin/python" -c "import torch, pydrake, sapien, mani_skill, ompl, stable_baselines3" \
    || { echo "[setup] ERROR: dependencies failed to install (see pip output above)"; exit 1; }
  echo "$want" > "$STAMP"
else
  echo "[setup] $VENV is up to date"
fi

"$VENV/bin/python" tools/build_drake_fetch.py --if-stale
