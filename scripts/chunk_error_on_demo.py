"""A checkpoint's action chunk on one demonstration's own frames, against the recorded chunk: every 6 frames, the
right palm's position (mm) and rotation (rad) error at chunk steps 0, 9 and 19 (eval mode, z = 0). How well the
policy fits its training data, in the units of the task (docs/results.md, session 22). ``usb_mate`` datasets.

Usage: .venv/bin/python scripts/chunk_error_on_demo.py CHECKPOINT DATASET_ROOT EPISODE
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset
from scipy.spatial.transform import Rotation

import lerobot_policy_sata  # noqa: F401  (registers the sata policy type)
from sata import envs
from sata.eval.rollout import load_policy


def main() -> None:
    ckpt, root, ep = sys.argv[1], sys.argv[2], int(sys.argv[3])
    pol, pre, post = load_policy(ckpt)
    meta = json.loads(Path(root, "meta/sata.json").read_text())
    cls = envs.task_class(meta["task"])
    u = cls(config=cls.config_class.from_json_dict(meta["env"]["task_config"])).unwrapped
    u.reset(seed=meta["episodes"][ep]["seed"])  # the arm's base, for forward kinematics of the palm
    delta = {"action": [i / meta["fps"] for i in range(pol.config.chunk_size)]}
    ds = LeRobotDataset("local/chunk", root=root, delta_timestamps=delta)
    lo, hi = int(ds.meta.episodes[ep]["dataset_from_index"]), int(ds.meta.episodes[ep]["dataset_to_index"])
    q0 = u.joint_names.index("right_arm_x")

    def palm(q: np.ndarray) -> np.ndarray:
        return u.palm_for_arm_q(np.asarray(q[q0 : q0 + 6], float), side="right_")

    for t in range(0, hi - lo, 6):
        item = ds[lo + t]
        batch = {k: v.unsqueeze(0) for k, v in item.items() if torch.is_tensor(v)}
        batch["task"] = [item["task"]]
        with torch.no_grad():
            chunk = post(pol.predict_action_chunk(pre(batch)))[0].numpy()  # (chunk, A)
        target = item["action"].numpy()  # (chunk, A)
        parts = []
        for k in (0, 9, 19):
            Tp, Tt = palm(chunk[k]), palm(target[k])
            err_mm = 1000 * np.linalg.norm(Tp[:3, 3] - Tt[:3, 3])
            err_rad = Rotation.from_matrix(Tp[:3, :3].T @ Tt[:3, :3]).magnitude()
            parts.append(f"k{k}: {err_mm:4.1f} mm {err_rad:.3f} rad")
        print(f"t{t:3d}", "  ".join(parts))


if __name__ == "__main__":
    main()
