"""How good is a policy's own estimate of card_slide's fan angle in closed loop?

A checkpoint trained with ``--policy.state_estimate_dims=[10]`` (the card's fan angle, docs/policy.md) is rolled
out on card_slide with its target fixed (``fan_offset_deg=0``) and temporal ensembling (0.01), and every control
step its estimate (``policy.model.state_estimate_pred``, de-normalised with the checkpoint's own normaliser
statistics) is logged against MuJoCo's fan angle. Per episode it writes the outcome, where the thumb first
touched the card, and the estimate's error over the frames with the card at 20-40 deg (the finish):

    python scripts/state_estimate_probe.py CHECKPOINT EPISODES OUT.json [SEED_START] [KEY=VALUE ...]

``SEED_START`` defaults to 1000000, the first evaluation seed (``sata eval``'s seeds, never a collection seed);
each ``KEY=VALUE`` is a field of the task's config as ``sata eval --env`` takes it (e.g.
``press_point_m=[0.06,-0.0315]`` for a policy trained on that data), on top of ``fan_offset_deg=0``.
One thread; about 10 s an episode. docs/results.md (session 14) reads its output.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata.cli import _env_override
from sata.envs import make
from sata.eval.rollout import inference_settings, load_policy, resolve_checkpoint, to_policy_batch
from sata.utils.io import atomic_write_json

FAN_INDEX = 10  # card_slide's privileged state: deck pose9 (0-8), target angle (9), fan angle (10), rad


def angle_stats(ckpt: Path) -> tuple[float, float]:
    """(mean, std) of the fan angle (rad) the checkpoint's preprocessor normalised it with."""
    files = sorted(ckpt.glob("policy_preprocessor_step_*_normalizer_processor.safetensors"))
    if not files:
        raise SystemExit(f"{ckpt}: no normaliser statistics (policy_preprocessor_step_*_normalizer_processor)")
    stats = load_file(files[0])
    key = "observation.environment_state"
    if f"{key}.mean" not in stats:
        raise SystemExit(f"{files[0]}: no statistics of {key!r}; was it trained with --privileged-state data?")
    return float(stats[f"{key}.mean"][FAN_INDEX]), float(stats[f"{key}.std"][FAN_INDEX])


def main() -> None:
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    ckpt, n, out = resolve_checkpoint(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    start = int(sys.argv[4]) if len(sys.argv) > 4 else 1_000_000
    overrides = {"fan_offset_deg": 0, **dict(_env_override(a) for a in sys.argv[5:])}
    torch.set_num_threads(1)
    policy, pre, post = load_policy(ckpt, "cpu", inference_settings(1, 0.01))
    dims = getattr(policy.config, "state_estimate_dims", None)
    if not dims or FAN_INDEX not in dims:
        raise SystemExit(f"{ckpt}: state_estimate_dims={dims}; expected a policy that estimates entry {FAN_INDEX}")
    column = list(dims).index(FAN_INDEX)
    mean, std = angle_stats(ckpt)
    env = make("card_slide", privileged_state=True, **overrides)
    episodes = []
    for seed in range(start, start + n):
        obs, info = env.reset(seed=seed)
        policy.reset()
        est_deg, true_deg, done = [], [], False
        while not done:
            with torch.inference_mode():
                action = post(policy.select_action(pre(to_policy_batch(obs, env.task_description))))
            estimate = float(policy.model.state_estimate_pred[0, column]) * std + mean  # rad
            est_deg.append(math.degrees(estimate))
            true_deg.append(math.degrees(env.unwrapped.fan_angle()))
            obs, _, terminated, truncated, info = env.step(action.reshape(-1).cpu().numpy().astype(np.float32))
            done = terminated or truncated
        est, true = np.array(est_deg), np.array(true_deg)
        near = (true > 20) & (true < 40)
        end = env.unwrapped.end_state()
        episodes.append({
            "seed": seed, "success": bool(info["is_success"]), "end": info["end_event"],
            "final_error_deg": end["fan_error_deg"], "first_touch_in_card_mm": end["first_touch_in_card_mm"],
            "mae_all_deg": float(np.abs(est - true).mean()),
            "mae_near_deg": float(np.abs(est - true)[near].mean()) if near.any() else None,
            "bias_near_deg": float((est - true)[near].mean()) if near.any() else None,
            "est_at_max_true_deg": float(est[true.argmax()]), "max_true_deg": float(true.max()),
        })  # fmt: skip
        e = episodes[-1]
        at_finish = e["mae_near_deg"] if e["mae_near_deg"] is not None else float("nan")
        print(f"seed {seed}: {e['end']}, final error {e['final_error_deg']:+.1f} deg, estimate error at the finish "
              f"{at_finish:.2f} deg", flush=True)  # fmt: skip
    env.close()
    near = [e["mae_near_deg"] for e in episodes if e["mae_near_deg"] is not None]
    summary = {"checkpoint": str(ckpt), "env_overrides": overrides, "episodes": episodes,
               "successes": sum(e["success"] for e in episodes),
               "mae_near_deg": float(np.mean(near)) if near else None, "episodes_near": len(near)}  # fmt: skip
    atomic_write_json(out, summary)
    print(f"{summary['successes']}/{n} successes; estimate error at the finish {summary['mae_near_deg']} deg "
          f"(mean over {len(near)} episodes); wrote {out}")


if __name__ == "__main__":
    main()
