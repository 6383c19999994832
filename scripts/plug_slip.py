"""How far the plug turns and slides in the right hand during a ``usb_mate`` episode, under a checkpoint and under
the privileged expert from the same validation seeds: the plug's pose relative to the nominal grasp
(``plug_grasp_offset``: mm, rotation vector in deg), its largest change from the episode's first step, and the
range of the right fingers' commands (docs/results.md, session 24).

Usage: .venv/bin/python scripts/plug_slip.py CHECKPOINT DATASET_ROOT N
"""

import json
import sys
from pathlib import Path

import numpy as np

from sata import envs
from sata.data.collect import make_expert_of, rollout
from sata.data.dagger import PolicyLearner
from sata.data.seeds import validation_seeds


def main() -> None:
    ckpt, data, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    config = json.loads(Path(data, "meta/sata.json").read_text())["env"]["task_config"]
    cls = envs.task_class("usb_mate")
    env = cls(config=cls.config_class.from_json_dict(config))
    u = env.unwrapped
    learner = PolicyLearner(ckpt, u.task_description, {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01})
    fingers = [i for i, name in enumerate(u.joint_names) if name.startswith("right_") and "arm" not in name]

    class Policy:
        def reset(self) -> None:
            learner.reset()

        def act(self, obs: dict) -> np.ndarray:
            return learner(obs)

    for who in ("policy", "expert"):
        for seed in validation_seeds(n):
            actor = Policy() if who == "policy" else make_expert_of(env, "privileged")
            offsets, commands = [], []

            def on_step(obs, action, offsets=offsets, commands=commands):
                offsets.append(u.plug_grasp_offset("palm").copy())  # (6,) mm, deg
                commands.append(np.asarray(action)[fingers].copy())

            info, steps, _ = rollout(env, actor, seed, on_step)
            drift = np.array(offsets) - offsets[0]  # (T, 6)
            span = np.ptp(np.array(commands), 0).max()
            print(f"{who} seed {seed} posture {u.plug_posture} {info.get('end_event')} after {steps} steps | largest "
                  f"change mm {np.abs(drift[:, :3]).max(0).round(2)} deg {np.abs(drift[:, 3:]).max(0).round(2)} | "
                  f"right finger commands' range {span:.4f} rad", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
