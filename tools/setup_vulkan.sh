#!/usr/bin/env bash
# Make sure a Vulkan device usable by SAPIEN exists on this machine.
#
# SAPIEN needs Vulkan even for physics-only runs. With a GPU driver present we do
# nothing. Without one we need Mesa's lavapipe >= 24.3 (Debian 12's own 22.3 fails with
# "failed to find a rendering device"). If the configured apt sources do not offer a
# new enough mesa-vulkan-drivers, we add the distribution's backports suite, deriving the
# mirror URI from the machine's existing Debian sources (no host name lives in this repo).
# Idempotent: a second run only checks versions and returns.
set -euo pipefail

MIN_MESA="24.3"

log() { printf '[setup-vulkan] %s\n' "$*"; }

version_ge() {  # version_ge A B -> true when A >= B (Debian version ordering)
  dpkg --compare-versions "$1" ge "$2"
}

installed_version() {
  dpkg-query -W -f='${Status} ${Version}\n' "$1" 2>/dev/null | awk '/install ok installed/ {print $4}'
}

have_gpu_icd() {
  # A vendor ICD other than Mesa's (e.g. NVIDIA) means a real GPU driver is present.
  local d
  for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/nvidia/share/vulkan/icd.d; do
    [ -d "$d" ] || continue
    if ls "$d" 2>/dev/null | grep -qi nvidia; then return 0; fi
  done
  return 1
}

lavapipe_ok() {
  local v
  v=$(installed_version mesa-vulkan-drivers)
  [ -n "$v" ] && version_ge "$v" "$MIN_MESA" && [ -n "$(installed_version libvulkan1)" ]
}

if have_gpu_icd; then
  log "a GPU Vulkan driver is present; nothing to do"
  exit 0
fi
if lavapipe_ok; then
  log "lavapipe $(installed_version mesa-vulkan-drivers) present"
  exit 0
fi

if ! command -v apt-get >/dev/null 2>&1; then
  log "ERROR: no apt-get on this machine. Install Mesa's Vulkan drivers (lavapipe) >= $MIN_MESA"
  log "       and the Vulkan loader (libvulkan1) with your package manager, then rerun."
  exit 1
fi
if [ "$(id -u)" != 0 ]; then
  log "ERROR: installing Mesa lavapipe >= $MIN_MESA needs root (apt-get). Rerun as root,"
  log "       or install mesa-vulkan-drivers >= $MIN_MESA and libvulkan1 yourself."
  exit 1
fi

export DEBIAN_FRONTEND=noninteractive
candidate() { apt-cache policy "$1" 2>/dev/null | awk '/Candidate:/ {print $2}'; }

apt-get update -qq
cand=$(candidate mesa-vulkan-drivers)
target=()
if [ -z "$cand" ] || [ "$cand" = "(none)" ] || ! version_ge "$cand" "$MIN_MESA"; then
  . /etc/os-release
  codename="${VERSION_CODENAME:?cannot read the distribution codename}"
  bp="${codename}-backports"
  src=/etc/apt/sources.list.d/mpahrl-backports.sources
  # Derive the mirror from the first existing source that serves the release itself.
  uri=""
  if [ -f /etc/apt/sources.list.d/debian.sources ]; then
    uri=$(awk -v c="$codename" '
      /^URIs:/ {u=$2} /^Suites:/ {for (i=2;i<=NF;i++) if ($i==c) {print u; exit}}' \
      /etc/apt/sources.list.d/debian.sources)
  fi
  if [ -z "$uri" ] && [ -f /etc/apt/sources.list ]; then
    uri=$(awk -v c="$codename" '$1=="deb" && $3==c {print $2; exit}' /etc/apt/sources.list)
  fi
  if [ -z "$uri" ]; then
    log "ERROR: found no apt source for '$codename' to derive '$bp' from."
    log "       Add a '$bp' (or newer release) source by hand, then rerun."
    exit 1
  fi
  keyring=/usr/share/keyrings/debian-archive-keyring.gpg
  log "adding $bp from the machine's own mirror"
  {
    echo "Types: deb"
    echo "URIs: $uri"
    echo "Suites: $bp"
    echo "Components: main"
    [ -f "$keyring" ] && echo "Signed-By: $keyring"
  } > "$src"
  apt-get update -qq
  target=(-t "$bp")
  cand=$(apt-cache policy -t "$bp" mesa-vulkan-drivers | awk '/Candidate:/ {print $2}')
  if [ -z "$cand" ] || ! version_ge "$cand" "$MIN_MESA"; then
    log "ERROR: $bp offers mesa-vulkan-drivers '$cand' < $MIN_MESA."
    exit 1
  fi
fi
log "installing mesa-vulkan-drivers $cand"
apt-get install -y -qq --no-install-recommends "${target[@]}" mesa-vulkan-drivers libvulkan1 >/dev/null
lavapipe_ok || { log "ERROR: lavapipe still missing after install"; exit 1; }
log "lavapipe $(installed_version mesa-vulkan-drivers) installed"
