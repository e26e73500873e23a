#!/usr/bin/env bash
# A headless browser for the test that renders the planner's 3-D HTML page (mpahrl plan --out).
# Installs the distribution's chromium with apt when missing (root); idempotent.
set -euo pipefail
source "$(dirname "$0")/apt_install.sh"
log() { printf '[setup-chromium] %s\n' "$*"; }
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
  log "chromium present"
  exit 0
fi
if ! apt_install chromium; then
  log "WARNING: chromium is missing and cannot be installed here (needs root and apt-get);"
  log "         the HTML rendering test will be skipped. Install chromium to run it."
  exit 0
fi
log "installed $(chromium --version 2>/dev/null || echo chromium)"
