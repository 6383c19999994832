"""How well a checkpoint reproduces its demonstrations' action chunks, by frame of the episode (docs/results.md,
session 3): the open-loop error of the predicted chunk against the recorded one, on the training data itself.

Usage: .venv/bin/python scripts/chunk_fit.py CHECKPOINT DATASET_ROOT [EPISODES] [FRAMES]

FRAMES: comma-separated frame indices within each episode (default 0,5,10,15,30,60,120). For each, the mean
absolute error over EPISODES episodes (default 40) between the chunk the policy predicts from that frame's
observation (z = 0, as at evaluation) and the actions recorded from that frame on, per arm joint (mm for the
three slides, mrad for the rotations), averaged over the chunk's steps. A policy that has fitted its data has
errors of the recorded noise's size at every frame; one that regresses part of the task to the mean shows
large errors on those frames only. Writes nothing.
"""

import sys

import numpy as np
import torch

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata.eval.rollout import load_policy
from sata.robot import ARM_JOINTS


def main() -> None:
    from lerobot.datasets import LeRobotDataset

    ckpt, root = sys.argv[1], sys.argv[2]
    n_episodes = int(sys.argv[3]) if len(sys.argv) > 3 else 40
    frames = [int(f) for f in (sys.argv[4] if len(sys.argv) > 4 else "0,5,10,15,30,60,120").split(",")]
    torch.set_num_threads(1)
    policy, pre, post = load_policy(ckpt, "cpu")
    chunk = policy.config.chunk_size
    ds = LeRobotDataset("local/chunk_fit", root=root)
    ends = np.cumsum([0, *[ds.meta.episodes[e]["length"] for e in range(ds.meta.total_episodes)]])
    A = len(ARM_JOINTS)
    print(f"{ckpt}: mean |predicted - recorded| over {n_episodes} episodes, per arm joint ({', '.join(ARM_JOINTS)}),"
          f" mm / mrad, averaged over the chunk's {chunk} steps")  # fmt: skip
    for f in frames:
        errs = []
        for e in range(min(n_episodes, ds.meta.total_episodes)):
            start, end = int(ends[e]), int(ends[e + 1])
            if start + f >= end:
                continue
            item = ds[start + f]
            obs = {k: v[None] for k, v in item.items() if k.startswith("observation") and torch.is_tensor(v)}
            with torch.no_grad():
                predicted = post(policy.predict_action_chunk(pre({**obs, "task": [item.get("task", "")]}))[0])
            n = min(chunk, end - start - f)
            recorded = torch.stack([ds.hf_dataset[start + f + k]["action"] for k in range(n)])  # (n, joints)
            errs.append((predicted[:n, :A] - recorded[:, :A]).abs().mean(0).numpy())
        if errs:
            row = "  ".join(f"{x:7.2f}" for x in np.mean(errs, 0) * 1000)
            print(f"  frame {f:4d}: {row}   ({len(errs)} episodes)")


if __name__ == "__main__":
    main()
