"""How precisely must an expert know the in-hand poses to mate ``usb_mate``? The privileged expert with a fixed
per-episode error added to both believed in-hand poses (as an estimator's bias would be), swept per axis.

Each object's error is drawn per episode, N(0, sigma) on one axis of the object's own frame (the plug's x is its
long axis, y its width, z its thickness; the port's x points into the slot, y is the slot's short side, z its long
side), or about its z (yaw, in the pinch plane). Writes JSON: per setting, the success rate, its Wilson interval
and the failures.

    python scripts/mate_belief_tolerance.py OUT.json [EPISODES] [SEED_START]
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter

import numpy as np
from scipy.spatial.transform import Rotation

import sata.envs
from sata.eval.stats import wilson_interval

# (name, axis, sigma): axis 0-2 a translation (m) along the object's x, y, z; 5 a rotation (rad) about its z.
SETTINGS = [
    ("exact", 0, 0.0),
    ("y 0.25 mm", 1, 0.00025), ("y 0.5 mm", 1, 0.0005), ("y 1 mm", 1, 0.001), ("y 2 mm", 1, 0.002),
    ("z 0.5 mm", 2, 0.0005), ("z 1 mm", 2, 0.001),
    ("yaw 0.5 deg", 5, np.radians(0.5)), ("yaw 1 deg", 5, np.radians(1.0)), ("yaw 2 deg", 5, np.radians(2.0)),
    ("yaw 4 deg", 5, np.radians(4.0)), ("yaw 8 deg", 5, np.radians(8.0)),
    ("x 1 mm", 0, 0.001), ("x 3 mm", 0, 0.003),
]  # fmt: skip


def error_transform(axis: int, value: float) -> np.ndarray:
    T = np.eye(4)
    if axis < 3:
        T[axis, 3] = value
    else:
        T[:3, :3] = Rotation.from_rotvec(np.eye(3)[axis - 3] * value).as_matrix()
    return T


def main(out: str, episodes: int = 20, seed_start: int = 3_000_000) -> None:
    env = sata.envs.make("usb_mate", cameras=())
    try:
        with open(out) as f:
            results = json.load(f)["rows"]
    except FileNotFoundError:
        results = []
    for name, axis, sigma in SETTINGS:
        if any(r["setting"] == name and r["episodes"] == episodes for r in results):
            continue
        t0, outcomes = time.time(), []
        for k in range(episodes):
            seed = seed_start + k
            obs, _ = env.reset(seed=seed)
            expert = env.make_expert()
            rng = np.random.default_rng([seed, axis, int(sigma * 1e6)])
            for servo in (expert.port, expert.plug):
                E = error_transform(axis, rng.normal(0.0, sigma))
                servo.tool_in_palm = lambda s=servo, E=E: s.env.object_in_palm(s.body, s.side) @ E
            expert.reset()
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(expert.act(obs))
                done = term or trunc
            outcomes.append("success" if info["is_success"] else str(info["end_event"] or "timeout"))
        n_ok = outcomes.count("success")
        lo, hi = wilson_interval(n_ok, episodes)
        row = dict(setting=name, axis=axis, sigma=sigma, episodes=episodes, successes=n_ok, sr=n_ok / episodes,
                   sr_interval=[lo, hi], failures=dict(Counter(o for o in outcomes if o != "success")),
                   seconds=round(time.time() - t0, 1))  # fmt: skip
        results.append(row)
        print(f"{name:12s} SR {n_ok}/{episodes} [{lo:.2f}, {hi:.2f}] {row['failures']} ({row['seconds']} s)")
        with open(out, "w") as f:
            json.dump(dict(task="usb_mate", seed_start=seed_start, rows=results), f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:]))
