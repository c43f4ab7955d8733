"""Real-time frame age at pairing (issue 24): S2SEnv(cameras=["wrist"])
against the simulator in real time (``--time-scale 1 --cameras wrist
--camera-rate R``) and the controller on the wall clock, a policy that
circles for MINUTES. Prints frame age at pairing (observation robot time −
frame capture robot time) p50/p99/max, unpaired observations, and writes a
JSON summary. Run by ``python/bench/frame_age.sh``."""

import argparse
import json
import math
import time

import numpy as np

from s2s_bus.env import S2SEnv


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--namespace", required=True)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    env = S2SEnv(a.namespace, cameras=["wrist"], frame_wait_s=0.2, max_frame_age_s=0.2, reset_timeout_s=120)
    ages, unpaired, steps, episodes = [], 0, 0, 0
    t_end = time.monotonic() + a.minutes * 60
    while time.monotonic() < t_end:
        obs, info = env.reset()
        episodes += 1
        ages.append(info["frame_age_s"]["wrist"])
        for k in range(40):
            ang = k * 0.3
            obs, r, term, trunc, info = env.step(np.array([0.004 * math.cos(ang), 0.004 * math.sin(ang), 0.0, 0.02]))
            steps += 1
            age = info["frame_age_s"]["wrist"]
            if age is None:
                unpaired += 1
            else:
                ages.append(age)
            if term or trunc or time.monotonic() > t_end:
                break
    env.close()
    v = np.array([x for x in ages if x is not None]) * 1e3
    res = {
        "minutes": a.minutes,
        "steps": steps,
        "episodes": episodes,
        "paired": int(v.size),
        "unpaired": unpaired,
        "age_ms_p50": float(np.percentile(v, 50)),
        "age_ms_p99": float(np.percentile(v, 99)),
        "age_ms_max": float(v.max()),
    }
    json.dump(res, open(a.out, "w"), indent=1)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
