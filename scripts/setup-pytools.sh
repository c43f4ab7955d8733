#!/usr/bin/env bash
# Installs the Python tools the tests use as third-party peers, pinned, from
# PyPI, into an ignored folder of the repo. Idempotent: a second run that
# finds them complete does nothing.
#
#   .native/pytools/  SDU ur-rtde 1.6.5 (python modules rtde_receive, rtde_io,
#                     rtde_control, dashboard_client) — an outside RTDE client
#                     that s2s-rtde's interop test runs against its server.
#
# Use: PYTHONPATH=.native/pytools python3 -c 'import rtde_receive'
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
dir="$root/.native/pytools"
UR_RTDE_VERSION=1.6.5
PY=${PYTHON:-python3}
stamp="$dir/.complete-ur-rtde-$UR_RTDE_VERSION"

log() { printf '[setup-pytools] %s\n' "$*"; }

if [ -f "$stamp" ] && PYTHONPATH="$dir" "$PY" -c 'import rtde_receive, rtde_io' 2>/dev/null; then
  log "ur-rtde $UR_RTDE_VERSION already installed in $dir"
  exit 0
fi

command -v "$PY" >/dev/null || { echo "setup-pytools: python3 is needed" >&2; exit 1; }
"$PY" -m pip --version >/dev/null 2>&1 || { echo "setup-pytools: '$PY -m pip' does not work; install python3-pip" >&2; exit 1; }

log "installing ur-rtde==$UR_RTDE_VERSION into $dir"
rm -rf "$dir.part"
"$PY" -m pip install --quiet --disable-pip-version-check --no-input \
  --target "$dir.part" "ur-rtde==$UR_RTDE_VERSION"
PYTHONPATH="$dir.part" "$PY" -c 'import rtde_receive, rtde_io' \
  || { echo "setup-pytools: ur-rtde installed but does not import" >&2; exit 1; }
rm -rf "$dir"
mv "$dir.part" "$dir"
touch "$stamp"
log "ur-rtde $UR_RTDE_VERSION ready"
