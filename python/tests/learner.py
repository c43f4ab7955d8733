"""A Python learner for the cross-process tests (tests/tests/python_bus.rs).

    learner.py episodes --namespace NS --episodes 2 --out FILE [--check-env]
        (optionally gymnasium's check_env first, then) the bad-input checks,
        then N episodes of a scripted policy (down and sideways); one JSON
        line per observation into FILE.
    learner.py run --namespace NS --goal=x,y,z [--take-over] [--step M] [--pace S]
        ...
    learner.py fault --namespace NS
        steps in place until the controller faults, then checks that the
        episode is over and that reset() refuses to clear the fault.
        steps toward the goal forever, one line per step on stdout
        (``step <obs_seq> <x> <y> <z>``); with --take-over it joins the running
        episode instead of resetting.
"""

import argparse
import json
import sys
import time

import numpy as np

import s2s_bus
from s2s_bus import S2SEnv


def line(obs_raw, info, **extra) -> dict:
    d = {
        "seq": obs_raw.seq,
        "episode_id": obs_raw.episode_id,
        "episode_step": obs_raw.episode_step,
        "tcp_xyz": list(obs_raw.tcp_pose[:3]),
        "target_xyz": list(obs_raw.target_xyz),
        "last_action": list(obs_raw.last_action),
    }
    for k in ("limit_flags", "proposed", "executed"):
        if k in info:
            v = info[k]
            d[k] = v.tolist() if isinstance(v, np.ndarray) else v
    if "step_record" in info:
        d["answered_obs_seq"] = info["step_record"]["obs_seq"]
    d.update(extra)
    return d


def expect_raises(what, exc, fn):
    try:
        fn()
    except exc as e:
        print(f"bad input refused: {what}: {type(e).__name__}: {e}", flush=True)
        return
    raise AssertionError(f"{what}: no {exc.__name__} raised")


def bad_input_checks(env: S2SEnv):
    env.reset()
    g = env.gripper_range[1]
    expect_raises("int dtype", s2s_bus.ActionDtypeError, lambda: env.step(np.array([0, 0, 0, 0])))
    expect_raises("wrong shape", s2s_bus.InvalidActionError, lambda: env.step(np.zeros(3)))
    expect_raises("NaN", s2s_bus.InvalidActionError, lambda: env.step(np.array([0.0, np.nan, 0.0, g])))
    expect_raises("inf", s2s_bus.InvalidActionError, lambda: env.step(np.array([np.inf, 0.0, 0.0, g])))
    big = float(env.step_max_axis[2]) * 2
    expect_raises("out of range", s2s_bus.InvalidActionError, lambda: env.step(np.array([0.0, 0.0, big, g])))
    expect_raises(
        "stale observation id",
        s2s_bus.StaleObservationError,
        lambda: env.step(np.array([0.0, 0.0, 0.0, g]), obs_seq=env.last_raw_observation.seq - 1),
    )
    # Nothing was sent: the next good action still answers the same observation.
    seq = env.last_raw_observation.seq
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, g]))
    assert info["step_record"]["action_obs_seq"] == seq, info["step_record"]


def episodes(a):
    env = S2SEnv(namespace=a.namespace)
    if a.check_env:
        from gymnasium.utils.env_checker import check_env

        check_env(env, skip_render_check=True)
        print("check_env passed", flush=True)
    bad_input_checks(env)
    s = env.step_max_axis
    g = env.gripper_range[1] * 0.5
    with open(a.out, "w") as out:
        for ep in range(a.episodes):
            obs, info = env.reset()
            out.write(json.dumps(line(env.last_raw_observation, info, reset=True)) + "\n")
            done, n = False, 0
            while not done:
                # Scripted: down for a while, then full steps on every axis
                # (up and sideways): over step_max_norm, the controller clamps them.
                act = np.array([0.0, 0.0, -s[2] * 0.5, g]) if n < 6 else np.array([s[0], s[1], s[2], g])
                obs, r, term, trunc, info = env.step(act)
                assert obs in env.observation_space, obs
                out.write(json.dumps(line(env.last_raw_observation, info, terminated=term, truncated=trunc)) + "\n")
                done, n = term or trunc, n + 1
            print(f"episode {ep} done after {n} steps (terminated {term}, truncated {trunc})", flush=True)
    env.close()
    return 0


def run(a):
    goal = np.array([float(x) for x in a.goal.split(",")])
    env = S2SEnv(namespace=a.namespace)
    obs, info = env.reset(options={"take_over": True} if a.take_over else None)
    print("learner ready", flush=True)
    s = np.minimum(env.step_max_axis * 0.8, a.step) if a.step else env.step_max_axis * 0.8
    g = env.gripper_range[1] * 0.4
    while True:
        if a.pace:
            time.sleep(a.pace)  # a slow policy (lockstep waits for it)
        d = np.clip(goal - obs["tcp_pose"][:3], -s, s)
        obs, r, term, trunc, info = env.step(np.array([*d, g]))
        o = env.last_raw_observation
        print(f"step {o.seq} {o.tcp_pose[0]} {o.tcp_pose[1]} {o.tcp_pose[2]}", flush=True)
        if term or trunc:
            obs, info = env.reset()


def fault(a):
    """An episode that the controller faults (the test stops the simulated
    robot): the env ends it, then refuses to go on or to clear the fault
    (the test's config does not allow learners to)."""
    env = S2SEnv(namespace=a.namespace)
    obs, info = env.reset()
    print("learner ready", flush=True)
    g = env.gripper_range[1] * 0.4
    sign = 1.0
    while True:
        time.sleep(0.02)
        sign = -sign
        obs, r, term, trunc, info = env.step(np.array([0.002 * sign, 0.0, 0.0, g]))
        if term or trunc:
            break
    assert info["fault"] and trunc and not term, info
    print(f"fault ended the episode: {info['fault_flags']} (state {info['state']})", flush=True)
    expect_raises("step after the fault", s2s_bus.EpisodeOverError, lambda: env.step(np.array([0.0, 0.0, 0.0, g])))
    try:
        env.reset()
    except s2s_bus.ControllerFaultError as e:
        print(f"reset refused: {e}", flush=True)
        return 0
    raise AssertionError("reset() went on although the learner may not clear the fault")


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("episodes")
    e.add_argument("--namespace", required=True)
    e.add_argument("--episodes", type=int, default=2)
    e.add_argument("--out", required=True)
    e.add_argument("--check-env", action="store_true")
    r = sub.add_parser("run")
    r.add_argument("--namespace", required=True)
    r.add_argument("--goal", required=True)
    r.add_argument("--take-over", action="store_true")
    r.add_argument("--step", type=float, default=None, help="largest step per axis, m")
    r.add_argument("--pace", type=float, default=0.0, help="sleep before each step, s")
    f = sub.add_parser("fault")
    f.add_argument("--namespace", required=True)
    a = p.parse_args()
    return {"episodes": episodes, "run": run, "fault": fault}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
