#!/usr/bin/env bash
# Runs the main job (`./dev demo`) over tasks × seeds × repeats, one run at a
# time, and tallies what issue 28 asks of unattended runs: runs that ended
# early, protective stops, pose-limit faults, other faults, and BC against
# the selected IBRL agent's greedy success. Resumable: a run with a line in
# RESULTS is not run again (kill it, start it again, it goes on).
#
#   scripts/main-job-batch.sh [--out DIR] [--tasks "button-press toast-press pick-place"]
#                             [--seeds "1 2 … 10"] [--repeats N]
#   scripts/main-job-batch.sh --out DIR --table      # print the tally only
#
# Every run's folder is DIR/<task>-s<seed>-r<repeat>/ (the demo's run folder,
# with its logs); one JSON line per run in DIR/results.jsonl. It runs
# `scripts/freeze.sh DIR` once (the binaries in DIR/bin, the committed tree
# in DIR/src), so a rebuild or an edited config during the batch does not
# change what half its runs ran; DIR/bin/commit says which commit.
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/batch
tasks="button-press toast-press pick-place"
seeds="1 2 3 4 5 6 7 8 9 10"
repeats=1
table_only=0
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --tasks) tasks=$2; shift 2 ;;
    --seeds) seeds=$2; shift 2 ;;
    --repeats) repeats=$2; shift 2 ;;
    --table) table_only=1; shift ;;
    *) echo "main-job-batch: unknown argument $1" >&2; exit 2 ;;
  esac
done
mkdir -p "$out"
out=$(realpath "$out")   # the snapshot's demo.sh runs in DIR/src
results=$out/results.jsonl
touch "$results"

summarise() { # name task seed repeat rc wall_s dir
  python3 - "$@" <<'EOF'
import json, re, sys, pathlib
name, task, seed, rep, rc, wall, d = sys.argv[1:]
d = pathlib.Path(d)
def text(p):
    try:
        return (d / p).read_text(errors="replace")
    except OSError:
        return ""
ctl = re.sub(r"\x1b\[[0-9;]*m", "", text("controller.log"))
sim = re.sub(r"\x1b\[[0-9;]*m", "", text("sim.log")) + text("sim.stdout")
faults = re.findall(r"to=Fault fault=FaultFlags\(([^)]*)\)", ctl)
rep_json = {}
try:
    rep_json = json.loads(text("report.json") or "{}")
except json.JSONDecodeError:
    pass
bc = (rep_json.get("bc") or {}).get("success_rate")
rl = rep_json.get("rl") or {}
row = {
    "run": name, "task": task, "seed": int(seed), "repeat": int(rep),
    "rc": int(rc), "ended_early": int(rc) != 0, "wall_s": float(wall),
    "protective_stops": len(re.findall(r"protective stop at", sim)),
    "pose_limit_faults": sum("POSE_LIMIT" in f for f in faults),
    "faults": faults,
    "operator_required": ctl.count("OPERATOR_REQUIRED"),
    "bc": bc,
    "ibrl_greedy": rl.get("greedy_success_rate"),
    "greedy_episodes": rl.get("greedy_episodes"),
    "selected": rl.get("selected"),
    "evals": [e.get("success_rate") for e in (rl.get("evals") or [])],
}
print(json.dumps(row))
EOF
}

table() {
  python3 - "$results" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
pol = lambda r: (r.get("selected") or {}).get("policy", "ibrl")
print(f"{'run':<24} {'rc':>3} {'stops':>5} {'pose':>4} {'faults':<28} {'BC':>5} {'final':>5} {'took':>4} evals during training")
for r in rows:
    f = lambda v: "-" if v is None else f"{v:.2f}"
    print(f"{r['run']:<24} {r['rc']:>3} {r['protective_stops']:>5} {r['pose_limit_faults']:>4} "
          f"{','.join(r['faults'])[:28]:<28} {f(r['bc']):>5} {f(r['ibrl_greedy']):>5} {pol(r):>4} {r['evals']}")
n = len(rows)
early = sum(r["ended_early"] for r in rows)
stops = sum(r["protective_stops"] for r in rows)
pose = sum(r["pose_limit_faults"] for r in rows)
bp = [r for r in rows if r["task"] == "button-press" and r["bc"] is not None and r["ibrl_greedy"] is not None]
ge = sum(r["ibrl_greedy"] >= r["bc"] for r in bp)
il = sum(pol(r) == "il" for r in bp)
# IBRL's own best: the best evaluation during training against BC
own = sum(bool(r["evals"]) and max(r["evals"]) >= r["bc"] for r in bp)
print(f"{n} runs: {early} ended early, {stops} protective stops, {pose} pose-limit faults, "
      f"{sum(bool(r['faults']) for r in rows)} with any fault, "
      f"{sum(r['operator_required'] for r in rows)} operator-required; "
      f"button-press final greedy >= BC in {ge} of {len(bp)} (pi_IL taken in {il}); "
      f"an IBRL evaluation during training >= BC in {own} of {len(bp)}")
EOF
}

if [ "$table_only" = 1 ]; then table; exit 0; fi
if [ ! -x "$out/bin/s2s-learner" ]; then
  scripts/freeze.sh "$out"
fi
echo "[batch] binaries of $(tr '\n' ' ' <"$out/bin/commit")in $out/bin"
for rep in $(seq 1 "$repeats"); do
  for seed in $seeds; do
    for task in $tasks; do
      name=$task-s$seed-r$rep
      grep -q "\"run\": \"$name\"" "$results" && continue
      dir=$out/$name
      rm -rf "$dir"
      echo "[batch] $name"
      t0=$(date +%s)
      rc=0
      S2S_BIN_DIR=$(realpath "$out/bin") S2S_RUN_DIR=$dir S2S_DEMO_SEED=$seed \
        "$out/src/scripts/demo.sh" --task "$task" >"$out/$name.log" 2>&1 || rc=$?
      summarise "$name" "$task" "$seed" "$rep" "$rc" "$(($(date +%s) - t0))" "$dir" >>"$results"
      tail -1 "$results"
      # keep the logs and summaries, not the replay and checkpoints
      rm -rf "$dir"/rl/ckpt-* "$dir"/rl/replay.bin "$dir"/rl/best "$dir"/train "$dir"/dataset
    done
  done
done
table
