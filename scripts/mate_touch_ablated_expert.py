"""What touch is worth to usb_mate's observed expert: the same expert with its plug estimator refitted on the
right hand's joints alone (what a vision-only policy has of the hand), on the pads alone, and as shipped (pads
and the pinch joints), each rolled out on the same seeds of a task variant.

    python scripts/mate_touch_ablated_expert.py OUT.json [EPISODES] [SEED_START] [KEY=VALUE ...]

KEY=VALUE are task config fields (as `sata collect --env`), e.g. the plug-only variant, where the plug's in-hand
pose is the one hidden quantity:
    base_offset_m=[0,0,0] base_yaw_rad=0 port_offset_x_m=0 port_offset_y_m=0 port_yaw_rad=0
The estimators are fitted on the resets of seeds 0-399 of that variant (the plug's grasp is drawn the same way
in every variant); the rollouts use seeds from SEED_START (default 1000, as `sata experts --seed-start 1000`).
Resumable: rows already in OUT are kept.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

import sata.envs
from sata.cli import _env_override
from sata.envs.usb_mate import ObservedMateExpert, _offset_to_pose
from sata.eval.stats import wilson_interval
from sata.utils.ridge import fit_ridge, predict_ridge

sys.path.insert(0, os.path.dirname(__file__))
from mate_plug_observability import design, features, reset_samples

ESTIMATORS = {  # name -> feature groups of mate_plug_observability.features
    "touch + pinch joints (shipped features)": ("pinch_pads", "pinch_joints"),
    "pads only": ("pinch_pads",),
    "right-hand joints only (no touch)": ("right_hand_joints",),
}


def main(out: str, episodes: int = 40, seed_start: int = 1000, *overrides: str) -> None:
    env_kw = dict(_env_override(kv) for kv in overrides)  # KEY=VALUE, as `sata collect --env` reads them
    env = sata.envs.make("usb_mate", cameras=(), **env_kw)
    try:
        with open(out) as f:
            result = json.load(f)
    except FileNotFoundError:
        result = {"env_overrides": env_kw, "episodes": episodes, "seed_start": seed_start, "rows": []}
    if result["env_overrides"] != env_kw:
        raise SystemExit(f"{out} holds another variant: {result['env_overrides']}")
    groups, Y = reset_samples(env, 400)  # the fits' resets; Y: (400, 6) mm, deg
    for name, keys in ESTIMATORS.items():
        if any(r["estimator"] == name for r in result["rows"]):
            continue
        fit = fit_ridge(design(groups, keys), Y, 0.01)
        wins, ends, errors = 0, {}, []
        for k in range(episodes):
            seed = seed_start + k
            obs, _ = env.reset(seed=seed)
            expert = ObservedMateExpert(env)
            f = features(env.robot.observation(()))
            y = predict_ridge(design([f], keys)[0], *fit)  # (6,) mm, deg
            errors.append(y - env.plug_grasp_offset())
            expert.estimator = lambda _obs, y=y: env.T_palm_plug_nominal @ _offset_to_pose(y)
            expert.reset()
            while True:
                obs, _, terminated, truncated, info = env.step(expert.act(obs))
                if terminated or truncated:
                    break
            wins += bool(info["is_success"])
            ends[info["end_event"]] = ends.get(info["end_event"], 0) + 1
        rms = np.sqrt((np.array(errors) ** 2).mean(0))
        row = {"estimator": name, "successes": wins, "episodes": episodes,
               "success_rate": wins / episodes, "success_rate_ci": list(wilson_interval(wins, episodes)),
               "end_events": ends, "belief_rms_mm_deg": np.round(rms, 3).tolist()}  # fmt: skip
        print(f"{name:<45} {wins}/{episodes}  rms along/across/yaw {rms[0]:.2f} mm {rms[1]:.2f} mm {rms[5]:.2f} deg")
        result["rows"].append(row)
        tmp = out + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(result, fh, indent=1)
        os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], *(int(x) for x in a[1:3]), *a[3:])
