#!/usr/bin/env bash
# The main job: the Sketch-to-Skill pipeline on the simulator. Run through
# `./dev demo`, which installs and builds first. Kept current as the
# pipeline's parts land; it runs what exists today and says what does not.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/debug
out=${S2S_RUN_DIR:-runs/demo}
mkdir -p "$out"
echo "[demo] run folder: $out"
echo "[demo] 1/1 learner: libtorch check"
"$bin/s2s-learner" info
