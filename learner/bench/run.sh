#!/usr/bin/env bash
# The IBRL update, ours (tch, batched critic) beside PyTorch's (the ensemble
# as a loop of heads, and batched), in one run, interleaved per setting and
# repeated for --rounds rounds: this VM's speed drifts by up to 1.5x within
# minutes (neighbours), so each ratio is taken within one round, and the
# table gives the medians over the rounds.
#   learner/bench/run.sh [--updates N] [--rounds R] [--out DIR]
# Installs PyTorch 2.15.0 (the wheel libtorch comes from, with its CUDA
# dependencies: ~4 GB) into .native/torch-bench on first use; not a test
# dependency. Prints a markdown table; JSON per run in DIR (runs/bench-update).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
updates=40
rounds=3
out=runs/bench-update
while [ $# -gt 0 ]; do
  case "$1" in
    --updates) updates=$2; shift 2 ;;
    --rounds) rounds=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "usage: $0 [--updates N] [--rounds R] [--out DIR]" >&2; exit 2 ;;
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
for round in $(seq "$rounds"); do
  for threads in 1 2; do
    for heads in 2 10; do
      tag="e${heads}-t${threads}-r${round}"
      target/debug/s2s-learner --threads "$threads" rl bench-update --critic-heads "$heads" \
        --updates "$updates" --json "$out/rust-$tag.json"
      for critic in loop batched; do
        "$venv/bin/python" learner/bench/ibrl_update.py --critic "$critic" --critic-heads "$heads" \
          --threads "$threads" --updates "$updates" --json "$out/torch-$critic-$tag.json"
      done
      # The loop without the critic's weight gradients in the actor's step
      # (ours computes none there; the default computes and discards them).
      "$venv/bin/python" learner/bench/ibrl_update.py --critic loop --critic-heads "$heads" \
        --threads "$threads" --updates "$updates" --freeze-critic-in-actor-step \
        --json "$out/torch-loopfrozen-$tag.json"
    done
  done
done
"$venv/bin/python" - "$out" "$rounds" <<'PY'
import json, os, statistics, sys
d, rounds = sys.argv[1], int(sys.argv[2])
med = statistics.median
print(f"medians over {rounds} interleaved rounds (per-round ratios of p50s in brackets)")
print("| E | threads | ours (tch) update p50 | PyTorch loop p50 | PyTorch batched p50 | PyTorch loop, critic frozen in the actor step, p50 | speed vs PyTorch loop | vs PyTorch batched | vs PyTorch loop, frozen |")
print("|---|---|---|---|---|---|---|---|---|")
summary = []
for t in (1, 2):
    for e in (2, 10):
        r = lambda n, k: json.load(open(os.path.join(d, f"{n}-e{e}-t{t}-r{k}.json")))["update"]["p50_ms"]
        ks = range(1, rounds + 1)
        ours, loop, bat, frz = ([r(n, k) for k in ks] for n in ("rust", "torch-loop", "torch-batched", "torch-loopfrozen"))
        vl = [l / o for l, o in zip(loop, ours)]
        vb = [b / o for b, o in zip(bat, ours)]
        vf = [f / o for f, o in zip(frz, ours)]
        rng = lambda v: f"{min(v):.2f}–{max(v):.2f}"
        print(f"| {e} | {t} | {med(ours):.1f} ms | {med(loop):.1f} ms | {med(bat):.1f} ms | {med(frz):.1f} ms | "
              f"**{med(vl):.2f}×** ({rng(vl)}) | {med(vb):.2f}× ({rng(vb)}) | **{med(vf):.2f}×** ({rng(vf)}) |")
        summary.append(dict(critic_heads=e, threads=t, rounds=rounds, ours_p50_ms=ours, torch_loop_p50_ms=loop,
                            torch_batched_p50_ms=bat, torch_loop_frozen_p50_ms=frz, speed_vs_loop=vl,
                            speed_vs_batched=vb, speed_vs_loop_frozen=vf))
json.dump(summary, open(os.path.join(d, "summary.json"), "w"), indent=1)
PY
