"""What in the policy's observation tells usb_mate's plug pose in the right hand: the observed expert's linear
estimator (``sata.envs.usb_mate.fit_plug_estimator``) refitted on subsets of its features, and on all of the
right hand's joints, with the same ridge and folds. A vision-only policy sees every joint but no pad; if the
joints alone predicted the plug's pose as well as touch does, the task would not need touch.

    python scripts/mate_plug_observability.py OUT.json [SEEDS]

400 resets take about 1.5 minutes on one idle core. The arm joints are left out of every set: at reset they
sag by ~1e-6 rad under the held objects and leak the in-hand pose (scripts/reset_state_leak.py), which a real
encoder (~1e-3 rad) would not resolve.
"""

import json
import os
import sys

import numpy as np

from sata.envs.usb_mate import (
    _ESTIMATOR_JOINT_INDEX,
    _STATE_NAMES,
    ESTIMATOR_PADS,
    UsbMateConfig,
    UsbMateEnv,
    _pad_moments,
)
from sata.robot.constants import HAND_JOINTS
from sata.utils.ridge import cross_validated_errors

TARGETS = ["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"]
RIGHT_PADS = ("right_thumb", "right_index", "right_middle", "right_ring", "right_little")
HAND_INDEX = [_STATE_NAMES.index(f"right_{j}") for j in HAND_JOINTS]  # the right hand's joints, no arm


def features(obs: dict) -> dict[str, np.ndarray]:
    """The candidate feature groups of one reset observation."""
    depth = {p: np.asarray(obs[f"observation.images.tactile_{p}"], dtype=float)[..., 0] / 255.0 for p in RIGHT_PADS}
    state = np.asarray(obs["observation.state"], dtype=float)
    return {
        "pinch_pads": np.concatenate([np.r_[depth[p].ravel(), _pad_moments(depth[p])] for p in ESTIMATOR_PADS]),
        "all_right_pads": np.concatenate([np.r_[depth[p].ravel(), _pad_moments(depth[p])] for p in RIGHT_PADS]),
        "pinch_joints": state[_ESTIMATOR_JOINT_INDEX],
        "right_hand_joints": state[HAND_INDEX],
    }


SETS = {  # name -> feature groups
    "expert's estimator: pinch pads + pinch joints": ("pinch_pads", "pinch_joints"),
    "pinch pads only (thumb, index)": ("pinch_pads",),
    "pinch joints only (thumb, index)": ("pinch_joints",),
    "all right-hand joints (what vision_only sees of the hand)": ("right_hand_joints",),
    "all five right pads + all right-hand joints": ("all_right_pads", "right_hand_joints"),
}


def reset_samples(env: UsbMateEnv, n: int) -> tuple[list[dict[str, np.ndarray]], np.ndarray]:
    """The feature groups of the resets of seeds 0..n-1 and the plug's true offsets, (n, 6) mm and deg relative
    to the nominal grasp (``UsbMateEnv.plug_grasp_offset``)."""
    groups, Y = [], []
    for k in range(n):
        obs, _ = env.reset(seed=k)
        groups.append(features(obs))
        Y.append(env.plug_grasp_offset())
        print(f"\r{k + 1}/{n} resets", end="", flush=True)
    print()
    return groups, np.array(Y)


def design(groups: list[dict[str, np.ndarray]], keys: tuple[str, ...]) -> np.ndarray:
    """(N, F) the feature groups ``keys`` of every sample, side by side."""
    return np.array([np.concatenate([g[key] for key in keys]) for g in groups])


def main(out: str, n: int = 400, ridge: float = 0.01) -> None:
    groups, Y = reset_samples(UsbMateEnv(UsbMateConfig(cameras=())), n)  # Y: (N, 6)
    rows = [{"features": "none (the nominal grasp)", "cv_rms": np.round(Y.std(0), 3).tolist(), "r2": [0.0] * 6}]
    for name, keys in SETS.items():
        X = design(groups, keys)  # (N, F)
        err = cross_validated_errors(X, Y, ridge)  # (N, 6)
        rms = np.sqrt((err**2).mean(0))
        rows.append({"features": name, "n_features": X.shape[1], "cv_rms": np.round(rms, 3).tolist(),
                     "r2": np.round(1 - rms**2 / Y.var(0), 3).tolist()})  # fmt: skip
    print(f"{'features':<60} " + " ".join(f"{t:>8}" for t in TARGETS))
    for r in rows:
        print(f"{r['features']:<60} " + " ".join(f"{v:8.3f}" for v in r["cv_rms"]))
    result = {"what": "5-fold cross-validated rms error of a ridge fit of the plug's in-hand pose (relative to the "
              "nominal grasp) from reset observations, by feature set", "targets": TARGETS, "seeds": [0, n],
              "ridge": ridge, "rows": rows}  # fmt: skip
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1)
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:3]))
