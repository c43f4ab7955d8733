"""A random policy through the controller (uniform over the action space).

Start the simulator and the controller as in scripted_policy.py, then:

    ./dev python python/examples/random_policy.py [--namespace s2s] [--steps 60] [--seed 0]

Random steps run into the workspace box, the floor and the step-norm limit;
the controller filters every one of them, and ``info["limit_flags"]`` says
which limit fired and ``info["executed"]`` what it actually did.
"""

import argparse
from collections import Counter

from s2s_bus import S2SEnv


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--namespace", default="s2s")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()

    env = S2SEnv(namespace=a.namespace)
    env.action_space.seed(a.seed)
    obs, info = env.reset(seed=a.seed)
    fired = Counter()
    for t in range(a.steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        fired.update(info.get("limit_flags", []))
        if terminated or truncated:
            print(f"episode {info['episode_id']} over at step {info['episode_step']}"
                  f" ({'success' if terminated else 'fault' if info['fault'] else 'step limit'}); resetting")
            obs, info = env.reset()
    print(f"{a.steps} random steps; limits that fired: {dict(fired)}")
    env.close()


if __name__ == "__main__":
    main()
