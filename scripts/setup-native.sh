#!/usr/bin/env bash
# Installs the two native libraries the workspace links against, pinned, from
# PyPI only, into ignored folders of the repo. Idempotent: a second run that
# finds both complete does nothing.
#
#   .native/mujoco/   libmujoco.so.3.17.0 (+ libmujoco.so symlink)  for mujoco-rs 7.0
#   .native/libtorch/ CPU-only libtorch 2.15.0 (include/, lib/)      for tch 0.27
#
# See ../shared/docs/dependencies.md for why this recipe (no Python torch,
# ~550 MB instead of ~5 GB).
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
native="$root/.native"
MUJOCO_VERSION=3.17.0
TORCH_VERSION=2.15.0
NV_VERSION=13.2.86
PY=${PYTHON:-python3}

log() { printf '[setup-native] %s\n' "$*"; }

need_py() {
  command -v "$PY" >/dev/null || { echo "setup-native: python3 with pip is needed to fetch wheels from PyPI" >&2; exit 1; }
  "$PY" -m pip --version >/dev/null 2>&1 || { echo "setup-native: '$PY -m pip' does not work; install python3-pip" >&2; exit 1; }
}

# Extract members matching a glob from a wheel (a zip) into a folder, flattening
# the wheel-internal prefix given as $3.
unzip_members() {
  "$PY" - "$@" <<'PYEOF'
import fnmatch, os, shutil, sys, zipfile
wheel, dest, prefix, *patterns = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    for info in z.infolist():
        name = info.filename
        if info.is_dir() or not any(fnmatch.fnmatch(name, p) for p in patterns):
            continue
        rel = name[len(prefix):] if prefix and name.startswith(prefix) else os.path.basename(name)
        out = os.path.join(dest, rel)
        os.makedirs(os.path.dirname(out), exist_ok=True)
        with z.open(info) as src, open(out + ".part", "wb") as dst:
            shutil.copyfileobj(src, dst)
        os.replace(out + ".part", out)
PYEOF
}

install_mujoco() {
  local dir="$native/mujoco"
  if [ -f "$dir/.complete-$MUJOCO_VERSION" ] && [ -e "$dir/libmujoco.so" ]; then
    log "MuJoCo $MUJOCO_VERSION already installed in $dir"
    return
  fi
  need_py
  log "fetching MuJoCo $MUJOCO_VERSION from PyPI"
  local tmp; tmp=$(mktemp -d); trap 'rm -rf "$tmp"' RETURN
  "$PY" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
    --python-version 3.11 --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 \
    -d "$tmp" "mujoco==$MUJOCO_VERSION"
  rm -rf "$dir"; mkdir -p "$dir"
  unzip_members "$tmp"/mujoco-*.whl "$dir" "mujoco/" "mujoco/libmujoco.so.$MUJOCO_VERSION"
  ln -sf "libmujoco.so.$MUJOCO_VERSION" "$dir/libmujoco.so"
  touch "$dir/.complete-$MUJOCO_VERSION"
  log "MuJoCo installed in $dir"
}

install_libtorch() {
  local dir="$native/libtorch"
  if [ -f "$dir/.complete-$TORCH_VERSION" ] && [ -f "$dir/lib/libtorch_cpu.so" ]; then
    log "libtorch $TORCH_VERSION (CPU) already installed in $dir"
    return
  fi
  need_py
  log "fetching torch $TORCH_VERSION wheel and two CUDA runtime stubs from PyPI (~550 MB)"
  local tmp; tmp=$(mktemp -d); trap 'rm -rf "$tmp"' RETURN
  "$PY" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
    --python-version 3.11 --platform manylinux_2_28_x86_64 --platform manylinux_2_25_x86_64 \
    --platform manylinux2014_x86_64 -d "$tmp" \
    "torch==$TORCH_VERSION" "nvidia-cuda-runtime==$NV_VERSION" "nvidia-cuda-cupti==$NV_VERSION"
  rm -rf "$dir"; mkdir -p "$dir/lib"
  unzip_members "$tmp"/torch-*.whl "$dir" "torch/" "torch/include/*" \
    "torch/lib/libc10.so" "torch/lib/libtorch_cpu.so" "torch/lib/libgomp.so.1"
  unzip_members "$tmp"/nvidia_cuda_runtime*.whl "$dir/lib" "" "*/libcudart.so.13"
  unzip_members "$tmp"/nvidia_cuda_cupti*.whl "$dir/lib" "" "*/libcupti.so.13"
  # torch-sys always passes -ltorch; the wheel's libtorch.so needs the CUDA
  # libraries. An empty stand-in with the right soname satisfies the linker
  # (rustc links --as-needed, so nothing ends up depending on it).
  cc -shared -Wl,-soname,libtorch.so -o "$dir/lib/libtorch.so" -x c /dev/null
  echo "$TORCH_VERSION" > "$dir/build-version"
  touch "$dir/.complete-$TORCH_VERSION"
  log "libtorch installed in $dir"
}

case "${1:-all}" in
  mujoco) install_mujoco ;;
  libtorch) install_libtorch ;;
  all) install_mujoco; install_libtorch ;;
  *) echo "usage: $0 [all|mujoco|libtorch]" >&2; exit 2 ;;
esac
