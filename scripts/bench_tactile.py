"""Cost of the tactile readout in SimRobot at PINCH_POSE (thumb and index pads touching), one thread.

Run: ``OMP_NUM_THREADS=1 PYTHONPATH=src python scripts/bench_tactile.py [rows]``.
"""

from __future__ import annotations

import sys
import time
import timeit

import numpy as np

from sata.robot import PINCH_POSE, ROBOT_JOINTS
from sata.sim.robot import SimConfig, SimRobot
from sata.sim.tactile import TactilePadConfig


def main(rows: int = 16) -> None:
    robot = SimRobot(SimConfig(tactile=TactilePadConfig(rows=rows, cols=rows)))
    q = np.zeros(len(ROBOT_JOINTS))
    for name, value in PINCH_POSE.items():
        q[ROBOT_JOINTS.index(name)] = value
    robot.reset(q)
    for _ in range(10):
        robot.step(q)
    reader, data = robot.tactile, robot.data
    touched = {robot.sensor_links[s]: len(c) for s, c in reader._pad_contacts(data).items()}
    print(f"grid {rows} x {rows}, contacts per touched pad: {touched}")
    print("force on each pad (N, sensor frame):", np.round(reader.contact_force(data), 4).tolist())
    names = {"reader": reader, "data": data, "x": reader.read(data), "robot": robot}
    for stmt in ["reader.depth(data)", "reader.read(data)", "reader.encode(x)", "reader.images(data)",
                 "robot.observation(cameras=())"]:  # fmt: skip
        best = min(timeit.repeat(stmt, number=2000, repeat=5, globals=names)) / 2000
        print(f"{stmt:32s} {best * 1e6:8.1f} us")

    def depth_only(cams):  # the observation before the tactile images
        for cam in cams:
            robot.render(cam)
        robot.tactile.depth(robot.data)

    runs = [("step only", None, ()), ("step + depth-only observation", depth_only, ())]
    runs += [("step + depth-only observation", depth_only, ("head", "wrist"))]
    runs += [("step + observation()", lambda c: robot.observation(cameras=c), c) for c in ((), ("head", "wrist"))]
    for label, fn, cams in runs:
        robot.reset(q)
        n = 150
        t0 = time.perf_counter()
        for _ in range(n):
            robot.step(q)
            if fn is not None:
                fn(cams)
        print(f"{label:32s} cameras={cams}: {n / (time.perf_counter() - t0):.0f} control steps/s")
    robot.close()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 16)
