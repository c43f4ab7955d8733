#!/usr/bin/env bash
# Real-time frame age at pairing (issue 24): the simulator in real time with
# the wrist camera at RATE frames/s, the controller on the wall clock (its
# sim config with clock = "wall"), and python/bench/frame_age.py driving
# S2SEnv(cameras=["wrist"]) for MINUTES. Needs the binaries built.
#
#   python/bench/frame_age.sh [--minutes 10] [--rate 30] [--out runs/frame-age]
set -euo pipefail
cd "$(dirname "$0")/../.."
minutes=10; rate=30; out=runs/frame-age
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes=$2; shift 2 ;;
    --rate) rate=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "frame_age: unknown argument $1" >&2; exit 2 ;;
  esac
done
mkdir -p "$out"; out=$(realpath "$out")
ns="s2s-frame-age-$$"
bin=target/debug
"$bin/s2s-hil-sim" --time-scale 1 --cameras wrist --camera-rate "$rate" --namespace "$ns" \
  --rtde-port 0 --script-port 0 --dashboard-port 0 --gripper-port 0 --no-snapshots \
  --out-dir "$out/sim" >"$out/sim.stdout" 2>"$out/sim.log" &
sim=$!
trap 'kill $sim ${ctl:-} 2>/dev/null || true' EXIT
for _ in $(seq 300); do grep -q '^s2s-hil-sim ready' "$out/sim.stdout" 2>/dev/null && break; sleep 0.1; done
ready=$(grep '^s2s-hil-sim ready' "$out/sim.stdout")
port_of() { sed -E "s/.* $1=[^ ]*:([0-9]+).*/\1/" <<<"$ready"; }
sed -e "s|^namespace = .*|namespace = \"$ns\"|" -e 's|^clock = "lockstep"|clock = "wall"|' \
  controller/config/sim.toml >"$out/controller.toml"
"$bin/s2s-controller" run --config "$out/controller.toml" \
  --ports "$(port_of rtde)" "$(port_of script)" "$(port_of dashboard)" >"$out/controller.stdout" 2>"$out/controller.log" &
ctl=$!
./dev python python/bench/frame_age.py --namespace "$ns" --minutes "$minutes" --out "$out/frame_age.json"
