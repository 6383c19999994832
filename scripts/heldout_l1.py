"""Offline L1 of checkpoints' action chunks (eval mode, z = 0) on demonstrations they trained on and on held-out
ones: how much of the fit carries over to episodes recorded from other seeds (docs/results.md, session 7).

Usage: .venv/bin/python scripts/heldout_l1.py --train DATASET_ROOT --held DATASET_ROOT [--train-episodes 8]
           [--json OUT] CHECKPOINT [CHECKPOINT ...]

The training set's first ``--train-episodes`` episodes against every episode of the held-out set (for
`card_slide`, a collection with ``--seed-start 100000``). Prints one line per checkpoint; ``--json`` writes them.
This is a diagnostic only: checkpoints are chosen by rollouts, never by this loss.
"""

import argparse
import json
from pathlib import Path

import torch
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata

import lerobot_policy_sata  # noqa: F401  (registers the sata policy type)
from sata.eval.rollout import load_policy


def mean_l1(policy, pre, root: str, episodes: list[int] | None) -> tuple[float, int]:
    """The policy's masked L1 (its own training loss without the KL term) averaged over every frame."""
    fps = LeRobotDatasetMetadata("local/heldout", root=root).fps
    delta = {"action": [i / fps for i in policy.config.action_delta_indices]}
    ds = LeRobotDataset("local/heldout", root=root, delta_timestamps=delta, episodes=episodes)
    loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False, num_workers=0)
    total, n = 0.0, 0
    for batch in loader:
        b = pre(batch)
        with torch.inference_mode():
            _, info = policy.forward(b)
        k = b["action"].shape[0]
        total, n = total + info["l1_loss"] * k, n + k
    return total / n, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--train", required=True, help="the dataset the checkpoints trained on")
    ap.add_argument("--held", required=True, help="a dataset of the same task from seeds they never saw")
    ap.add_argument("--train-episodes", type=int, default=8)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for ckpt in args.checkpoints:
        policy, pre, _ = load_policy(ckpt)
        policy.eval()
        train_l1, n_train = mean_l1(policy, pre, args.train, list(range(args.train_episodes)))
        held_l1, n_held = mean_l1(policy, pre, args.held, None)
        row = {"checkpoint": ckpt, "method": policy.config.method, "train_l1": train_l1, "train_frames": n_train,
               "held_l1": held_l1, "held_frames": n_held, "ratio": held_l1 / train_l1}  # fmt: skip
        rows.append(row)
        print(f"{ckpt}: {row['method']} train L1 {train_l1:.4f} ({n_train} frames), held-out {held_l1:.4f} "
              f"({n_held} frames), ratio {row['ratio']:.3f}", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"train": args.train, "held": args.held, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
