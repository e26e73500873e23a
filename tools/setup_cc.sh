#!/usr/bin/env bash
# A C compiler for the fused cpu R_MP step (mpahrl/reward/mp_step_cpu.c, compiled at first use).
# Installs the distribution's gcc with apt when missing (root); idempotent. Without one, R_MP
# runs as torch ops (same values, slower) and the kernel's tests are skipped.
set -euo pipefail
source "$(dirname "$0")/apt_install.sh"
log() { printf '[setup-cc] %s\n' "$*"; }
if command -v "${CC:-cc}" >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1; then
  log "C compiler present"
  exit 0
fi
if ! apt_install gcc libc6-dev; then
  log "WARNING: no C compiler, and none can be installed here (needs root and apt-get);"
  log "         R_MP will run as torch ops (slower on the cpu backend). Install gcc to use the fused kernel."
  exit 0
fi
log "installed $(gcc --version | head -1)"
