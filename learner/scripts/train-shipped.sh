#!/usr/bin/env bash
# Reproduces the shipped generator learner/models/sim-reach-v1 and the camera
# framing A/B (learner/BENCHMARKS.md §10), dev profile, 1 libtorch thread per
# run, everything under `nice -n 19`.
#
#   learner/scripts/train-shipped.sh            datasets, both trainings, evaluations
#   S2S_SHIP_PARTS=new learner/scripts/train-shipped.sh   only the shipped (new-framing) model
#
# The calibrations are the two the simulator writes: cal-new.json (today's
# cameras, fovy 30°) and cal-old.json (the cameras before, fovy 55°, kept in
# learner/models/sim-reach-v1/ab/cal-old.json). The trainer resumes: if the
# machine stops, rerun with S2S_SHIP_RESUME=1.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --workspace --bins
R=${S2S_SHIP_DIR:-runs/gen5}
B="nice -n 19 target/debug/s2s-learner --threads 1"
PARTS=${S2S_SHIP_PARTS:-new,old}
EPOCHS=${S2S_SHIP_EPOCHS:-12}
has() { [[ ",$PARTS," == *",$1,"* ]]; }
mkdir -p "$R/logs" "$R/eval"
if [ ! -f "$R/cal-new.json" ]; then
  # the simulator writes its calibration at start; any task, the cameras are fixed
  d=$(mktemp -d)
  timeout 60 target/debug/s2s-hil-sim --lockstep --task empty --rtde-port 0 --script-port 0 \
    --dashboard-port 0 --gripper-port 0 --out-dir "$d" >"$d/stdout" 2>"$d/log" &
  for _ in $(seq 300); do [ -f "$d/calibration.json" ] && break; sleep 0.1; done
  sleep 0.5; kill %1 2>/dev/null || true; wait || true
  cp "$d/calibration.json" "$R/cal-new.json"
fi
[ -f "$R/cal-old.json" ] || cp learner/models/sim-reach-v1/ab/cal-old.json "$R/cal-old.json"
G="--family mixed --home=-0.30,-0.10,0.25 --box-min=-0.42,-0.26,0.0 --box-max=-0.18,0.10,0.28"
RECIPE="--widths 16,32,64,128 --batch 32 --recon-frac 0.125 --image-aug-frac 0.125 --cosine --decay-frac 0.35 --cp-weight 1 --eucl-weight 0.2 --normalize-sketches"
for f in new old; do
  has $f || continue
  [ -d "$R/$f-ds40000" ] || $B build-dataset --out "$R/$f-ds40000" --calibration "$R/cal-$f.json" --n 40000 --seed 12 $G
  [ -d "$R/$f-test500" ] || $B build-dataset --out "$R/$f-test500" --calibration "$R/cal-$f.json" --n 500 --seed 2 $G
done
# 39 200 train / 800 val = 1 225 steps an epoch. The old-framing run is the
# A/B's other arm: compared at equal steps (its checkpoints), then stopped.
has new && if [ "${S2S_SHIP_RESUME:-0}" = 1 ]; then
  $B train --out "$R/new-main" --resume --epochs "$EPOCHS" --quiet >"$R/logs/new-main.log" 2>&1 &
else
  $B train --out "$R/new-main" --dataset "$R/new-ds40000" --val-frac 0.02 --epochs "$EPOCHS" \
    --eval-every 500 --ckpt-every 1000 --quiet $RECIPE >"$R/logs/new-main.log" 2>&1 &
fi
has old && $B train --out "$R/old-main" --dataset "$R/old-ds40000" --val-frac 0.02 --epochs "$EPOCHS" \
  --eval-every 500 --ckpt-every 1000 --max-train-seconds "${S2S_SHIP_OLD_MAX_S:-1500}" --quiet $RECIPE \
  >"$R/logs/old-main.log" 2>&1 &
wait
has new && $B evaluate --model "$R/new-main/model" --dataset "$R/new-test500" --split all --out "$R/eval/new-test500.json" --plots "$R/plots-new"
echo "model in $R/new-main/model; copy model.json + model.safetensors to learner/models/sim-reach-v1/"
