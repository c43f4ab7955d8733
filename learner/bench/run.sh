#!/usr/bin/env bash
# The IBRL update, ours (tch, batched critic) beside PyTorch's (the ensemble
# as a loop of heads, and batched), in one run, interleaved per setting.
#   learner/bench/run.sh [--updates N] [--out DIR]
# Installs PyTorch 2.15.0 (the wheel libtorch comes from, with its CUDA
# dependencies: ~4 GB) into .native/torch-bench on first use; not a test
# dependency. Prints a markdown table; JSON per run in DIR (runs/bench-update).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
updates=40
out=runs/bench-update
while [ $# -gt 0 ]; do
  case "$1" in
    --updates) updates=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "usage: $0 [--updates N] [--out DIR]" >&2; exit 2 ;;
  esac
done
venv=.native/torch-bench
if ! "$venv/bin/python" -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.15.0")' 2>/dev/null; then
  echo "[bench] installing torch 2.15.0 into $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check torch==2.15.0 numpy==2.3.5
fi
scripts/setup-native.sh >/dev/null
cargo build --quiet -p s2s-learner --bin s2s-learner
mkdir -p "$out"
for threads in 1 2; do
  for heads in 2 10; do
    tag="e${heads}-t${threads}"
    target/debug/s2s-learner --threads "$threads" rl bench-update --critic-heads "$heads" \
      --updates "$updates" --json "$out/rust-$tag.json"
    for critic in loop batched; do
      "$venv/bin/python" learner/bench/ibrl_update.py --critic "$critic" --critic-heads "$heads" \
        --threads "$threads" --updates "$updates" --json "$out/torch-$critic-$tag.json"
    done
  done
done
"$venv/bin/python" - "$out" <<'PY'
import json, sys, os
d = sys.argv[1]
print("| E | threads | ours (tch, batched) update p50 / mean | PyTorch loop p50 / mean | PyTorch batched p50 / mean | speed vs PyTorch loop (p50) | vs PyTorch batched (p50) |")
print("|---|---|---|---|---|---|---|")
for t in (1, 2):
    for e in (2, 10):
        r = lambda n: json.load(open(os.path.join(d, f"{n}-e{e}-t{t}.json")))["update"]
        ours, loop, bat = r("rust"), r("torch-loop"), r("torch-batched")
        print(f"| {e} | {t} | {ours['p50_ms']:.1f} / {ours['mean_ms']:.1f} ms | {loop['p50_ms']:.1f} / {loop['mean_ms']:.1f} ms | "
              f"{bat['p50_ms']:.1f} / {bat['mean_ms']:.1f} ms | **{loop['p50_ms'] / ours['p50_ms']:.2f}×** | {bat['p50_ms'] / ours['p50_ms']:.2f}× |")
PY
