"""A scripted policy through the controller: straight to a goal point.

Start the simulator and the controller first (two terminals, from the repo root):

    target/debug/s2s-hil-sim --lockstep
    target/debug/s2s-controller run --config controller/config/sim.toml

then:

    ./dev python python/examples/scripted_policy.py [--namespace s2s] [--goal x,y,z] [--episodes 2]

It moves the TCP straight toward ``--goal`` (by default straight down to
z = 0.02 m), at most 0.8 × the controller's step limit per axis and tick,
gripper half open, and prints what the controller did each tick; an
episode ends on success, the controller's step limit, a fault, or
``--max-steps``.
"""

import argparse

import numpy as np

from s2s_bus import S2SEnv


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--namespace", default="s2s")
    p.add_argument("--goal", default=None, help="x,y,z in the base frame, m")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--max-steps", type=int, default=120)
    a = p.parse_args()

    env = S2SEnv(namespace=a.namespace)
    st = env.status
    print(f"controller: {st.rate_hz} Hz, step_max_axis {list(st.step_max_axis)}, "
          f"box {list(st.box_min)}..{list(st.box_max)}, z_min {st.z_min}")
    for ep in range(a.episodes):
        obs, info = env.reset()
        goal = (np.array([float(x) for x in a.goal.split(",")]) if a.goal
                else np.array([*obs["tcp_pose"][:2], max(st.z_min, 0.02)]))
        print(f"episode {info['episode_id']}: from {obs['tcp_pose'][:3].round(4)} to {goal.round(4)}")
        total, g = 0.0, np.mean(env.gripper_range)
        for t in range(a.max_steps):
            d = np.clip(goal - obs["tcp_pose"][:3], -0.8 * env.step_max_axis, 0.8 * env.step_max_axis)
            obs, reward, terminated, truncated, info = env.step(np.array([*d, g]))
            total += reward
            print(f"  step {info['episode_step']:3d} tcp {obs['tcp_pose'][:3].round(4)} "
                  f"proposed {info['proposed'][:3].round(4)} executed {info['executed'][:3].round(4)} "
                  f"limits {info['limit_flags']}")
            if terminated or truncated:
                why = "success" if terminated else ("fault " + str(info.get("fault_flags")) if info["fault"] else "step limit")
                print(f"  episode over after {t + 1} steps: {why}, return {total}")
                break
    env.close()


if __name__ == "__main__":
    main()
