"""Does ``observation.state`` at reset tell a task's hidden state? Ridge regression (5-fold cross-validated R^2)
of the privileged state from the arm's joints, from the hand's joints, and from the arm's joints rounded to an
encoder's resolution (1.5e-3 rad, 0.088 deg, a Dynamixel's), over the resets of N seeds. Writes JSON.

    python scripts/reset_state_leak.py TASK N OUT.json
"""

from __future__ import annotations

import json
import sys

import numpy as np

import sata.envs
from sata.utils.ridge import cross_validated_errors

ENCODER_RAD = 1.5e-3


def cv_r2(X: np.ndarray, Y: np.ndarray, ridge: float = 1e-3, folds: int = 5) -> np.ndarray:
    errors = cross_validated_errors(X, Y, ridge, folds, std_floor=1e-12)  # the sag's std is about 1e-6 rad
    return 1 - (errors**2).mean(0) / Y.var(0).clip(1e-12)


def main(task: str, n: int, out: str) -> None:
    env = sata.envs.make(task, cameras=())
    S, Y = [], []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        S.append(np.asarray(obs["observation.state"], float))
        Y.append(np.asarray(env.privileged_state(), float))
    S, Y = np.array(S), np.array(Y)  # (N, J), (N, P)
    arm = np.array(["arm" in name for name in env.joint_names])
    report = {
        "task": task, "resets": n, "encoder_rad": ENCODER_RAD,
        "arm_joint_std_rad": dict(zip(np.array(env.joint_names)[arm].tolist(), S[:, arm].std(0).tolist(), strict=True)),
        "r2_from_arm_joints": cv_r2(S[:, arm], Y).round(3).tolist(),
        "r2_from_hand_joints": cv_r2(S[:, ~arm], Y).round(3).tolist(),
        "r2_from_arm_joints_at_encoder_resolution": cv_r2(np.round(S[:, arm] / ENCODER_RAD), Y).round(3).tolist(),
    }  # fmt: skip
    for k, v in report.items():
        print(k, v)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
