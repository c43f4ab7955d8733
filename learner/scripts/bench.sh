#!/usr/bin/env bash
# Reproduces learner/BENCHMARKS.md (dev profile, 1 libtorch thread per run).
# Runs go to runs/gen2 (git-ignored). Two training streams run side by side,
# one per core: the main model (846 steps), and the four Table I/II runs
# (203 steps each) one after the other. About 35-40 min of wall time on the
# shared 2-core machine (more when other builds run).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build -p s2s-learner --bins --examples
B=target/debug/s2s-learner
R=runs/gen2
mkdir -p $R/eval $R/logs

# 1. datasets (stand-in calibration, default workspace box)
$B build-dataset --out $R/ds1000 --n 1000 --seed 1                   # Table I
$B build-dataset --out $R/test500 --n 500 --seed 2                   # held-out test set
$B build-dataset --out $R/cross1000_plain --n 1000 --seed 3 --self-crossing             # Table II
$B build-dataset --out $R/cross1000_grad  --n 1000 --seed 3 --self-crossing --gradient  # Table II
$B build-dataset --out $R/ds12600 --n 12600 --seed 11                # main model (95:5)

# 2. profile of one training step (batch 128 + 64 augmentation images)
target/debug/examples/profile_step $R/ds1000 1 | tee $R/logs/profile_1thread.txt
target/debug/examples/profile_step $R/ds1000 2 | tee $R/logs/profile_2threads.txt

# 3. trainings: batch 128, Adam 1e-3, KL 1e-4, both augmentations; the
#    recipe of BENCHMARKS.md: constant lr, cosine decay over the last 20 %
#    of the steps to 1e-5, the authors' control-point MSE (weight 1) and
#    Euclidean distance (weight 0.2) added to the issue's loss
RECIPE="--cosine --decay-frac 0.2 --cp-weight 1 --eucl-weight 0.2"
$B train --out $R/main --dataset $R/ds12600 --val-frac 0.05 --epochs 9 --eval-every 94 --ckpt-every 677 --quiet $RECIPE > $R/logs/main.log 2>&1 &
(
$B train --out $R/t1_novae --dataset $R/ds1000 --epochs 29 --eval-every 29 --ckpt-every 50 --quiet --no-vae $RECIPE
$B train --out $R/t1_vae   --dataset $R/ds1000 --epochs 29 --eval-every 29 --ckpt-every 50 --quiet $RECIPE
$B train --out $R/t2_grad  --dataset $R/cross1000_grad  --epochs 29 --eval-every 29 --ckpt-every 50 --quiet $RECIPE
$B train --out $R/t2_plain --dataset $R/cross1000_plain --epochs 29 --eval-every 29 --ckpt-every 50 --quiet $RECIPE
) > $R/logs/tables.log 2>&1 &
wait

# 4. evaluation (validation split = last 20 % of each dataset; test500 = all)
for r in t1_vae t1_novae; do $B evaluate --model $R/$r/model --dataset $R/ds1000 --out $R/eval/$r.json; done
for s in plain grad; do $B evaluate --model $R/t2_$s/model --dataset $R/cross1000_$s --out $R/eval/t2_$s.json --plots $R/plots_t2_$s; done
$B evaluate --model $R/main/model --dataset $R/ds12600 --val-frac 0.05 --out $R/eval/main_val.json
$B evaluate --model $R/main/model --dataset $R/test500 --split all --out $R/eval/main_test500.json --plots $R/plots_main
$B --threads 2 evaluate --model $R/main/model --dataset $R/test500 --split all --out $R/eval/main_test500_2threads.json
# the main model just before the learning-rate decay (step 677 checkpoint)
mkdir -p $R/main_step677 && cp $R/main/model/model.json $R/main_step677/ \
  && cp $R/main/ckpt-0000677/model.safetensors $R/main_step677/
$B evaluate --model $R/main_step677 --dataset $R/test500 --split all --out $R/eval/main_step677_test500.json
