#!/usr/bin/env bash
# Installs the Python environment of the s2s_bus package (python/), pinned,
# from PyPI, into an ignored folder of the repo. Idempotent and
# version-stamped: a second run that finds the same pins complete does
# nothing; a change of pins rebuilds the environment.
#
#   .native/python/  a venv with iceoryx2 0.10.0 (the version of the Rust
#                    iceoryx2 in Cargo.lock; checked below), gymnasium and
#                    numpy. s2s_bus itself is not installed into it: the
#                    venv is shared by every checkout that links .native,
#                    so `./dev python` puts this checkout's python/ first on
#                    PYTHONPATH instead (`pip install ./python` installs it
#                    elsewhere).
#
# Use: ./dev python -c 'import s2s_bus'
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
dir="$root/.native/python"
PY=${PYTHON:-python3}
# The pins. ICEORYX2_VERSION must equal the Rust crate's version in Cargo.lock.
ICEORYX2_VERSION=0.10.0
GYMNASIUM_VERSION=1.4.0
NUMPY_VERSION=2.3.5
PINS=("iceoryx2==$ICEORYX2_VERSION" "gymnasium==$GYMNASIUM_VERSION" "numpy==$NUMPY_VERSION")
stamp="$dir/.complete-$(printf '%s_' "${PINS[@]}" | tr -c 'A-Za-z0-9._=\n-' _)"

log() { printf '[setup-python] %s\n' "$*"; }

rust_ver=$(awk '/^name = "iceoryx2"$/ { getline; gsub(/version = |"/, ""); print; exit }' "$root/Cargo.lock")
if [ "$rust_ver" != "$ICEORYX2_VERSION" ]; then
  echo "setup-python: Cargo.lock has iceoryx2 $rust_ver but scripts/setup-python.sh pins the Python iceoryx2 $ICEORYX2_VERSION; change ICEORYX2_VERSION to $rust_ver" >&2
  exit 1
fi

if [ -f "$stamp" ] && "$dir/bin/python" -c 'import iceoryx2, gymnasium, numpy' 2>/dev/null; then
  log "python environment (${PINS[*]}) already installed in $dir"
  exit 0
fi

command -v "$PY" >/dev/null || { echo "setup-python: python3 (>= 3.10) is needed" >&2; exit 1; }
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' \
  || { echo "setup-python: $("$PY" --version) is too old; s2s_bus needs Python >= 3.10" >&2; exit 1; }
"$PY" -c 'import venv, ensurepip' 2>/dev/null \
  || { echo "setup-python: '$PY -m venv' does not work; install python3-venv" >&2; exit 1; }

log "creating $dir with ${PINS[*]}"
# Built in place; the stamp is written last, so an interrupted run is redone.
rm -rf "$dir"
"$PY" -m venv "$dir"
"$dir/bin/python" -m pip install --quiet --disable-pip-version-check --no-input "${PINS[@]}"
"$dir/bin/python" -c 'import iceoryx2, gymnasium, numpy' \
  || { echo "setup-python: installed but iceoryx2/gymnasium/numpy do not import" >&2; exit 1; }
touch "$stamp"
log "python environment ready in $dir"
