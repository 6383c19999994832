"""Where a policy's closed loop leaves the expert's: rolls a checkpoint out on evaluation seeds with the privileged
expert labelling every state (``sata.data.dagger``'s labeller, resynced to the policy's commands, nothing
recorded) and prints, every 15 control steps, the expert's phase, how far each palm's command is from the
label (mm, rad), the port's distance from its presentation pose, and the plug's tip in the slot's frame (depth,
distance off the axis, angle from the aligned pose). ``usb_mate`` only (docs/results.md, session 22).

Usage: .venv/bin/python scripts/closed_loop_trace.py CHECKPOINT DATASET_ROOT SEED[,SEED...] [--json OUT]
  (SEED: offsets into the evaluation seeds; the env is the dataset's recorded task config)
"""

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sata import envs
from sata.data.collect import rollout
from sata.data.dagger import DaggerActor, PolicyLearner, make_labeller
from sata.data.seeds import evaluation_seeds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("dataset")
    ap.add_argument("seeds")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    config = json.loads(Path(args.dataset, "meta/sata.json").read_text())["env"]["task_config"]
    cls = envs.task_class("usb_mate")
    env = cls(config=cls.config_class.from_json_dict(config))
    u = env.unwrapped
    learner = PolicyLearner(args.checkpoint, u.task_description, {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01})
    labeller = make_labeller(env)
    actor = DaggerActor(labeller, learner)

    def palm(action, side):
        q0 = u.joint_names.index(side + "arm_x")
        return u.palm_for_arm_q(np.asarray(action[q0 : q0 + 6], float), side=side)

    out = []
    for k in (int(s) for s in args.seeds.split(",")):
        (seed,) = evaluation_seeds(1, start=k)
        rows = []
        execute = actor.execute

        def traced(obs, label, execute=execute, rows=rows):
            action = execute(obs, label)
            row = {"phase": labeller.phase}
            for side in ("left_", "right_"):
                Ta, Tl = palm(action, side), palm(label, side)
                row[side + "mm"] = 1000 * float(np.linalg.norm(Ta[:3, 3] - Tl[:3, 3]))
                row[side + "rad"] = float(Rotation.from_matrix(Ta[:3, :3].T @ Tl[:3, :3]).magnitude())
            Tp, Tt = u.palm_pose("left_") @ labeller.port.tool_in_palm(), labeller.port.target
            row["port_mm"] = 1000 * float(np.linalg.norm(Tp[:3, 3] - Tt[:3, 3]))
            tip, off, ang = labeller.plug_in_slot_frame()
            row.update(tip_mm=1000 * tip, off_axis_mm=1000 * off, angle_rad=ang)
            rows.append({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()})
            return action

        actor.execute, actor.episode_seed = traced, seed
        info, steps, _ = rollout(env, actor, seed)
        actor.execute = execute
        print(f"evaluation seed {seed}: {info['end_event']} after {steps} steps, posture {u.plug_posture}")
        for t in [*range(0, len(rows), 15), len(rows) - 1]:
            r = rows[t]
            print(f"  t{t:3d} {r['phase']:8s} left {r['left_mm']:5.2f} mm {r['left_rad']:.3f} rad | right "
                  f"{r['right_mm']:5.2f} mm {r['right_rad']:.3f} rad | port {r['port_mm']:5.2f} mm | tip "
                  f"{r['tip_mm']:6.1f} off-axis {r['off_axis_mm']:5.2f} mm angle {r['angle_rad']:.3f}")  # fmt: skip
        out.append({"seed": seed, "end_event": info["end_event"], "posture": u.plug_posture, "steps": rows})
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": args.checkpoint, "episodes": out}))


if __name__ == "__main__":
    main()
