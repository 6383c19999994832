"""Successes per grasp posture of ``sata eval`` runs on usb_mate's varied-posture variant (``plug_postures``):
which posture each evaluated episode drew is recovered by resetting the task at the episode's seed with the
evaluation's own ``--env`` (recorded in the JSON), as ``reset(seed)`` is deterministic.

    python scripts/success_by_posture.py OUT.json EVAL.json [EVAL.json ...]

Prints one row per evaluation (successes / episodes per posture) and writes them to OUT.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sata.envs import make
from sata.utils.io import atomic_write_json


def postures_of(seeds: list[int], env_overrides: dict) -> dict[int, int]:
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in env_overrides.items()}
    if not overrides.get("plug_postures"):
        raise ValueError(f"these evaluations ran with plug_postures={overrides.get('plug_postures', 0)}: no postures")
    env = make("usb_mate", cameras=(), **overrides).unwrapped
    out = {}
    for seed in seeds:
        env.reset(seed=seed)
        out[seed] = env.task_state()["plug_posture"]
    return out


def main(out: str, *evals: str) -> None:
    rows = []
    cache: dict[tuple, dict[int, int]] = {}
    for path in evals:
        report = json.loads(Path(path).read_text())
        episodes = report["episode_records"]
        key = json.dumps(report["env_overrides"], sort_keys=True)
        seeds = [e["seed"] for e in episodes]
        known = cache.setdefault(key, {})
        missing = [s for s in seeds if s not in known]
        if missing:
            known.update(postures_of(missing, report["env_overrides"]))
        n = int(report["env_overrides"]["plug_postures"])
        wins, count = [0] * n, [0] * n
        for e in episodes:
            k = known[e["seed"]]
            count[k] += 1
            wins[k] += bool(e["is_success"])
        rows.append({"eval": path, "policy_method": report.get("policy_method"), "successes": wins, "episodes": count})
        cells = "  ".join(f"{w}/{c}" for w, c in zip(wins, count, strict=True))
        print(f"{report.get('policy_method', '?'):>15}  {cells}   {path}")
    atomic_write_json(out, {"what": "successes / episodes per plug-hand grasp posture", "rows": rows})


if __name__ == "__main__":
    main(*sys.argv[1:])
