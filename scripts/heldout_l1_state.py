"""Training-set against held-out L1 of checkpoints that read no images (rung 0, ``privileged_state``): their own
training loss without the KL term (eval mode, z = 0), read from the state, environment-state and action columns
only, so no image is decoded (``scripts/heldout_l1.py`` does the same for any policy, decoding every image).
A held-out L1 well above the training one says the fit does not carry to new initial states (docs/results.md,
session 22). A diagnostic only: checkpoints are chosen by rollouts, never by this loss.

Usage: .venv/bin/python scripts/heldout_l1_state.py TRAIN_ROOT HELD_ROOT [--train-episodes 20] [--json OUT]
           CHECKPOINT [CHECKPOINT ...]
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset

import lerobot_policy_sata  # noqa: F401  (registers the sata policy type)
from sata.eval.rollout import load_policy

COLUMNS = ("observation.state", "observation.environment_state", "action", "episode_index")


def frames(root: str, n_episodes: int | None) -> dict[str, np.ndarray]:
    ds = LeRobotDataset("local/heldout", root=root)
    cols = ds.hf_dataset.select_columns(list(COLUMNS)).with_format("numpy")
    out = {k: np.stack(cols[k]) if k != "episode_index" else np.asarray(cols[k]) for k in COLUMNS}
    keep = np.ones(len(out["episode_index"]), bool) if n_episodes is None else out["episode_index"] < n_episodes
    return {k: v[keep] for k, v in out.items()}


def mean_l1(policy, pre, f: dict[str, np.ndarray]) -> float:
    cs = policy.config.chunk_size
    ep, actions = f["episode_index"], f["action"]
    last_of = {e: int(np.max(np.nonzero(ep == e)[0])) for e in np.unique(ep)}
    total, n = 0.0, 0
    for i0 in range(0, len(ep), 64):
        rows = np.arange(i0, min(i0 + 64, len(ep)))
        steps = rows[:, None] + np.arange(cs)[None, :]  # (B, chunk) frame indices
        last = np.array([last_of[e] for e in ep[rows]])[:, None]  # (B, 1) each episode's last frame
        batch = {"observation.state": torch.tensor(f["observation.state"][rows]),
                 "observation.environment_state": torch.tensor(f["observation.environment_state"][rows]),
                 "action": torch.tensor(actions[np.minimum(steps, last)]),  # (B, chunk, A), the last one repeated
                 "action_is_pad": torch.tensor(steps > last), "task": [""] * len(rows)}  # fmt: skip
        with torch.inference_mode():
            _, info = policy.forward(pre(batch))
        total, n = total + info["l1_loss"] * len(rows), n + len(rows)
    return total / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("train")
    ap.add_argument("held")
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--train-episodes", type=int, default=20)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(1)
    train, held = frames(args.train, args.train_episodes), frames(args.held, None)
    rows = []
    for ckpt in args.checkpoints:
        policy, pre, _ = load_policy(ckpt)
        policy.eval()
        a, b = mean_l1(policy, pre, train), mean_l1(policy, pre, held)
        rows.append({"checkpoint": ckpt, "train_l1": a, "held_l1": b, "ratio": b / a,
                     "train_frames": len(train["action"]), "held_frames": len(held["action"])})  # fmt: skip
        print(f"{ckpt}: train L1 {a:.4f}, held-out {b:.4f}, ratio {b / a:.2f}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"train": args.train, "held": args.held, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
