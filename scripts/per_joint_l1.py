"""Per-joint L1 of a checkpoint's action chunk on 256 training samples (eval mode, z = 0), normalised and in
physical units: where the reported mean L1 comes from (docs/results.md, the ladder's reading 3).

Usage: .venv/bin/python scripts/per_joint_l1.py CHECKPOINT DATASET_ROOT
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset

import lerobot_policy_sata  # noqa
from sata.eval.rollout import load_policy

ckpt, root = sys.argv[1], sys.argv[2]
pol, pre, post = load_policy(ckpt)
cs = pol.config.chunk_size
ds = LeRobotDataset("local/x", root=root, delta_timestamps={"action": [i / 30 for i in range(cs)]})
g = np.random.default_rng(0)
idx = g.choice(len(ds), 256, replace=False)
errs = []
for i0 in range(0, 256, 64):
    items = [ds[int(i)] for i in idx[i0 : i0 + 64]]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if torch.is_tensor(items[0][k])}
    batch["task"] = [it["task"] for it in items]
    b = pre(batch)
    with torch.no_grad():
        pred = pol.predict_action_chunk({k: v for k, v in b.items() if k.startswith("observation")})
    tgt = b["action"]
    pad = b["action_is_pad"]
    e = (pred - tgt).abs()[~pad]  # (n, A) normalised
    errs.append(e)
e = torch.cat(errs)
std = np.array(json.loads(Path(root, "meta/stats.json").read_text())["action"]["std"])
std_f = np.maximum(std, 1e-3)
mn = e.mean(0).numpy()
print(f"mean normalised L1 over all 28 joints {mn.mean():.3f}; arm joints (normalised) {np.round(mn[:6], 3)}")
print("arm joints physical mean |error|", np.round(mn[:6] * std_f[:6], 4), "(m or rad)")
print("fingers max normalised", mn[6:].max().round(4))
