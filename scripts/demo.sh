#!/usr/bin/env bash
# The main job: the Sketch-to-Skill pipeline on the simulator, with the real
# processes (s2s-hil-sim --lockstep, s2s-controller, s2s-learner) talking RTDE
# over loopback TCP and iceoryx2 shared memory. Run through `./dev demo
# [--task TASK]`, which installs and builds first.
#
#   --task TASK        button-press (default), toast-press or pick-place
#                      (or S2S_DEMO_TASK)
#
# Knobs (environment):
#   S2S_RUN_DIR        run folder (default runs/demo; wiped at the start)
#   S2S_DEMO_SEED      scene seed of the task objects and of the person's
#                      hand (default 7)
#   S2S_DEMO_MODEL     generator model folder (default: the shipped one,
#                      learner/models/sim-reach-v1, trained for the
#                      simulator's cameras)
#   S2S_DEMO_TRAIN     1: train a generator from scratch instead (short;
#                      S2S_DEMO_SAMPLES, S2S_DEMO_EPOCHS)
#   S2S_DEMO_SAMPLES   task-shaped trajectories in that dataset (default 800)
#   S2S_DEMO_EPOCHS    its training epochs (default 8)
#   S2S_DEMO_M         trajectories generated for the sketch = demos (default 3)
#   S2S_DEMO_ANCHOR    end-point anchoring of the generated paths: ends
#                      (default) or off (the paper's generator alone)
#   S2S_DEMO_HAND      1 (default): the scripted sketch is drawn like a person
#                      (hand-drawn-like family, the demo's seed); 0: the exact
#                      projection
#   S2S_DEMO_END_ZOOM  with S2S_DEMO_HAND=1: the person places the end dot in
#                      the pad's magnifier, enlarged this many times (default 4,
#                      the pad's "Place end dot"); 0: the end dot is where the
#                      drawn stroke ended
#   S2S_DEMO_PRESS_Z   button-press: the TCP height the person's sketch ends at
#                      (default 0.024, 6 mm under the pressed height; see below)
#   S2S_DEMO_THREADS   libtorch threads (default 2)
#   S2S_DEMO_REALTIME  1: the simulator in real time (no lockstep), the
#                      controller on its wall clock at 7.5 Hz and IBRL with
#                      `--pace realtime` (the actor never waits for an update),
#                      as on the robot; default 0 (lockstep, reproducible)
#   S2S_DEMO_BC_STEPS  behaviour-cloning optimiser steps (default 2000; 0 stops after
#                      the demos: no BC, no IBRL)
#   S2S_DEMO_BC_EPISODES  episodes the BC policy alone is evaluated (default 20)
#   S2S_DEMO_RL_STEPS  IBRL env-step budget (default 1200; 0 skips IBRL)
#   S2S_DEMO_MAX_STEPS episode step limit of BC/IBRL roll-outs (default 60; pick-place 120)
#   S2S_DEMO_RL_EVAL   greedy IBRL evaluation episodes after training, of the agent the
#                      selection rule took (default 20)
#   S2S_DEMO_RL_EVAL_EVERY  greedy evaluations during training every this many env
#                      steps (default 400; 0: none), S2S_DEMO_RL_EVAL_DURING episodes
#                      each (default 10); the final evaluation takes the best of them
#                      (`rl run --select best`: highest greedy success, the later of equals;
#                      π_IL alone when BC's evaluation beat every one of them)
#   S2S_DEMO_RL_ABLATION  1: also run IBRL without the discriminator (λ = 0), same budget
#   S2S_DEMO_PACE_AB   1 (lockstep only): also run IBRL with `--pace inline` (every
#                      update on the act path, the loop before the actor/learner
#                      split) into rl-inline/, same budget: the pace benchmark
#   S2S_DEMO_PIN       1: the simulator and the controller on one CPU, IBRL's
#                      updates on another (`rl run --update-cpu`, one intra-op
#                      thread; S2S_DEMO_ACTOR_CPU=N also pins its acting); the
#                      inline baseline stays unpinned. Default 0: the scheduler
#                      places everything and IBRL updates with S2S_DEMO_THREADS
#                      (pinned: ≈ 9 % more lockstep env steps/s on the 2-core VM,
#                      learner/RL_BENCHMARKS.md)
#   S2S_DEMO_LOCKSTEP_LAG  L of `--pace lockstep` (the action at env step t uses the
#                      updates requested up to t − L; default U = 2); about an
#                      episode (60) lets updates run during the resets
#   S2S_DEMO_DEMOS_FROM   generator (default) | sketch: record the demo along the
#                      scripted 3D sketch path instead (a benchmark of BC/IBRL
#                      from a demo that presses the button)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
# S2S_BIN_DIR: the binaries to run (default target/debug; the batch runs a frozen copy)
bin=${S2S_BIN_DIR:-$root/target/debug}
task=${S2S_DEMO_TASK:-button-press}
while [ $# -gt 0 ]; do
  case "$1" in
    --task) task=${2:?--task needs a value}; shift 2 ;;
    --task=*) task=${1#--task=}; shift ;;
    *) echo "demo: unknown argument $1 (use --task button-press|toast-press|pick-place)" >&2; exit 2 ;;
  esac
done
case "$task" in
  button-press | toast-press | pick-place) ;;
  *) echo "demo: unknown task '$task' (button-press, toast-press or pick-place)" >&2; exit 2 ;;
esac
out=${S2S_RUN_DIR:-runs/demo}
seed=${S2S_DEMO_SEED:-7}
samples=${S2S_DEMO_SAMPLES:-800}
epochs=${S2S_DEMO_EPOCHS:-8}
m=${S2S_DEMO_M:-3}
threads=${S2S_DEMO_THREADS:-2}
bc_steps=${S2S_DEMO_BC_STEPS:-2000}
bc_episodes=${S2S_DEMO_BC_EPISODES:-20}
rl_steps=${S2S_DEMO_RL_STEPS:-1200}
# episode step limit of BC/IBRL roll-outs: above the demos' length (button and
# toaster demos take 25-47 steps, pick-place ≈ 80)
if [ "$task" = pick-place ]; then max_steps=${S2S_DEMO_MAX_STEPS:-120}; else max_steps=${S2S_DEMO_MAX_STEPS:-60}; fi
rl_eval=${S2S_DEMO_RL_EVAL:-20}
rl_eval_every=${S2S_DEMO_RL_EVAL_EVERY:-400}
rl_eval_during=${S2S_DEMO_RL_EVAL_DURING:-10}
rl_ablation=${S2S_DEMO_RL_ABLATION:-0}
pace_ab=${S2S_DEMO_PACE_AB:-0}
lag_args=()
[ -n "${S2S_DEMO_LOCKSTEP_LAG:-}" ] && lag_args=(--lockstep-lag "$S2S_DEMO_LOCKSTEP_LAG")
anchor=${S2S_DEMO_ANCHOR:-ends}
hand=${S2S_DEMO_HAND:-1}
end_zoom=${S2S_DEMO_END_ZOOM:-4}
realtime=${S2S_DEMO_REALTIME:-0}
if [ "$realtime" = 1 ]; then sim_clock=(); pace=realtime; else sim_clock=(--lockstep); pace=lockstep; fi
shipped_model=$root/learner/models/sim-reach-v1
# The box the generator's task-shaped training paths live in (the model's
# normalisation; its floor 3 cm below the press height) and the home TCP they
# start near: S2S_DEMO_TRAIN and the shipped model use the same.
gen_box_min=-0.42,-0.26,0.0
gen_box_max=-0.18,0.10,0.28
gen_home=-0.30,-0.10,0.25
# Where the person's sketch ends, per task (TCP heights; the TCP is 1 cm above
# the finger tips):
press_z=${S2S_DEMO_PRESS_Z:-0.024}  # button: cap top 0.03 m, 8 mm travel; the finger tips sit ≈ 6 mm under the TCP, so the
               # button counts as pressed (6 mm, where the episode ends) at TCP ≈ 0.030 and bottoms out
               # at ≈ 0.028. Aiming 6 mm under the press height, an end dot placed in the pad's 4x
               # magnifier up to 4 mm too high (the worst of 48 sketches, learner/scripts/sketch-floor.sh
               # 48 4) still presses, with 2 mm left for the generator; the controller's lowest target is
               # 0.017 (sim.toml z_min 0.012 + its 5 mm inset)
lever_z=0.075  # toaster lever: top 0.108 m, 40 mm travel; success past 30 mm
grasp_z=0.135  # pick-place: bread top 0.161 m (in the toaster's slot; finger tips 1.5 cm above the toaster's top)
place_z=0.105  # pick-place: bread resting on the plate, top at 0.111 m
gripper_open=0.05

t_start=$(date +%s)
say() { printf '\033[1m[demo %4ss]\033[0m %s\n' "$(($(date +%s) - t_start))" "$*"; }
die() { say "FAILED: $*"; exit 1; }

# Two CPUs this process may use (its affinity), for S2S_DEMO_PIN.
read -r cpu_a cpu_b < <(python3 -c 'import os; a = sorted(os.sched_getaffinity(0)); print(a[0], a[1] if len(a) > 1 else "")')
pin=${S2S_DEMO_PIN:-0}
if [ "$pin" = 1 ]; then
  [ -n "$cpu_b" ] || die "S2S_DEMO_PIN=1 needs two CPUs; this process may use only CPU $cpu_a"
  command -v taskset >/dev/null || die "S2S_DEMO_PIN=1 needs taskset (util-linux)"
  on_env_cpu=(taskset -c "$cpu_a")
else
  on_env_cpu=()
fi

rm -rf "$out"
mkdir -p "$out"
out=$(cd "$out" && pwd)
ns="s2s-demo-$$-$(date +%s)"
sim_pid=""
ctl_pid=""

stop_child() { # pid name
  local pid=$1 name=$2
  [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null || return 0
  kill -TERM "$pid" 2>/dev/null || true
  for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
  if kill -0 "$pid" 2>/dev/null; then
    say "$name did not stop on SIGTERM; SIGKILL"
    kill -KILL "$pid" 2>/dev/null || true
  fi
  wait "$pid" 2>/dev/null || true
}
cleanup() {
  local rc=$?
  trap - EXIT INT TERM
  # The controller first: it commands hold before it exits.
  stop_child "$ctl_pid" s2s-controller
  stop_child "$sim_pid" s2s-hil-sim
  [ $rc -ne 0 ] && say "stopped (exit $rc); logs in $out"
  exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# One dashboard request: prints the reply line.
dash() {
  local reply greeting
  exec 3<>"/dev/tcp/127.0.0.1/$dash_port" || return 1
  read -r -t 10 greeting <&3 || { exec 3>&-; return 1; }
  printf '%s\n' "$1" >&3
  read -r -t 30 reply <&3 || { exec 3>&-; return 1; }
  exec 3>&-
  printf '%s\n' "$reply"
}
ctl() { "$bin/s2s-controller" ctl --namespace "$ns" --timeout 10 "$@"; }
# The controller's status text (empty when it does not answer); read whole,
# never through `grep -q`, which would close the pipe under ctl.
ctl_status() { ctl status 2>/dev/null || true; }

say "run folder: $out"

# ---- 1. simulator -------------------------------------------------------
say "task: $task"
say "1/9 simulator: s2s-hil-sim ${sim_clock[*]:-(real time)} --task $task --seed $seed${on_env_cpu:+ (on CPU $cpu_a, S2S_DEMO_PIN)}"
"${on_env_cpu[@]}" "$bin/s2s-hil-sim" "${sim_clock[@]}" --task "$task" --seed "$seed" \
  --rtde-port 0 --script-port 0 --dashboard-port 0 --gripper-port 0 \
  --out-dir "$out/sim" >"$out/sim.stdout" 2>"$out/sim.log" &
sim_pid=$!
for _ in $(seq 600); do
  grep -q '^s2s-hil-sim ready' "$out/sim.stdout" 2>/dev/null && break
  kill -0 "$sim_pid" 2>/dev/null || die "the simulator exited: $(tail -5 "$out/sim.log")"
  sleep 0.1
done
ready=$(grep '^s2s-hil-sim ready' "$out/sim.stdout") || die "no ready line from the simulator in 60 s"
port_of() { sed -E "s/.* $1=[^ ]*:([0-9]+).*/\1/" <<<"$ready"; }
rtde_port=$(port_of rtde); script_port=$(port_of script); dash_port=$(port_of dashboard)
say "    ports: rtde $rtde_port, script $script_port, dashboard $dash_port; calibration $out/sim/calibration.json"

# ---- 2. controller ------------------------------------------------------
# The controller's own sim config, with a unique namespace, and a scene
# reset that re-places the button at the sketched seed (every demo is for
# the scene the person drew on).
# Unattended training in a cluttered scene: the learner may also clear a
# pose-limit fault (a contact pushed the compliant arm out of the region);
# sim.toml itself keeps that for the operator, as on a real cell.
sed -e "s|^namespace = .*|namespace = \"$ns\"|" \
  -e "s|^scene_reset_command = .*|scene_reset_command = \"sim reset $seed\"|" \
  -e "s|^allow_learner_clear_pose_limit = .*|allow_learner_clear_pose_limit = true|" \
  controller/config/sim.toml >"$out/controller.toml"
if [ "$realtime" = 1 ]; then
  sed -i -E 's|^clock = "lockstep"|clock = "wall"|' "$out/controller.toml"
  grep -q '^clock = "wall"' "$out/controller.toml" || die "could not set clock = \"wall\" in the demo config"
fi
grep -q "^allow_learner_clear_pose_limit = true" "$out/controller.toml" || die "could not set allow_learner_clear_pose_limit in the demo config"
grep -q "sim reset $seed" "$out/controller.toml" || die "could not set scene_reset_command in the demo config"
say "2/9 controller: s2s-controller run --config $out/controller.toml (namespace $ns)"
"${on_env_cpu[@]}" "$bin/s2s-controller" run --config "$out/controller.toml" \
  --ports "$rtde_port" "$script_port" "$dash_port" >"$out/controller.stdout" 2>"$out/controller.log" &
ctl_pid=$!
healthy=""
for _ in $(seq 60); do
  kill -0 "$ctl_pid" 2>/dev/null || die "the controller exited: $(tail -5 "$out/controller.log")"
  if grep -Eq 'state: +Some\((Hold|Servo)\)' <<<"$(ctl_status)"; then healthy=1; break; fi
  sleep 1
done
[ -n "$healthy" ] || die "the controller is not healthy after 60 s: $(tail -5 "$out/controller.log")"
ctl reset >/dev/null || die "ctl reset failed"
for _ in $(seq 120); do
  grep -Eq 'state: +Some\(Hold\)' <<<"$(ctl_status)" && grep -Eq 'episode: +2 ' <<<"$(ctl_status)" && break
  sleep 0.5
done
grep -Eq 'state: +Some\(Hold\)' <<<"$(ctl_status)" || die "the arm did not reach home: $(ctl_status | head -3)"
say "    controller healthy, arm at home"

# ---- 3. "the person draws" ---------------------------------------------
scene=$(dash "sim reset $seed") || die "dashboard: sim reset"
status=$(dash "sim status") || die "dashboard: sim status"
obj=$(sed -E 's/.*object at \(([-0-9.]+), ([-0-9.]+)\).*/\1,\2/' <<<"$scene")
home=$(sed -E 's/.*tcp=\[([-0-9.]+),([-0-9.]+),([-0-9.]+)\].*/\1,\2,\3/' <<<"$status")
[[ $obj =~ ^[-0-9.]+,[-0-9.]+$ ]] || die "no object position in: $scene"
[[ $home =~ ^[-0-9.]+,[-0-9.]+,[-0-9.]+$ ]] || die "no TCP in: $status"
ox=${obj%,*}; oy=${obj#*,}
via=()
case "$task" in
  button-press) end="$ox,$oy,$press_z"; what="down onto the button ($obj)" ;;
  toast-press)
    # the lever sits 8.5 cm along +x from the toaster's centre
    end="$(awk -v x="$ox" 'BEGIN { printf "%.4f", x + 0.085 }'),$oy,$lever_z"
    what="down onto the toaster's lever (toaster at $obj), pushing it down" ;;
  pick-place)
    plate=$(sed -E 's/.*plate at \(([-0-9.]+), ([-0-9.]+)\).*/\1,\2/' <<<"$scene")
    [[ $plate =~ ^[-0-9.]+,[-0-9.]+$ ]] || die "no plate position in: $scene"
    # up 10 cm after the grasp: the bread's bottom (6.1 cm) clears the toaster's top (12 cm)
    via=(--via="$ox,$oy,$grasp_z" --approach 0.10)
    end="$plate,$place_z"
    what="down to the bread in the toaster ($obj), up, over and down onto the plate ($plate)" ;;
esac
hand_args=()
if [ "$hand" = 1 ]; then
  hand_args=(--hand-drawn-seed "$seed")
  drawn="drawn like a person (hand-drawn-like family, seed $seed)"
  if [ "$end_zoom" != 0 ]; then
    hand_args+=(--end-dot-zoom "$end_zoom")
    drawn="$drawn, the end dot placed in the pad's ${end_zoom}x magnifier"
  fi
else
  drawn="the exact projection (S2S_DEMO_HAND=0)"
fi
say "3/9 sketch: nobody draws in a demo; a scripted path from the home TCP ($home) $what, $drawn"
"$bin/s2s-learner" collect sketch --calibration "$out/sim/calibration.json" \
  --start="$home" "${via[@]}" --end="$end" "${hand_args[@]}" --out "$out/sketch.json" --path-out "$out/sketch-path.json" \
  --snapshots "$out/sim" --overlay-dir "$out" | sed 's/^/    /'

# ---- 4. generator: the shipped model (or a short training), generation --
if [ "${S2S_DEMO_TRAIN:-0}" = 1 ]; then
  say "4/9 generator: S2S_DEMO_TRAIN=1: a dataset of $samples task-shaped trajectories on the sim's calibration, $epochs epochs (S2S_DEMO_SAMPLES, S2S_DEMO_EPOCHS)"
  ds_args=(--out "$out/dataset" --calibration "$out/sim/calibration.json" --n "$samples" --seed "$seed"
    --family mixed --home="$gen_home" --box-min="$gen_box_min" --box-max="$gen_box_max")
  "$bin/s2s-learner" build-dataset "${ds_args[@]}" >"$out/dataset.log" 2>&1 || die "build-dataset: $(tail -3 "$out/dataset.log")"
  sed 's/^/    /' "$out/dataset.log"
  # Near the recipe of learner/BENCHMARKS.md, short: narrow conv widths,
  # batch 32, the decoder on 1/4 of each batch and 8 image-only augmentation
  # images per step (the bench uses 1/8 and 4).
  "$bin/s2s-learner" --threads "$threads" train --out "$out/train" --dataset "$out/dataset" \
    --epochs "$epochs" --batch 32 --widths 16,32,64,128 --recon-frac 0.25 --image-aug-frac 0.25 \
    --normalize-sketches --quiet | sed 's/^/    /'
  model=$out/train/model
else
  model=${S2S_DEMO_MODEL:-$shipped_model}
  [ -f "$model/model.json" ] || die "no generator model in $model (model.json missing)"
  say "4/9 generator: the trained model $model (S2S_DEMO_TRAIN=1 trains one instead)"
fi
"$bin/s2s-learner" --threads "$threads" generate --model "$model" --calibration "$out/sim/calibration.json" \
  --sketch "$out/sketch.json" --m "$m" --include-mean --seed "$seed" --anchor "$anchor" \
  --out "$out/generated.json" 2>"$out/generate.log" | sed 's/^/    /' \
  || die "generate: $(tail -3 "$out/generate.log")"

# ---- 5. demo collection -------------------------------------------------
demo_trajs=$out/generated.json
if [ "${S2S_DEMO_DEMOS_FROM:-generator}" = sketch ]; then
  # Benchmark variant: the demo follows the scripted sketch path itself (what
  # a perfect generator would output), so BC/IBRL start from a good demo.
  demo_trajs=$out/sketch-path.json
  say "5/9 demo collection: s2s-learner collect run (S2S_DEMO_DEMOS_FROM=sketch: the scripted 3D sketch path, 1 demo)"
else
  say "5/9 demo collection: s2s-learner collect run ($m generated trajectories, open loop, through the controller)"
fi
grip_args=(--gripper 0)
[ "$task" = pick-place ] && grip_args=(--gripper "$gripper_open" --gripper-rule pick-place)
"$bin/s2s-learner" collect run --namespace "$ns" --trajectories "$demo_trajs" \
  --out "$out/demos" "${grip_args[@]}" 2>"$out/collect.log" | sed 's/^/    /' \
  || die "collection failed: $(tail -3 "$out/collect.log")"

# ---- 6. summary + plot --------------------------------------------------
say "6/9 summary (errors against the scripted sketch path)"
"$bin/s2s-learner" collect report --dir "$out/demos" --reference "$out/sketch-path.json" \
  --sketch "$out/sketch.json" --calibration "$out/sim/calibration.json" --plot "$out/trajectories.png" --out "$out/report.json" | sed 's/^/    /'

# ---- 7. behaviour cloning ----------------------------------------------
if [ "$bc_steps" -eq 0 ]; then
  say "7/9 behaviour cloning and 8/9 IBRL skipped (S2S_DEMO_BC_STEPS=0)"
  rl_steps=0
else
  say "7/9 behaviour cloning: π_IL by MSE on the demos ($bc_steps steps), then π_IL alone for $bc_episodes episodes through the controller"
  "$bin/s2s-learner" --threads "$threads" bc train --demos "$out/demos" --out "$out/bc" --steps "$bc_steps" \
    2>"$out/bc.log" | sed 's/^/    /' || die "bc train: $(tail -3 "$out/bc.log")"
  if [ "$bc_episodes" -gt 0 ]; then
    "$bin/s2s-learner" --threads "$threads" bc eval --policy "$out/bc" --namespace "$ns" \
      --episodes "$bc_episodes" --max-steps "$max_steps" --out "$out/bc/eval.json" \
      2>>"$out/bc.log" | sed 's/^/    /' || die "bc eval: $(tail -3 "$out/bc.log")"
  fi
fi

# ---- 8. IBRL + discriminator ---------------------------------------------
if [ "$rl_steps" -gt 0 ]; then
  say "8/9 IBRL (TD3 + π_IL + discriminator reward λ 0.1): $rl_steps env steps online, pace $pace (S2S_DEMO_RL_STEPS)"
  [ "$pin" = 1 ] && say "    updates on CPU $cpu_b, the simulator and the controller on CPU $cpu_a (S2S_DEMO_PIN)"
  rl_run() { # out-dir log extra-args...
    local dir=$1 log=$2; shift 2
    local p=${rl_pace:-$pace}
    if [ "$p" = lockstep ]; then set -- "${lag_args[@]}" "$@"; fi
    local t=$threads
    # acting beside the simulator and the controller, updates on the other
    # CPU (inline has no update thread: it runs where the scheduler puts it)
    if [ "$pin" = 1 ] && [ "$p" != inline ]; then t=1; set -- ${S2S_DEMO_ACTOR_CPU:+--actor-cpu "$S2S_DEMO_ACTOR_CPU"} --update-cpu "$cpu_b" "$@"; fi
    # π_IL's evaluation above is the run's BC baseline: a candidate of
    # `--select best` (taken only when no evaluation during training reached it)
    if [ -f "$out/bc/eval.json" ]; then set -- --bc-eval "$out/bc/eval.json" "$@"; fi
    "$bin/s2s-learner" --threads "$t" rl run --namespace "$ns" --demos "$out/demos" --bc "$out/bc" \
      --out "$dir" --env-steps "$rl_steps" --max-steps "$max_steps" --ckpt-every 500 --eval-episodes "$rl_eval" \
      --eval-every "$rl_eval_every" --eval-during "$rl_eval_during" --pace "$p" "$@" \
      2>"$log" | sed 's/^/    /' && return 0
    # An IBRL run that stops (e.g. the arm cannot be homed: a fault the
    # learner may not clear, or a reset that times out) keeps what it
    # learned: its episodes and checkpoints are summarised below, and the
    # demo exits 3 at the end instead of hiding it.
    rl_failed="$(grep -E '^Error' "$log" | tail -1 || true)"
    rl_failed="${rl_failed:-rl run failed, see $log}"
    say "    IBRL stopped early: $rl_failed"
  }
  rl_failed=""
  rl_run "$out/rl" "$out/rl.log"
  plot_args=(--run "IBRL=$out/rl" --out "$out/learning-curve.svg")
  if [ "$rl_ablation" = 1 ]; then
    say "    ablation: IBRL without the discriminator (λ = 0), $rl_steps env steps"
    rl_run "$out/rl-no-disc" "$out/rl-no-disc.log" --disc-weight 0
    plot_args+=(--run "IBRL without discriminator=$out/rl-no-disc")
  fi
  if [ "$pace_ab" = 1 ] && [ "$pace" = lockstep ]; then
    say "    pace baseline: IBRL with --pace inline (updates on the act path), $rl_steps env steps"
    rl_pace=inline rl_run "$out/rl-inline" "$out/rl-inline.log"
    plot_args+=(--run "IBRL, updates inline=$out/rl-inline")
  fi
  [ -f "$out/bc/eval.json" ] && plot_args+=(--bc "BC alone=$out/bc/eval.json")
  "$bin/s2s-learner" rl plot "${plot_args[@]}" | sed 's/^/    /' || say "    no learning curve (the run logged no episode)"
elif [ "$bc_steps" -ne 0 ]; then
  say "8/9 IBRL skipped (S2S_DEMO_RL_STEPS=0)"
fi

# ---- the run's report: demos, BC and IBRL in one file ---------------------
sum_args=()
[ -f "$out/bc/eval.json" ] && sum_args+=(--bc-eval "$out/bc/eval.json")
[ -f "$out/rl/episodes.jsonl" ] && sum_args+=(--rl-dir "$out/rl")
"$bin/s2s-learner" collect report --dir "$out/demos" --reference "$out/sketch-path.json" \
  --sketch "$out/sketch.json" --calibration "$out/sim/calibration.json" \
  --out "$out/report.json" "${sum_args[@]}" | sed -n '/mean final/,$p' | sed 's/^/    /'

# ---- 9. shut down -------------------------------------------------------
say "9/9 shutting down controller and simulator"
stop_child "$ctl_pid" s2s-controller; ctl_pid=""
stop_child "$sim_pid" s2s-hil-sim; sim_pid=""
say "done in $(($(date +%s) - t_start)) s; run folder $out:"
(cd "$out" && find . -maxdepth 2 -type f ! -path './dataset/*' ! -path './train/ckpt-*' ! -path './rl*/ckpt-*' | sort | sed 's|^\./|    |')
if [ -n "${rl_failed:-}" ]; then say "IBRL stopped early ($rl_failed); exit 3"; exit 3; fi
