#!/usr/bin/env bash
# Reproduces learner/BENCHMARKS.md (dev profile, 1 libtorch thread per run).
# Runs go to runs/gen (git-ignored). About 50 min of wall time on the shared
# 2-core machine when the four trainings of step 2 run side by side.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build -p s2s-learner
B=target/debug/s2s-learner
R=runs/gen
mkdir -p $R/eval $R/logs

# 1. datasets (stand-in calibration, default workspace box)
$B build-dataset --out $R/ds1000 --n 1000 --seed 1                   # Table I
$B build-dataset --out $R/test500 --n 500 --seed 2                   # held-out test set
$B build-dataset --out $R/cross1000_plain --n 1000 --seed 3 --self-crossing             # Table II
$B build-dataset --out $R/cross1000_grad  --n 1000 --seed 3 --self-crossing --gradient  # Table II
$B build-dataset --out $R/ds3000 --n 3000 --seed 11                  # main model

# 2. trainings (batch 128, Adam 1e-3, KL 1e-4, both augmentations; 80:20 split)
$B train --out $R/t1_vae   --dataset $R/ds1000 --epochs 30 --eval-every 21 --ckpt-every 21 --quiet &
$B train --out $R/t1_novae --dataset $R/ds1000 --epochs 30 --eval-every 21 --ckpt-every 21 --quiet --no-vae &
$B train --out $R/t2_plain --dataset $R/cross1000_plain --epochs 15 --eval-every 21 --ckpt-every 21 --quiet &
$B train --out $R/t2_grad  --dataset $R/cross1000_grad  --epochs 15 --eval-every 21 --ckpt-every 21 --quiet &
wait
$B train --out $R/main --dataset $R/ds3000 --epochs 20 --eval-every 38 --ckpt-every 19 --quiet

# 3. evaluation (validation split = last 20 % of each dataset; test500 = all)
for r in t1_vae t1_novae; do $B evaluate --model $R/$r/model --dataset $R/ds1000 --out $R/eval/$r.json; done
for s in plain grad; do $B evaluate --model $R/t2_$s/model --dataset $R/cross1000_$s --out $R/eval/t2_$s.json; done
$B evaluate --model $R/main/model --dataset $R/ds3000 --out $R/eval/main_val.json
$B evaluate --model $R/main/model --dataset $R/test500 --split all --out $R/eval/main_test500.json --plots $R/plots_main
# generation latency with 2 threads as well
$B --threads 2 evaluate --model $R/main/model --dataset $R/test500 --split all --out $R/eval/main_test500_2threads.json
