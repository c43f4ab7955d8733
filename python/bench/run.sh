#!/usr/bin/env bash
# Starts the simulator (lockstep) and the controller on a private namespace,
# runs python/bench/step_overhead.py against them, stops both.
#   python/bench/run.sh [--steps N]     (after cargo build -p s2s-hil-sim -p s2s-controller -p s2s-tests --bins)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${S2S_BIN:-$root/target/debug}
tmp=$(mktemp -d)
ns="s2s-bench-$$"
cleanup() { kill "${ctl:-}" "${sim:-}" 2>/dev/null || true; wait 2>/dev/null || true; rm -rf "$tmp"; }
trap cleanup EXIT
"$bin/s2s-hil-sim" --lockstep --lockstep-rate 7.5 --host 127.0.0.1 --rtde-port 0 --script-port 0 \
  --dashboard-port 0 --gripper-port 0 --no-snapshots --out-dir "$tmp" > "$tmp/sim.out" 2>/dev/null &
sim=$!
for _ in $(seq 600); do grep -q '^s2s-hil-sim ready' "$tmp/sim.out" 2>/dev/null && break; sleep 0.1; done
ready=$(grep '^s2s-hil-sim ready' "$tmp/sim.out")
port() { sed -n "s/.* $1=[^ ]*:\([0-9]*\).*/\1/p" <<<"$ready"; }
sed -e 's/^namespace = .*//' "$root/controller/config/sim.toml" > "$tmp/controller.toml"
"$bin/s2s-controller" run --config "$tmp/controller.toml" --namespace "$ns" \
  --ports "$(port rtde)" "$(port script)" "$(port dashboard)" 2> "$tmp/controller.log" > /dev/null &
ctl=$!
"$root/dev" python "$root/python/bench/step_overhead.py" --namespace "$ns" \
  --rust-learner "$bin/s2s-test-learner" "$@"
