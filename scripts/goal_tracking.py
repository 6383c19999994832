"""How much a card_slide policy's stop follows the target: the final fan angle regressed on the episode's target
fan angle over ``sata eval`` episodes (docs/results.md, session 12). A policy that reads the target marker and
stops on it has slope 1; one that drags to the same angle whatever the target has slope 0.

Each argument is a group of eval JSON files joined by commas, reported as one row. The target of an episode is
recomputed from its seed (``env.reset(seed)``, no cameras); the final angle is the target plus the episode's
``end_state["fan_error_deg"]``. Episodes whose card ended below 10 deg (drags that never got going) are left
out: a cut that does not depend on the target, so it does not bias the slope. The 95 % interval is the
ordinary least-squares one (1.96 standard errors).

Usage: .venv/bin/python scripts/goal_tracking.py EVAL.json[,EVAL2.json ...] [GROUP2 ...]
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

from sata.envs import make

MIN_FAN_DEG = 10.0

env = make("card_slide", cameras=())
targets: dict[int, float] = {}


def target_deg(seed: int) -> float:
    if seed not in targets:
        env.reset(seed=seed)
        targets[seed] = math.degrees(env.unwrapped.fan_target_rad)
    return targets[seed]


print(f"{'group':60s} {'n':>3s} {'slope':>6s} {'95% CI':>15s} {'r':>5s} {'resid std deg':>13s}")
for group in sys.argv[1:]:
    paths = group.split(",")
    t, a = [], []  # target and final fan angle (deg) per episode
    for path in paths:
        for e in json.loads(Path(path).read_text())["episode_records"]:
            if "end_state" not in e:
                sys.exit(f"{path}: episode {e.get('seed')} has no end_state (recorded before session 10)")
            tt = target_deg(int(e["seed"]))
            final = e["end_state"]["fan_error_deg"] + tt
            if final >= MIN_FAN_DEG:
                t.append(tt)
                a.append(final)
    t, a = np.array(t), np.array(a)
    label = f"{Path(paths[0]).parent.name}/{Path(paths[0]).stem}" + (f" +{len(paths) - 1}" if len(paths) > 1 else "")
    if len(t) < 3:
        print(f"{label[-60:]:60s} {len(t):3d} (too few episodes)")
        continue
    slope, intercept = np.polyfit(t, a, 1)
    res = a - (slope * t + intercept)
    se = math.sqrt(float(np.sum(res**2)) / (len(t) - 2) / float(np.sum((t - t.mean()) ** 2)))
    r = float(np.corrcoef(t, a)[0, 1])
    ci = f"[{slope - 1.96 * se:.2f}, {slope + 1.96 * se:.2f}]"
    print(f"{label[-60:]:60s} {len(t):3d} {slope:6.2f} {ci:>15s} {r:5.2f} {np.std(res):13.1f}")
