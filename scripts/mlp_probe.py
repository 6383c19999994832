"""Is a task learnable from its privileged state by the simplest learner? A plain MLP behaviour-cloned on
(joint state, ``observation.environment_state``) -> the next H actions, then rolled out in the task's env.

Why (docs/results.md, session 24): rung 0 (the ACT policy given the privileged state) stayed at 0-10 % on the
varied-posture ``usb_mate`` whatever the data; this probe separates "the data cannot teach it" from "our
training recipe cannot learn it". The MLP (three hidden layers of ``--width``, GELU) predicts each arm joint
(names containing ``arm``; ``--offsets moving``: every joint that moves in the dataset) as an offset from the
current joint state and every other joint absolute, all normalised per chunk step and joint; L1 loss, AdamW
(weight decay 1e-4), a cosine learning rate to 0 (or a constant one with ``--const-lr``). At rollout the chunks
are averaged by ACT's temporal ensembling (``--ens`` coefficient; a negative value executes each chunk's first
action). Cameras are not rendered (the MLP reads no image). Validation seeds by default, evaluation seeds with
``--test``.

Usage:
  OMP_NUM_THREADS=1 .venv/bin/python scripts/mlp_probe.py DATASET_ROOT [--lr 1e-3 --batch 64 --steps 12000]
      [--width 512] [--H 10] [--episodes 20] [--test] [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn

from sata import envs
from sata.data.collect import rollout
from sata.data.seeds import evaluation_seeds, validation_seeds


def load(root: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    """The dataset's numeric columns: state (N, J), environment state (N, E), action (N, J), episode (N,)."""
    cols = ["observation.state", "observation.environment_state", "action", "episode_index"]
    files = sorted(glob.glob(f"{root}/data/*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/*/*.parquet (expected a LeRobot dataset recorded by sata collect)")
    df = pd.concat([pd.read_parquet(f, columns=cols) for f in files])
    meta = json.loads(Path(root, "meta/sata.json").read_text())

    def stack(c: str) -> np.ndarray:
        return np.stack(df[c].to_numpy()).astype(np.float32)

    return (stack("observation.state"), stack("observation.environment_state"), stack("action"),
            df["episode_index"].to_numpy(), meta)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--const-lr", action="store_true", help="a constant lr (default: cosine to 0)")
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--H", type=int, default=10, help="actions predicted per query")
    ap.add_argument(
        "--offsets",
        choices=("arm", "moving"),
        default="arm",
        help="joints predicted as offsets: the arms' (default), or every joint whose action std exceeds "
        "0.01 (the ACT policy's rule at the cpu size: it includes the pinch fingers of varied grasps)",
    )
    ap.add_argument("--ens", type=float, default=0.01, help="temporal ensembling coefficient; < 0: first action")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--test", action="store_true", help="evaluation seeds (default: validation seeds)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.manual_seed(args.seed)

    S, E, A, ep, meta = load(args.data)
    names = meta["features"]["action"]["names"]
    arm = np.array(["arm" in n for n in names])  # (J,) joints predicted as offsets
    if args.offsets == "moving":
        arm = A.std(0) > 1e-2
    N, J = A.shape
    H = args.H
    last = np.zeros(N, dtype=np.int64)  # each frame's episode's last frame (chunks are padded with it)
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        last[rows] = rows.max()
    idx = np.minimum(np.arange(N)[:, None] + np.arange(H)[None], last[:, None])  # (N, H)
    Y = np.where(arm[None, None], A[idx] - S[:, None, :], A[idx])  # (N, H, J) offsets (arm), absolute (rest)
    X = np.concatenate([S, E], 1)  # (N, J + E)
    xm, xs = X.mean(0), np.maximum(X.std(0), 1e-3)
    ym, ys = Y.mean(0), np.maximum(Y.std(0), 1e-4)  # (H, J) each
    Xn = torch.tensor((X - xm) / xs)
    Yn = torch.tensor((Y - ym) / ys).reshape(N, H * J)
    W = args.width
    net = nn.Sequential(nn.Linear(X.shape[1], W), nn.GELU(), nn.Linear(W, W), nn.GELU(), nn.Linear(W, W), nn.GELU(),
                        nn.Linear(W, H * J))  # fmt: skip
    opt = torch.optim.AdamW(net.parameters(), args.lr, weight_decay=1e-4)
    schedule = (lambda i: 1.0) if args.const_lr else (lambda i: 0.5 * (1 + np.cos(np.pi * i / args.steps)))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, schedule)
    t0, losses = time.time(), []
    for step in range(args.steps):
        b = torch.randint(0, N, (args.batch,))
        loss = (net(Xn[b]) - Yn[b]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        if step % 2000 == 0 or step == args.steps - 1:
            print(f"step {step} l1 {np.mean(losses[-200:]):.4f} ({time.time() - t0:.0f} s)", flush=True)
    train_s = round(time.time() - t0, 1)
    net.eval()

    cls = envs.task_class(meta["task"])
    config = dataclasses.replace(cls.config_class.from_json_dict(meta["env"]["task_config"]), cameras=())
    env = cls(config=config)
    ym_t, ys_t = torch.tensor(ym), torch.tensor(ys)

    class Actor:
        def reset(self) -> None:
            self.t, self.preds = 0, []  # (query step, (H, J) absolute actions)

        def act(self, obs: dict) -> np.ndarray:
            s = obs["observation.state"].astype(np.float32)
            x = torch.tensor((np.concatenate([s, obs["observation.environment_state"]]) - xm) / xs)[None].float()
            with torch.no_grad():
                y = (net(x).reshape(H, J) * ys_t + ym_t).numpy()  # (H, J)
            y = np.where(arm[None], y + s[None], y)
            self.preds = [p for p in [*self.preds, (self.t, y)] if self.t - p[0] < H]
            if args.ens < 0:
                a = y[0]
            else:  # ACT's temporal ensembling: the oldest prediction weighs most, exp(-m i)
                w = np.exp(-args.ens * np.arange(len(self.preds)))
                a = sum(wi * p[1][self.t - p[0]] for wi, p in zip(w, self.preds, strict=True)) / w.sum()
            self.t += 1
            return a.astype(np.float32)

    seeds = evaluation_seeds(args.episodes) if args.test else validation_seeds(args.episodes)
    ends = [rollout(env, Actor(), s)[0].get("end_event") for s in seeds]
    result = {
        "task": meta["task"], "dataset": args.data, "frames": N, "successes": ends.count("success"),
        "episodes": len(ends), "end_events": {e: ends.count(e) for e in sorted(set(map(str, ends)))},
        "seeds": "evaluation" if args.test else "validation", "final_train_l1": float(np.mean(losses[-200:])),
        "train_s": train_s, "args": {k: str(v) for k, v in vars(args).items()},
    }  # fmt: skip
    print(json.dumps(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
