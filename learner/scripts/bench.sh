#!/usr/bin/env bash
# Reproduces learner/BENCHMARKS.md (dev profile, 1 libtorch thread per run,
# everything under `nice -n 19` because the 2-core machine is shared).
# Runs go to runs/gen4 (git-ignored). Two training streams run side by side,
# one per core: the main model, and the four Table I/II runs one after the
# other. About an hour of wall time on the shared 2-core machine (more when
# other builds run); the main run stops at MAIN_MAX_S training seconds even
# if its schedule is not finished (then model/ holds the weights reached and
# the numbers are partial — BENCHMARKS.md says which).
#
# The A/B runs that chose the recipe are not rerun here; BENCHMARKS.md §2
# gives their commands (runs/gen3/ab.sh style: equal training seconds,
# side by side).
#
# S2S_BENCH_BIN=PATH runs a copy of s2s-learner (so rebuilds during the hour
# do not change it). S2S_BENCH_PARTS=main runs only the main model and its evaluations (one
# core; the Table I/II numbers then stay those of the last full run).
set -euo pipefail
cd "$(dirname "$0")/../.."
# the same build as ./dev test (a -p build would recompile with other features)
cargo build --workspace --bins --examples
B="nice -n 19 ${S2S_BENCH_BIN:-target/debug/s2s-learner}"
R=${S2S_BENCH_DIR:-runs/gen4}
MAIN_EPOCHS=${MAIN_EPOCHS:-20}
MAIN_MAX_S=${MAIN_MAX_S:-4000}
TABLE_EPOCHS=${TABLE_EPOCHS:-100}
PARTS=${S2S_BENCH_PARTS:-main,tables}
has() { [[ ",$PARTS," == *",$1,"* ]]; }
mkdir -p $R/eval $R/logs
uptime | tee $R/logs/load_start.txt

# 1. datasets (stand-in calibration, default workspace box)
has tables && [ ! -d $R/ds1000 ] && $B build-dataset --out $R/ds1000 --n 1000 --seed 1     # Table I
[ -d $R/test500 ]         || $B build-dataset --out $R/test500 --n 500 --seed 2     # held-out test set
has tables && [ ! -d $R/cross1000_plain ] && $B build-dataset --out $R/cross1000_plain --n 1000 --seed 3 --self-crossing             # Table II
has tables && [ ! -d $R/cross1000_grad ] && $B build-dataset --out $R/cross1000_grad  --n 1000 --seed 3 --self-crossing --gradient  # Table II
has main && [ ! -d $R/ds40000 ] && $B build-dataset --out $R/ds40000 --n 40000 --seed 12  # main model (98:2)

# 2. trainings. The recipe (BENCHMARKS.md §2): conv widths 16-32-64-128,
#    batch 32, Adam 1e-3 constant then a cosine decay to 1e-5 over the last
#    20 % of the steps, the decoder on 1/8 of each view's batch plus 4
#    image-only augmentation images (1/8 of the batch) per step, KL 1e-4, the
#    authors' control-point MSE (1) and Euclidean distance (0.2) terms.
RECIPE="--widths 16,32,64,128 --batch 32 --recon-frac 0.125 --image-aug-frac 0.125 --cosine --decay-frac 0.2 --cp-weight 1 --eucl-weight 0.2"
# The main model (this session): sketch normalisation (stroke width and dot
# size redrawn at the rasteriser's defaults before encoding) and the cosine
# decay over the last 35 % of its 20 epochs. The Table I/II runs keep RECIPE
# (last session's), so their numbers compare with the earlier ones.
MAIN_RECIPE="--widths 16,32,64,128 --batch 32 --recon-frac 0.125 --image-aug-frac 0.125 --cosine --decay-frac 0.35 --cp-weight 1 --eucl-weight 0.2 --normalize-sketches"
# main: 39 200 train / 800 val, 1 225 steps per epoch; checkpoints every 1/5 of
# the steps (the two newest are kept)
total=$(( MAIN_EPOCHS * 1225 ))
has main && $B train --out $R/main --dataset $R/ds40000 --val-frac 0.02 --epochs $MAIN_EPOCHS \
  --eval-every 1225 --ckpt-every $(( total / 5 )) --max-train-seconds $MAIN_MAX_S --quiet $MAIN_RECIPE > $R/logs/main.log 2>&1 &
# Tables I/II: 800 train / 200 val, 25 steps per epoch
T="--epochs $TABLE_EPOCHS --eval-every 250 --ckpt-every 250 --quiet $RECIPE"
has tables && (
# profile of one training step with the recipe's widths and decoder subset
# (batch 128 + 64 augmentation images, as last session's profile, so the rows
# compare), on the second core while the main run starts
nice -n 19 target/debug/examples/profile_step $R/ds1000 1 16,32,64,128 recon=0.125 > $R/logs/profile_1thread.txt
nice -n 19 target/debug/examples/profile_step $R/ds1000 2 16,32,64,128 recon=0.125 > $R/logs/profile_2threads.txt
$B train --out $R/t1_novae --dataset $R/ds1000 --no-vae $T
$B train --out $R/t1_vae   --dataset $R/ds1000 $T
$B train --out $R/t2_grad  --dataset $R/cross1000_grad $T
$B train --out $R/t2_plain --dataset $R/cross1000_plain $T
) > $R/logs/tables.log 2>&1 &
wait
uptime | tee $R/logs/load_end.txt

# 3. evaluation (validation split = last 20 % of each table dataset; test500 = all)
if has tables; then
for r in t1_vae t1_novae; do $B evaluate --model $R/$r/model --dataset $R/ds1000 --out $R/eval/$r.json; done
for s in plain grad; do $B evaluate --model $R/t2_$s/model --dataset $R/cross1000_$s --out $R/eval/t2_$s.json --plots $R/plots_t2_$s; done
fi
has main || exit 0
$B evaluate --model $R/main/model --dataset $R/ds40000 --val-frac 0.02 --out $R/eval/main_val.json
$B evaluate --model $R/main/model --dataset $R/test500 --split all --out $R/eval/main_test500.json --plots $R/plots_main
# what the normalisation does: the same model with it switched off
$B evaluate --model $R/main/model --dataset $R/test500 --split all --normalize-sketches off --out $R/eval/main_test500_no_normalize.json
$B --threads 2 evaluate --model $R/main/model --dataset $R/test500 --split all --out $R/eval/main_test500_2threads.json
