"""The simulated robot: it builds from the packaged URDF, holds and tracks joint targets under position control,
stays finite under random targets, reads zero touch in free space, and renders the contract's observations."""

from __future__ import annotations

import numpy as np
import pytest

from sata.robot import ARM_JOINTS, ROBOT_JOINTS
from sata.sim.robot import SimConfig, SimRobot


@pytest.fixture(scope="module")
def robot():
    r = SimRobot(SimConfig(camera_hw=(32, 32)))
    yield r
    r.close()


def test_timing_and_actuators(robot):
    assert robot.model.opt.timestep == pytest.approx(1 / 510)  # 1.96 ms: "physics at 2 ms or finer"
    assert robot.model.opt.timestep <= 0.002
    assert robot.model.nu == len(ROBOT_JOINTS) == 28
    assert [robot.model.actuator(i).name for i in robot._act] == list(ROBOT_JOINTS)


def test_holds_and_tracks_targets(robot):
    robot.reset()
    q0 = robot.q
    for _ in range(30):  # one second
        robot.step(q0)
    assert np.abs(robot.q - q0).max() < 0.02  # rad or m
    target = q0.copy()
    for name, value in {"arm_x": 0.1, "arm_z": 0.05, "arm_yaw": 0.3, "index_mcp_flex": 0.5, "ring_pip": 0.6}.items():
        target[ROBOT_JOINTS.index(name)] = value
    for _ in range(45):
        robot.step(target)
    assert np.abs(robot.q - target).max() < 0.02


def test_random_targets_stay_finite_and_bounded(robot):
    robot.reset()
    rng = np.random.default_rng(0)
    lo, hi = robot.model.actuator_ctrlrange[robot._act].T
    arm = [ROBOT_JOINTS.index(j) for j in ARM_JOINTS]
    for _ in range(200):
        target = rng.uniform(lo, hi)
        target[arm] *= 0.3
        robot.step(target)
        assert np.isfinite(robot.data.qpos).all()
    assert np.abs(robot.data.qvel).max() < 100.0


def test_observation_follows_the_contract(robot):
    robot.reset()
    robot.step(robot.q)
    obs = robot.observation()
    assert obs["observation.state"].shape == (28,) and obs["observation.state"].dtype == np.float32
    for cam in ("head", "wrist"):
        img = obs[f"observation.images.{cam}"]
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 0  # something is in view
    for finger in ("thumb", "index", "middle", "ring", "little"):
        depth = obs[f"observation.tactile_depth.{finger}"]
        assert depth.shape == (16, 16)
        assert np.count_nonzero(depth) == 0  # nothing touches in free space


def test_wrong_action_width_is_named(robot):
    with pytest.raises(ValueError, match=r"expected 28 joint targets in the order \['arm_x'"):
        robot.step(np.zeros(22))


def test_pinch_pose_touches_only_thumb_and_index_tips(robot):
    """At PINCH_POSE (MuJoCo's contacts of the compiled robot): only the thumb's tip touches the index's tip.

    The pads meet with their normals 17.7 deg apart, so their edges overlap by about 2 mm (a squeeze target);
    any other touching pair is shallow. The first, pad-only design put the thumb 5.4 mm into the index finger.
    """
    from sata.robot import PINCH_POSE

    q = np.zeros(len(ROBOT_JOINTS))
    for name, value in PINCH_POSE.items():
        q[ROBOT_JOINTS.index(name)] = value
    robot.reset(q)
    thumb_tip, index_tip = {"thumb_tactile", "thumb_distal"}, {"index_tactile", "index_distal", "index_middle"}
    pads_touch = False
    for c in robot.data.contact[: robot.data.ncon]:
        a, b = (robot.model.body(robot.model.geom_bodyid[g]).name for g in (c.geom1, c.geom2))
        assert {a, b} & thumb_tip and {a, b} & index_tip, f"unexpected contact {a} - {b}"
        pads = {a, b} == {"thumb_tactile", "index_tactile"}
        pads_touch |= pads
        assert -c.dist < (0.0025 if pads else 0.0005), f"{a} - {b} interpenetrate by {-c.dist * 1e3:.2f} mm"
    assert pads_touch


def test_rendering_works_when_mujoco_is_imported_first():
    """mujoco imported before sata, no MUJOCO_GL, no display: mujoco binds GLFW, which cannot render here;
    sata rebinds EGL (before the fix: ``mujoco.FatalError`` at the first frame)."""
    import os
    import subprocess
    import sys

    code = ("import mujoco\nimport sata.envs as E\nenv = E.make('usb_insert')\nobs, _ = env.reset(seed=0)\n"
            "print(int(obs['observation.images.head'].astype(int).sum() > 0))")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "PYOPENGL_PLATFORM")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300, check=False)
    assert r.returncode == 0 and r.stdout.strip().endswith("1"), r.stderr[-2000:]
