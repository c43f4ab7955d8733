#!/usr/bin/env bash
# The long soak of issue 28: the main job in real time (simulator at
# --time-scale 1, the controller on the wall clock, IBRL with --pace
# realtime) for about MINUTES of IBRL, while a sampler records the learner's
# memory and the run folder's size every 10 s. Writes into OUT:
#   soak.csv   t_s,learner_rss_kb,run_bytes,replay_bytes (the IBRL phase)
#   soak.svg   both over time
#   soak.json  RSS growth after the first 10 minutes, faults (controller log),
#              protective stops (simulator log), learner-caused holds, the time
#              in resets and per episode (rl/summary.json)
# Nothing else should run on the machine meanwhile: a real-time run on a
# loaded machine holds because the machine is slow, not the learner.
#
#   scripts/soak.sh [--minutes 60] [--out runs/soak] [--task button-press]
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=60
out=runs/soak
task=button-press
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --task) task=$2; shift 2 ;;
    *) echo "soak: unknown argument $1" >&2; exit 2 ;;
  esac
done
rm -rf "$out"
mkdir -p "$out"
out=$(realpath "$out")   # the learner's command line names it in full
# 7.5 env steps/s at most; the resets take about a third of the time.
steps=$((minutes * 60 * 75 / 10 * 2 / 3))
echo "[soak] $minutes min of IBRL in real time ≈ $steps env steps, into $out"
# frozen binaries and tree: a rebuild or a config edit during the hour
# changes nothing
scripts/freeze.sh "$out"
S2S_BIN_DIR=$(realpath "$out/bin") S2S_RUN_DIR=$out/run S2S_DEMO_REALTIME=1 S2S_DEMO_RL_STEPS=$steps S2S_DEMO_RL_EVAL_EVERY=0 \
  S2S_DEMO_RL_EVAL=${S2S_DEMO_RL_EVAL:-5} S2S_DEMO_BC_EPISODES=${S2S_DEMO_BC_EPISODES:-5} \
  "$out/src/scripts/demo.sh" --task "$task" >"$out/demo.log" 2>&1 &
demo=$!
csv=$out/soak.csv
echo "t_s,learner_rss_kb,run_bytes,replay_bytes" >"$csv"
t0=""
while kill -0 "$demo" 2>/dev/null; do
  pid=$(pgrep -f "s2s-learner .*rl run .*--out $out/run/rl" | head -1 || true)
  if [ -n "$pid" ] && [ -r "/proc/$pid/status" ]; then
    now=$(date +%s)
    [ -z "$t0" ] && t0=$now
    rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo 0)
    bytes=$(du -sb "$out/run/rl" 2>/dev/null | cut -f1 || echo 0)
    replay=$(stat -c %s "$out/run/rl/replay.bin" 2>/dev/null || echo 0)
    echo "$((now - t0)),${rss:-0},${bytes:-0},${replay:-0}" >>"$csv"
  fi
  sleep 10
done
rc=0
wait "$demo" || rc=$?
python3 - "$out" "$rc" <<'EOF'
import csv, json, pathlib, re, sys
out, rc = pathlib.Path(sys.argv[1]), int(sys.argv[2])
rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(open(out / "soak.csv"))]
def text(p):
    try:
        return re.sub(r"\x1b\[[0-9;]*m", "", (out / "run" / p).read_text(errors="replace"))
    except OSError:
        return ""
ctl, sim = text("controller.log"), text("sim.log") + text("sim.stdout")
faults = re.findall(r"to=Fault fault=FaultFlags\(([^)]*)\)", ctl)
summary = {}
try:
    summary = json.loads(text("rl/summary.json") or "{}")
except json.JSONDecodeError:
    pass
episodes = [json.loads(l) for l in text("rl/episodes.jsonl").splitlines() if l.strip()]
after10 = [r for r in rows if r["t_s"] >= 600]
growth = None
if after10:
    base = after10[0]["learner_rss_kb"]
    growth = max(r["learner_rss_kb"] for r in after10) / base - 1 if base else None
wall = summary.get("wall_s") or (rows[-1]["t_s"] if rows else 0)
res = {
    "rc": rc,
    "ibrl_wall_s": rows[-1]["t_s"] if rows else 0,
    "samples": len(rows),
    "rss_kb_first": rows[0]["learner_rss_kb"] if rows else None,
    "rss_kb_max": max((r["learner_rss_kb"] for r in rows), default=None),
    "rss_growth_after_10_min": growth,
    "run_bytes_end": rows[-1]["run_bytes"] if rows else None,
    "faults": faults,
    "operator_required": ctl.count("OPERATOR_REQUIRED"),
    "protective_stops": len(re.findall(r"protective stop at", sim)),
    "learner_caused_holds": summary.get("holds"),
    "env_steps": summary.get("env_steps"),
    "episodes": len(episodes),
    "reset_s": summary.get("reset_s"),
    "reset_share": (summary.get("reset_s") or 0) / wall if wall else None,
    "reset_s_per_episode": (summary.get("reset_s") or 0) / len(episodes) if episodes else None,
}
(out / "soak.json").write_text(json.dumps(res, indent=1))
print(json.dumps(res, indent=1))
# SVG: RSS (MB) and run folder size (MB) against minutes
W, H, P = 720, 360, 50
def poly(key, scale, colour):
    if not rows:
        return ""
    xs = [r["t_s"] / 60 for r in rows]
    ys = [r[key] * scale for r in rows]
    xm, ym = max(xs) or 1, max(ys) * 1.1 or 1
    pts = " ".join(f"{P + x / xm * (W - 2 * P):.1f},{H - P - y / ym * (H - 2 * P):.1f}" for x, y in zip(xs, ys))
    return (f'<polyline fill="none" stroke="{colour}" stroke-width="2" points="{pts}"/>'
            f'<text x="{W - P}" y="{H - P - ys[-1] / ym * (H - 2 * P) - 6:.1f}" text-anchor="end" fill="{colour}" font-size="12">'
            f'{key} {ys[-1]:.1f} MB (max {max(ys):.1f})</text>')
svg = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif">'
       f'<rect width="{W}" height="{H}" fill="white"/>'
       f'<line x1="{P}" y1="{H - P}" x2="{W - P}" y2="{H - P}" stroke="black"/>'
       f'<line x1="{P}" y1="{P}" x2="{P}" y2="{H - P}" stroke="black"/>'
       f'<text x="{W / 2}" y="{H - 12}" text-anchor="middle" font-size="12">minutes of IBRL in real time '
       f'({rows[-1]["t_s"] / 60 if rows else 0:.0f} min; each curve scaled to its own maximum)</text>'
       f'<text x="{W / 2}" y="24" text-anchor="middle" font-size="14">soak: learner memory and run folder size</text>'
       + poly("learner_rss_kb", 1 / 1024, "#1f77b4") + poly("run_bytes", 1 / 2**20, "#d62728") + "</svg>")
(out / "soak.svg").write_text(svg)
EOF
exit "$rc"
