"""Does the policy lose the plug through its fingers? Rolls a ``usb_mate`` checkpoint out on validation seeds with
its own arm commands but every finger joint held at the privileged expert's (constant) finger targets, and prints
each episode's end. Compare with ``sata eval --validation-seeds`` of the same checkpoint (docs/results.md,
session 24: the fingers were not the cause).

Usage: .venv/bin/python scripts/oracle_fingers.py CHECKPOINT DATASET_ROOT N [own]
  (``own``: the policy's own finger commands too, for the same loop without the substitution)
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
    oracle = len(sys.argv) < 5 or sys.argv[4] != "own"
    config = json.loads(Path(data, "meta/sata.json").read_text())["env"]["task_config"]
    cls = envs.task_class("usb_mate")
    env = cls(config=cls.config_class.from_json_dict(config))
    u = env.unwrapped
    learner = PolicyLearner(ckpt, u.task_description, {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01})
    fingers = np.array([i for i, name in enumerate(u.joint_names) if "arm" not in name])  # both hands' fingers

    class Actor:
        def reset(self) -> None:
            learner.reset()
            self.expert = make_expert_of(env, "privileged")
            self.expert.reset()
            self.hold = None

        def act(self, obs: dict) -> np.ndarray:
            action = learner(obs).copy()
            if oracle:
                if self.hold is None:  # the expert holds its grasp's finger targets for the whole episode
                    self.hold = np.asarray(self.expert.act(obs))[fingers].copy()
                action[fingers] = self.hold
            return action

    ends = []
    for seed in validation_seeds(n):
        info, steps, _ = rollout(env, Actor(), seed)
        ends.append(str(info.get("end_event")))
        print(f"seed {seed} posture {u.plug_posture}: {ends[-1]} after {steps} steps", flush=True)
    counts = {e: ends.count(e) for e in sorted(set(ends))}
    print(f"{'expert fingers' if oracle else 'own fingers'}: {ends.count('success')}/{n} {counts}")


if __name__ == "__main__":
    main()
