"""Is the closed loop fed what training saw? Replays demonstration EPISODE's recorded actions from its seed and
prints, every 3 steps, the largest difference between the environment's observation and the recorded one (state
and environment state), the difference between the policy's first action from each, and that action's distance
from the recorded action (the right palm's x, y, z, mm). For checkpoints that read no images (rung 0;
docs/results.md, session 22).

Usage: .venv/bin/python scripts/replay_obs_check.py CHECKPOINT DATASET_ROOT EPISODE
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset

import lerobot_policy_sata  # noqa: F401  (registers the sata policy type)
from sata import envs
from sata.eval.rollout import load_policy, to_policy_batch

KEYS = ("observation.state", "observation.environment_state")


def main() -> None:
    ckpt, root, ep = sys.argv[1], sys.argv[2], int(sys.argv[3])
    pol, pre, post = load_policy(ckpt)
    meta = json.loads(Path(root, "meta/sata.json").read_text())
    cls = envs.task_class(meta["task"])
    env = cls(config=cls.config_class.from_json_dict(meta["env"]["task_config"]))
    u = env.unwrapped
    obs, _ = env.reset(seed=meta["episodes"][ep]["seed"])
    ds = LeRobotDataset("local/replay", root=root)
    lo = int(ds.meta.episodes[ep]["dataset_from_index"])
    q0 = u.joint_names.index("right_arm_x")

    def first_action(values: dict) -> np.ndarray:
        batch = {k: torch.as_tensor(np.asarray(values[k]), dtype=torch.float32).reshape(1, -1) for k in KEYS}
        batch["task"] = [u.task_description]
        with torch.no_grad():
            return post(pol.predict_action_chunk(pre(batch)))[0, 0].numpy()  # (1, chunk, A) -> (A,)

    for t in range(40):
        row = ds.hf_dataset[lo + t]
        diff = {k: float(np.abs(obs[k] - np.asarray(row[k])).max()) for k in KEYS}
        a_env = first_action({k: to_policy_batch(obs, u.task_description)[k] for k in KEYS})
        a_ds, recorded = first_action(row), np.asarray(row["action"])
        if t % 3 == 0:
            print(f"t{t:2d} |state diff| {diff[KEYS[0]]:.2e} |env-state diff| {diff[KEYS[1]]:.2e} "
                  f"action from env vs from row (mm) {np.round(1000 * np.abs(a_env - a_ds)[q0 : q0 + 3], 2)} "
                  f"row's vs recorded (mm) {np.round(1000 * np.abs(a_ds - recorded)[q0 : q0 + 3], 2)}")  # fmt: skip
        obs, *_ = env.step(recorded.astype(np.float32))


if __name__ == "__main__":
    main()
