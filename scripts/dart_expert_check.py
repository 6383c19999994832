"""How the privileged usb_mate expert fares under DART noise (sata.data.dart) on the varied-posture variant.

    python scripts/dart_expert_check.py NOISE_M NOISE_RAD EPISODES [QUIET_PHASES]   # e.g. 0.0005 0.005 10 insert

Prints one JSON line: the noise, successes out of EPISODES (collection seeds 0..EPISODES-1), each episode's
steps (240 is the time limit) and the wall time. No noise (0 0) is the clean expert."""

from __future__ import annotations

import json
import sys
import time

from sata import envs
from sata.data.collect import make_expert_of, rollout
from sata.data.dart import DartNoise

# The varied-posture variant (docs/envs.md): the plug-only variant's five overrides and six grasp postures.
VARIANT = dict(base_offset_m=(0, 0, 0), base_yaw_rad=0, port_offset_x_m=0, port_offset_y_m=0, port_yaw_rad=0,
               plug_postures=6)  # fmt: skip


def main() -> None:
    m, rad, n = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    quiet = tuple(p for p in sys.argv[4].split(",") if p) if len(sys.argv) > 4 else ()
    env = envs.make("usb_mate", cameras=(), **VARIANT)
    dart = DartNoise(m, rad, quiet_phases=quiet).to_json() if (m or rad) else None
    expert = make_expert_of(env, "privileged", dart)
    t0, results = time.time(), []
    for seed in range(n):
        info, steps, _ = rollout(env, expert, seed=seed)
        results.append((bool(info.get("is_success")), steps))
    print(json.dumps({"noise_m": m, "noise_rad": rad, "quiet_phases": list(quiet),
                      "success": sum(r[0] for r in results), "episodes": n, "steps": [r[1] for r in results],
                      "wall_s": round(time.time() - t0)}))  # fmt: skip


if __name__ == "__main__":
    main()
