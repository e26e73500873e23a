#!/usr/bin/env bash
# A C compiler for the small kernels mpahrl/native.py builds at first use: the fused cpu R_MP
# step (mpahrl/reward/mp_step_cpu.c) and G_r's proofs (mpahrl/region_goal/proofs_cpu.c).
# Installs the distribution's gcc with apt when missing (root); idempotent. Without one, R_MP
# runs as torch ops and the ball test in numpy (same values, slower), G_r skips the free proof,
# and the kernels' tests are skipped.
set -euo pipefail
source "$(dirname "$0")/apt_install.sh"
log() { printf '[setup-cc] %s\n' "$*"; }
if command -v "${CC:-cc}" >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1; then
  log "C compiler present"
  exit 0
fi
if ! apt_install gcc libc6-dev; then
  log "WARNING: no C compiler, and none can be installed here (needs root and apt-get);"
  log "         R_MP will run as torch ops and G_r's proofs in numpy (slower). Install gcc to use the kernels."
  exit 0
fi
log "installed $(gcc --version | head -1)"
