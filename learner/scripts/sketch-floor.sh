#!/usr/bin/env bash
# The person's own end-point error: how far the end dots of a hand-drawn-like
# sketch (augment::hand_drawn, the family `./dev demo` draws with), once
# triangulated, land from the 3D point the sketch was meant to end on. That
# is the floor of any "demo end vs intended end" error for a system that
# goes where the sketch says (BENCHMARKS.md, "The main job").
#
#   learner/scripts/sketch-floor.sh [N] [ZOOM]   N sketches (default 48);
#       ZOOM: the person then places the end dot in the pad's magnifier,
#       enlarged ZOOM times (`collect sketch --end-dot-zoom`; `./dev demo`
#       uses 4); without it the end dot is where the stroke ended.
#
# The button-press sketch of the demo (home → down onto a button placed over
# the scene's range, press height 0.020 m) on the simulator's own cameras;
# the shipped generator with `--anchor ends` does the triangulation (its
# generated.json records the triangulated dots). Writes runs/floor/rows.csv
# (seed, intended x/y, dx/dy/dz mm, 3D mm, horizontal mm; runs/floor-zoomZ/ with a
# zoom) and prints the summary.
set -euo pipefail
cd "$(dirname "$0")/../.."
n=${1:-48}
zoom=${2:-}
zoom_args=()
out=runs/floor
if [ -n "$zoom" ]; then zoom_args=(--end-dot-zoom "$zoom"); out=runs/floor-zoom$zoom; fi
cargo build -p s2s-learner -p s2s-hil-sim --bins
mkdir -p "$out"
b=target/debug/s2s-learner
cal=$out/calibration.json
if [ ! -f "$cal" ]; then
  # the simulator writes its calibration at start; the cameras are fixed
  d=$(mktemp -d)
  timeout 60 target/debug/s2s-hil-sim --lockstep --task empty --rtde-port 0 --script-port 0 \
    --dashboard-port 0 --gripper-port 0 --out-dir "$d" >"$d/stdout" 2>"$d/log" &
  for _ in $(seq 300); do [ -f "$d/calibration.json" ] && break; sleep 0.1; done
  sleep 0.5; kill %1 2>/dev/null || true; wait || true
  cp "$d/calibration.json" "$cal"
fi
: >"$out/rows.csv"
for s in $(seq 1 "$n"); do
  # a button position over the scene's range (x −0.27…−0.20, y −0.19…−0.03)
  ex=$(awk -v s="$s" 'BEGIN { srand(s); printf "%.4f", -0.27 + 0.07 * rand() }')
  ey=$(awk -v s="$s" 'BEGIN { srand(s * 7 + 1); printf "%.4f", -0.19 + 0.16 * rand() }')
  $b collect sketch --calibration "$cal" --start=-0.30,-0.10,0.25 --end="$ex,$ey,0.020" \
    --hand-drawn-seed "$s" "${zoom_args[@]}" --out "$out/sketch.json" --path-out "$out/path.json" >/dev/null
  $b --threads 1 generate --model learner/models/sim-reach-v1 --calibration "$cal" \
    --sketch "$out/sketch.json" --m 1 --seed "$s" --anchor ends --out "$out/generated.json" >/dev/null
  python3 - "$s" "$out" <<'PY'
import json, math, sys
s, out = sys.argv[1], sys.argv[2]
e = json.load(open(f"{out}/generated.json"))["anchor"]["end"]["point"]
r = json.load(open(f"{out}/path.json"))["trajectories"][0][-1]
d = [1e3 * (e[i] - r[i]) for i in range(3)]
with open(f"{out}/rows.csv", "a") as f:
    f.write(f"{s},{r[0]:.4f},{r[1]:.4f},{d[0]:.2f},{d[1]:.2f},{d[2]:.2f},"
            f"{math.hypot(*d):.2f},{math.hypot(d[0], d[1]):.2f}\n")
PY
done
python3 - "$out/rows.csv" <<'PY'
import csv, statistics as st, sys
rows = [list(map(float, r)) for r in csv.reader(open(sys.argv[1]))]
d3 = sorted(r[6] for r in rows)
print(f"{len(rows)} sketches: end dots vs intended end: mean {st.mean(d3):.1f} mm, "
      f"median {d3[len(d3) // 2]:.1f}, max {d3[-1]:.1f}, within 8 mm {sum(x <= 8 for x in d3) / len(d3):.0%}; "
      f"horizontal mean {st.mean(r[7] for r in rows):.1f} mm, |dz| mean {st.mean(abs(r[5]) for r in rows):.1f} mm")
PY
