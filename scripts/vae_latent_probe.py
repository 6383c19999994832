"""Does a checkpoint's cVAE latent carry information at training time? The training loss (L1 part) on 512 training
samples with the encoder's latent (sampled, as in training) against z = 0 (as at inference), dropout off. Equal
losses: the decoder ignores z, so the VAE hides nothing from inference (docs/results.md, session 22).

Usage: .venv/bin/python scripts/vae_latent_probe.py CHECKPOINT DATASET_ROOT
"""

import sys

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset

import lerobot_policy_sata  # noqa
from sata.eval.rollout import load_policy

torch.manual_seed(0)
pol, pre, post = load_policy(sys.argv[1])
cs = pol.config.chunk_size
ds = LeRobotDataset("local/x", root=sys.argv[2], delta_timestamps={"action": [i / 30 for i in range(cs)]})
idx = np.random.default_rng(0).choice(len(ds), 512, replace=False)
res = {"posterior": [], "zero": []}
for i0 in range(0, 512, 64):
    items = [ds[int(i)] for i in idx[i0:i0 + 64]]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if torch.is_tensor(items[0][k])}
    batch["task"] = [it["task"] for it in items]
    b = pre(batch)
    pol.eval()
    with torch.no_grad():
        for mode in res:
            pol.model.training = mode == "posterior"  # only the model's own flag: dropout stays off
            _, info = pol.forward(b)
            res[mode].append(info["l1_loss"])
    pol.model.training = False
print(sys.argv[1].split("/runs/")[-1], {k: round(float(np.mean(v)), 4) for k, v in res.items()})
