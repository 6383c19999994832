"""The thumb pad's readings in a card_slide dataset (every 5th frame) against those in a policy's rollouts
(evaluation seeds 1e6..), in the frames with contact: depth max (uint8 level), shear magnitude max (levels
from 128), taxels in contact. Prints percentiles, and per rollout episode its end, progress and contact frames.
A diagnostic (docs/results.md, session 8), printed, not stored:

    .venv/bin/python scripts/thumb_contact.py CHECKPOINT DATASET_ROOT N_EPISODES
"""

import glob
import sys

import cv2
import numpy as np
import pyarrow.parquet as pq
import torch

import sata  # noqa
from sata.envs import make
from sata.eval.rollout import inference_settings, load_policy, to_policy_batch

KEY = "observation.images.tactile_thumb"


def stats(img):  # (r, c, 3) uint8 -> depth max, shear max, contact taxels
    d = img[..., 0].astype(float)
    sh = np.hypot(img[..., 1].astype(float) - 128, img[..., 2].astype(float) - 128)
    return d.max(), sh.max(), int((d > 2).sum())


demo = []
for f in sorted(glob.glob(f"{sys.argv[2]}/data/*/*.parquet")):
    col = pq.read_table(f, columns=[KEY])[KEY].to_pylist()
    for cell in col[::5]:
        img = cv2.imdecode(np.frombuffer(cell["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
        s = stats(img)
        if s[2] > 0:
            demo.append(s)
demo = np.array(demo)
q = [10, 50, 90, 99]
print(
    "demos in contact: n",
    len(demo),
    "depth",
    np.percentile(demo[:, 0], q).round(1),
    "shear",
    np.percentile(demo[:, 1], q).round(1),
    "taxels",
    np.percentile(demo[:, 2], q).round(1),
    flush=True,
)

ck, n = sys.argv[1], int(sys.argv[3])
torch.set_num_threads(1)
policy, pre, post = load_policy(ck, "cpu", inference_settings(1, 0.01))
env = make("card_slide")
allr = []
for seed in range(1_000_000, 1_000_000 + n):
    obs, _ = env.reset(seed=seed)
    policy.reset()
    done = False
    rs = []
    while not done:
        s = stats(obs[KEY])
        if s[2] > 0:
            rs.append(s)
        with torch.inference_mode():
            a = post(policy.select_action(pre(to_policy_batch(obs, env.task_description))))
        obs, _, te, tr, info = env.step(a.reshape(-1).numpy().astype(np.float32))
        done = te or tr
    rs = np.array(rs) if rs else np.zeros((0, 3))
    allr += list(rs)
    print(
        seed,
        info["end_event"],
        round(info["progress"], 2),
        "contact frames",
        len(rs),
        "depth p50/p90",
        np.percentile(rs[:, 0], [50, 90]).round(1) if len(rs) else "-",
        "shear p50/p90",
        np.percentile(rs[:, 1], [50, 90]).round(1) if len(rs) else "-",
        flush=True,
    )
allr = np.array(allr)
print(
    "rollouts in contact: n",
    len(allr),
    "depth",
    np.percentile(allr[:, 0], q).round(1),
    "shear",
    np.percentile(allr[:, 1], q).round(1),
    "taxels",
    np.percentile(allr[:, 2], q).round(1),
)
