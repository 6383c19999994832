"""Replays a dataset's recorded actions open loop from its recorded seeds, as they are and with the kind of error a
learner makes added: how precise a policy must be for the task (docs/results.md, session 2, points 1 and 2).

Usage: .venv/bin/python scripts/replay_sensitivity.py DATASET_ROOT [EPISODES]

Prints, per perturbation, the success rate and how the episodes ended, and writes nothing. Perturbations: none
(the replay must reproduce every recorded success, with a state error of 0); a constant offset per episode on
the arm's slides (m) or its rotations (rad) or the hand's joints (rad), drawn N(0, sigma) per joint; and fresh
noise every step. After the recorded actions run out, the last action is held until the episode ends.
"""

import ast
import collections
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata import envs
from sata.robot import ARM_JOINTS, ROBOT_JOINTS

root = Path(sys.argv[1])
n = int(sys.argv[2]) if len(sys.argv) > 2 else 20
meta = json.loads((root / "meta/sata.json").read_text())
episodes = meta["episodes"] if isinstance(meta["episodes"], list) else ast.literal_eval(meta["episodes"])
frames = pd.concat([pd.read_parquet(f, columns=["episode_index", "frame_index", "action", "observation.state"])
                    for f in sorted(root.glob("data/*/*.parquet"))])  # fmt: skip
env = envs.make(meta["task"], cameras=())
arm = np.array([j in ARM_JOINTS for j in ROBOT_JOINTS])
slide = arm & np.array([j in ("arm_x", "arm_y", "arm_z") for j in ROBOT_JOINTS])
PERTURBATIONS = [  # (label, sigma per joint (28,), fresh every step)
    ("none", np.zeros(28), False),
    ("arm slides, 1 mm", np.where(slide, 1e-3, 0.0), False),
    ("arm slides, 2 mm", np.where(slide, 2e-3, 0.0), False),
    ("arm rotations, 0.01 rad", np.where(arm & ~slide, 0.01, 0.0), False),
    ("arm rotations, 0.02 rad", np.where(arm & ~slide, 0.02, 0.0), False),
    ("hand joints, 0.02 rad", np.where(arm, 0.0, 0.02), False),
    ("every step: 2 mm, 0.02 rad", np.where(slide, 2e-3, np.where(arm, 0.02, 0.0)), True),
]
for label, sigma, fresh in PERTURBATIONS:
    rng = np.random.default_rng(0)
    ends, max_state_err = [], 0.0
    for ep in episodes[:n]:
        d = frames[frames.episode_index == ep["episode_index"]].sort_values("frame_index")
        actions, states = np.stack(d["action"].values), np.stack(d["observation.state"].values)
        offset = rng.normal(size=28) * sigma
        obs, _ = env.reset(seed=ep["seed"])
        t, done = 0, False
        while not done:
            if label == "none" and t < len(states):
                max_state_err = max(max_state_err, float(np.abs(obs["observation.state"] - states[t]).max()))
            a = actions[min(t, len(actions) - 1)] + (rng.normal(size=28) * sigma if fresh else offset)
            obs, _, terminated, truncated, info = env.step(a)
            done, t = terminated or truncated, t + 1
        ends.append(info["end_event"])
    sr = np.mean([e == "success" for e in ends])
    extra = f"  (largest state error against the recording: {max_state_err:.2g})" if label == "none" else ""
    print(f"{label:28s} SR {sr:.2f}  {dict(collections.Counter(ends))}{extra}", flush=True)
