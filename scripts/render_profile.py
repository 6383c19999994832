"""Where a camera frame's time goes (docs/benchmarks.md, "The simulator"): the parts of one 64 x 64 frame, and
`mjr_render` of the same scene cut to its first k geoms (the cost per drawn shape).

    OMP_NUM_THREADS=1 taskset -c 1 .venv/bin/python scripts/render_profile.py [TASK] [--steps 30]

The scene is the task's after ``--steps`` control steps of its scripted expert from seed 0.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sata  # noqa: F401  (MUJOCO_GL before mujoco)


def _ms(f, n: int = 300) -> float:
    f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e3


def _profile_camera(task: str, robot, cam: str) -> None:
    import mujoco

    robot.render(cam)
    r = robot._renderers[tuple(robot.config.camera_hw)]
    scn, ctx, rect = r._scene, r._mjr_context, r._rect
    buf = np.empty((*robot.config.camera_hw, 3), np.uint8)
    parts = {
        "render (all)": _ms(lambda: robot.render(cam)),
        "update_scene": _ms(lambda: r.update_scene(robot.data, cam, scene_option=robot._scene_option)),
        "mjr_render": _ms(lambda: mujoco.mjr_render(rect, scn, ctx)),
        "read_pixels": _ms(lambda: mujoco.mjr_readPixels(buf, None, rect, ctx)),
    }
    print(f"{task} {cam}: " + ", ".join(f"{k} {v:.3f} ms" for k, v in parts.items()))
    n = scn.ngeom
    cut = []
    for k in sorted({0, 1, n // 4, n // 2, 3 * n // 4, n}):
        scn.ngeom = k
        cut.append((k, _ms(lambda: mujoco.mjr_render(rect, scn, ctx))))
    scn.ngeom = n
    print(f"  mjr_render of the first k of {n} geoms: " + ", ".join(f"{k}: {v:.2f} ms" for k, v in cut))
    print(f"  about {(cut[-1][1] - cut[0][1]) / max(n, 1) * 1e3:.0f} us per drawn geom")


def main() -> None:
    from sata.envs import make

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", nargs="?", default="card_slide")
    ap.add_argument("--steps", type=int, default=30)
    args = ap.parse_args()
    env = make(args.task)
    obs, _ = env.reset(seed=0)
    expert = env.unwrapped.make_expert()
    expert.reset()
    for _ in range(args.steps):
        obs, *_ = env.step(expert.act(obs))
    robot = env.unwrapped.robot
    for cam in env.unwrapped.config.cameras:
        _profile_camera(args.task, robot, cam)
    env.close()


if __name__ == "__main__":
    main()
