#!/usr/bin/env bash
# Installs the Debian packages gsdata needs outside Python.
#   required: libusb-1.0-0 (open3d and pyusb load it at import time)
#   optional: slurm-wlm, munge (the Slurm executor tests start a local cluster;
#             without them those tests skip)
#             chromium, chromium-driver (the report and viewer tests drive headless Chromium
#             with selenium; without them those tests skip)
# Safe to run repeatedly: dpkg-query is asked first and apt is only touched for what is
# missing, so a second run is fast and works offline.
# Exit status: non-zero only when a required package is missing and could not be installed.
set -euo pipefail

readonly REQUIRED=(libusb-1.0-0)
readonly OPTIONAL=(slurm-wlm munge chromium chromium-driver)

log() { printf 'install-system-deps: %s\n' "$*" >&2; }

is_installed() {
  dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q '^install ok installed$'
}

missing_of() {
  local pkg
  for pkg in "$@"; do
    is_installed "$pkg" || printf '%s\n' "$pkg"
  done
}

# Runs apt-get quietly; its output is shown only when it fails.
quiet_apt() {
  local out
  out=$(mktemp)
  if DEBIAN_FRONTEND=noninteractive apt-get -qq "$@" >"$out" 2>&1; then
    rm -f "$out"
    return 0
  fi
  log "apt-get $* failed:"
  cat "$out" >&2
  rm -f "$out"
  return 1
}

mapfile -t missing_required < <(missing_of "${REQUIRED[@]}")
mapfile -t missing_optional < <(missing_of "${OPTIONAL[@]}")

if [[ ${#missing_required[@]} -eq 0 && ${#missing_optional[@]} -eq 0 ]]; then
  log "all present: ${REQUIRED[*]} ${OPTIONAL[*]}"
  exit 0
fi

cannot=""
if [[ $(id -u) -ne 0 ]]; then
  cannot="not running as root"
elif ! command -v apt-get >/dev/null 2>&1; then
  cannot="apt-get not found"
fi

if [[ -n $cannot ]]; then
  if [[ ${#missing_optional[@]} -gt 0 ]]; then
    log "note: the Slurm or browser tests will be skipped; to run them install: ${missing_optional[*]}"
  fi
  if [[ ${#missing_required[@]} -gt 0 ]]; then
    log "cannot install ($cannot); please install: ${missing_required[*]}"
    log "  e.g. sudo apt-get install -y ${missing_required[*]}"
    exit 1
  fi
  exit 0
fi

log "installing: ${missing_required[*]} ${missing_optional[*]}"
if ! quiet_apt update; then
  log "apt-get update failed; trying the install with the current package lists"
fi

if [[ ${#missing_required[@]} -gt 0 ]]; then
  quiet_apt install -y --no-install-recommends "${missing_required[@]}" || true
  still=$(missing_of "${missing_required[@]}" | tr '\n' ' ')
  if [[ -n $still ]]; then
    log "required packages still missing: $still"
    exit 1
  fi
fi

if [[ ${#missing_optional[@]} -gt 0 ]]; then
  # --no-install-recommends keeps slurm-wlm from pulling in mail and X11 extras (and chromium lean).
  quiet_apt install -y --no-install-recommends "${missing_optional[@]}" || true
  still=$(missing_of "${missing_optional[@]}" | tr '\n' ' ')
  if [[ -n $still ]]; then
    log "note: could not install $still; the Slurm or browser tests will be skipped"
  fi
fi

log "done: ${REQUIRED[*]} ${OPTIONAL[*]} checked"
