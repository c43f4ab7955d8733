"""Benchmark: S2SEnv.step overhead beyond the tick, beside the Rust learner's.

Needs a running simulator + controller (python/bench/run.sh starts them in
lockstep, where the tick waits for the learner, so every number is the
learner's). Two measurements per learner, each over --steps ticks:

- ``overhead``: in S2SEnv.step, the time spent outside the wait for the
  next observation — checking and sending the action, then copying the
  observation and its StepRecord out and building obs/info (Python only).
- ``action_wait``: StepRecord.action_wait_ns, the controller's own clock
  from publishing an observation to receiving its answer: wake-up, the
  learner's whole turn-around, send. Read for the Python env (from its info)
  and for the Rust learner ``s2s-test-learner --echo`` (this script only
  subscribes to ``<ns>/step`` while it runs).

    ./dev python python/bench/step_overhead.py --namespace NS --steps 2000 \
        --rust-learner target/debug/s2s-test-learner
"""

import argparse
import json
import subprocess
import time

import numpy as np

from s2s_bus import Bus, S2SEnv


def pct(xs, ps=(50, 99, 99.9)):
    a = np.asarray(xs, dtype=np.float64) / 1e3
    return {f"p{p}": round(float(np.percentile(a, p)), 1) for p in ps} | {
        "max": round(float(a.max()), 1),
        "n": int(a.size),
    }


def python_env(ns, steps):
    env = S2SEnv(namespace=ns, timeout_s=60)
    obs, info = env.reset()
    g = float(np.mean(env.gripper_range))
    over, wait, total, slow = [], [], [], []
    sign = 1.0
    for t in range(steps + 20):
        sign = -sign  # back and forth 1 mm: stays where it is
        a = np.array([0.001 * sign, 0.0, 0.0, g])
        before = env._obs
        t0 = time.perf_counter_ns()
        obs, r, term, trunc, info = env.step(a)
        t1 = time.perf_counter_ns()
        if t1 - t0 > 500_000_000:  # a step over 0.5 s: say what it answered
            after = env._obs
            slow.append({
                "step": t, "ms": round((t1 - t0) / 1e6, 1),
                "answered": {"seq": before.seq, "episode": before.episode_id, "episode_step": before.episode_step,
                             "state": before.state, "status_flags": before.status_flags},
                "next": {"seq": after.seq, "episode": after.episode_id, "episode_step": after.episode_step,
                         "state": after.state, "status_flags": after.status_flags},
                "step_record": info.get("step_record"),
            })
        if t >= 20:  # warm-up
            over.append(info["overhead_ns"])
            total.append(t1 - t0)
            if info.get("step_record") and info["step_record"]["action_wait_ns"]:
                wait.append(info["step_record"]["action_wait_ns"])
        if term or trunc:
            obs, info = env.reset()
    env.close()
    return {"overhead_us": pct(over), "action_wait_us": pct(wait), "step_total_us": pct(total), "slow_steps": slow}


def rust_learner(ns, steps, exe):
    bus = Bus(ns)
    p = subprocess.Popen([exe, "--namespace", ns, "--echo", "--reset-on-end"], stdout=subprocess.DEVNULL)
    wait = []
    try:
        bus.step_records()
        until = time.monotonic() + 300
        while len(wait) < steps + 20 and time.monotonic() < until:
            for r in bus.step_records():
                if r.action_wait_ns:
                    wait.append(r.action_wait_ns)
            time.sleep(0.002)
    finally:
        p.kill()
        p.wait()
        bus.close()
    return {"action_wait_us": pct(wait[20:])}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--namespace", default="s2s")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rust-learner", default=None)
    a = ap.parse_args()
    out = {"python_s2senv": python_env(a.namespace, a.steps)}
    if a.rust_learner:
        out["rust_s2s_test_learner"] = rust_learner(a.namespace, a.steps, a.rust_learner)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
