"""``sata bench sim``: control steps per second of every task on one core, with physics, tactile readout and
both cameras (the collection path), and the share of each part.

The robot is driven by the task's scripted expert from a seeded reset, so the contacts are those of a real
episode (grasp held, object meeting its target). Episodes that end are reset and timing goes on; resets are
not counted. Figures: ``steps_per_s`` (everything), ``physics_ms``, ``tactile_ms``, ``cameras_ms`` and
``expert_ms`` per control step (medians over the timed steps).
"""

from __future__ import annotations

import statistics
import time

from sata.bench.timing import environment


def _timed(fn, bucket: list[float]):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        bucket.append((time.perf_counter() - t0) * 1e3)
        return out

    return wrapper


def run(tasks: list[str], steps: int = 300, seed: int = 0) -> dict:
    """Times ``steps`` control steps of each task (``env.step`` with the expert's actions)."""
    import sata  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
    from sata.envs import make

    rows = []
    for task in tasks:
        env = make(task)
        robot = env.robot
        physics, cameras, observation, expert_ms, total = [], [], [], [], []
        split: list[tuple[float, float, float]] = []  # (physics, cameras, tactile + state) ms per step
        robot.step = _timed(robot.step, physics)  # instance attributes shadow the methods
        robot.render = _timed(robot.render, cameras)
        robot.observation = _timed(robot.observation, observation)
        obs, _ = env.reset(seed=seed)
        expert = env.make_expert()
        expert.reset()
        episode = 0
        while len(total) < steps:
            for bucket in (physics, cameras, observation):
                bucket.clear()
            t0 = time.perf_counter()
            action = expert.act(obs)
            t1 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(action)
            t2 = time.perf_counter()
            expert_ms.append((t1 - t0) * 1e3)
            total.append((t2 - t1) * 1e3)
            split.append((sum(physics), sum(cameras), sum(observation) - sum(cameras)))
            if term or trunc:
                episode += 1
                obs, _ = env.reset(seed=seed + episode)
                expert.reset()
        env.close()
        p = list(zip(*split, strict=True))
        rows.append({
            "task": task,
            "steps_per_s": 1e3 / statistics.mean(total),
            "physics_ms": statistics.median(p[0]),
            "cameras_ms": statistics.median(p[1]),
            "tactile_and_state_ms": statistics.median(p[2]),
            "env_step_ms": statistics.median(total),
            "expert_ms": statistics.median(expert_ms),
            "cameras": list(env.config.cameras),
            "camera_hw": list(env.config.sim.camera_hw),
            "tactile_hw": [env.config.sim.tactile.rows, env.config.sim.tactile.cols],
            "substeps": env.config.sim.substeps,
            "steps": steps,
            "episodes_reset": episode,
        })  # fmt: skip
    return {"benchmark": "sim", "environment": environment(), "rows": rows}


def format_table(result: dict) -> str:
    head = (f"{'task':<14} {'steps/s':>8} {'step ms':>8} {'physics ms':>11} {'cameras ms':>11} "
            f"{'tactile+state ms':>17} {'expert ms':>10}")  # fmt: skip
    lines = [head, "-" * len(head)]
    for r in result["rows"]:
        lines.append(
            f"{r['task']:<14} {r['steps_per_s']:>8.0f} {r['env_step_ms']:>8.2f} {r['physics_ms']:>11.2f} "
            f"{r['cameras_ms']:>11.2f} {r['tactile_and_state_ms']:>17.2f} {r['expert_ms']:>10.2f}"
        )
    return "\n".join(lines)
