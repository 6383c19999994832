"""Where rollouts of the varied-posture usb_mate variant end, grouped by the episode's plug posture: is a policy's
miss a per-posture bias (the same offset each time the hand holds the plug in one posture) or scatter?

    python scripts/failure_by_posture.py EVAL.json [EVAL.json ...]

For each `sata eval` / `sata select` rollout JSON (run on the variant: `plug_postures=6` and the five geometry
overrides, read back from the JSON), resets the environment at every episode's seed to read its posture
(`UsbMateEnv.plug_posture`), and prints per posture: episodes, successes, and the end state's tip offset in the
port frame (mean and std of y and z, mm; the slot's half-widths are 2.5 x 6.5 mm) and axis error (deg)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sata import envs


def main() -> None:
    for path in sys.argv[1:]:
        d = json.loads(Path(path).read_text())
        env = envs.make("usb_mate", cameras=(), **d["env_overrides"])
        by: dict[int, list] = {}
        for r in d["episode_records"]:
            env.reset(seed=int(r["seed"]))
            by.setdefault(env.unwrapped.plug_posture, []).append(r)
        print(path)
        for posture in sorted(by):
            rows = by[posture]
            tip = np.array([r["end_state"]["tip_in_port_mm"] for r in rows])  # (n, 3) mm in the port frame
            ax = np.array([r["end_state"]["axis_error_deg"] for r in rows])
            ok = sum(bool(r["is_success"]) for r in rows)
            print(f"  posture {posture}: {len(rows):2d} episodes, {ok} mated; tip y {tip[:, 1].mean():+6.1f} "
                  f"+- {tip[:, 1].std():4.1f}  z {tip[:, 2].mean():+6.1f} +- {tip[:, 2].std():4.1f} mm; "
                  f"axis error {ax.mean():5.1f} +- {ax.std():4.1f} deg")  # fmt: skip


if __name__ == "__main__":
    main()
