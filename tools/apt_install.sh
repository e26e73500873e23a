#!/usr/bin/env bash
# Sourced by the set-up scripts: apt_install PKG... installs Debian packages (refreshing the
# package lists once if the first try fails). Returns 1, installing nothing, without root or apt.
apt_install() {
  if ! command -v apt-get >/dev/null 2>&1 || [ "$(id -u)" != 0 ]; then
    return 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  if ! apt-get install -y -q --no-install-recommends "$@" >/dev/null 2>&1; then
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends "$@" >/dev/null
  fi
}
