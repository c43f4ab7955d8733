#!/usr/bin/env bash
# One equal-compute A/B run of learner/BENCHMARKS.md §2:
#   learner/scripts/ab.sh NAME SECONDS [train flags...]
# trains on runs/gen2/ds12600 (12 600 trajectories, seed 11; 5 % validation)
# for SECONDS training seconds (constant lr 1e-3 unless the flags say
# otherwise; the authors' two extra loss terms on), then evaluates on
# runs/gen2/test500 (seed 2). Under `nice -n 19`; run four side by side so
# that they share the cores equally. Datasets: `s2s-learner build-dataset
# --out runs/gen2/ds12600 --n 12600 --seed 11` and `... test500 --n 500 --seed 2`.
set -euo pipefail
cd "$(dirname "$0")/../.."
n=$1; secs=$2; shift 2
R=${S2S_AB_DIR:-runs/gen3/ab}
mkdir -p $R
nice -n 19 target/debug/s2s-learner train --out $R/$n --dataset runs/gen2/ds12600 --val-frac 0.05 --epochs 40 \
  --ckpt-every 100000 --quiet --cp-weight 1 --eucl-weight 0.2 --max-train-seconds $secs "$@" > $R/$n.log 2>&1
nice -n 19 target/debug/s2s-learner evaluate --model $R/$n/model --dataset runs/gen2/test500 --split all --out $R/$n.test500.json >> $R/$n.log 2>&1
echo "$n done $(date -u +%T)" >> $R/$n.log
