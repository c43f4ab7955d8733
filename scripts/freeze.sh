#!/usr/bin/env bash
# Freezes what a long measurement runs: builds the binaries once (`./dev
# setup`, `cargo build`), copies them into DIR/bin, writes DIR/bin/commit,
# and unpacks the committed tree into DIR/src (its scripts/demo.sh, configs
# and shipped model). Run DIR/src/scripts/demo.sh with S2S_BIN_DIR=DIR/bin:
# a rebuild or an edited config during the measurement then changes nothing
# it runs. Uncommitted changes are in the binaries (said in DIR/bin/commit)
# but not in DIR/src: commit first.
#
#   scripts/freeze.sh DIR
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/freeze.sh DIR}
./dev setup >/dev/null
cargo build --workspace --bins
mkdir -p "$out/bin"
cp target/debug/s2s-hil-sim target/debug/s2s-controller target/debug/s2s-learner "$out/bin/"
git rev-parse --short HEAD >"$out/bin/commit"
if git status --porcelain --untracked-files=no | grep -q .; then
  echo "(binaries with uncommitted changes)" >>"$out/bin/commit"
fi
rm -rf "$out/src" && mkdir -p "$out/src"
git archive HEAD | tar -x -C "$out/src"
