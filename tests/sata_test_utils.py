"""Helpers shared by the tests (imported by name: tests/ is on pytest's pythonpath)."""

from __future__ import annotations

import math

import numpy as np

from sata.kinematics import SensorKinematics


def random_q(kin: SensorKinematics, n: int, seed: int) -> np.ndarray:
    """(n, J) float64 joint values uniform within the URDF limits (one turn for continuous joints)."""
    lo, hi = (t.double().numpy() for t in kin.joint_limits())
    lo, hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, len(lo)))


def project_to_camera(env, point_world: np.ndarray, camera: str = "head") -> tuple[float, float]:
    """(row, col) of a world point in ``camera``'s image: a pinhole model from MuJoCo's camera pose and fovy."""
    m, d = env.robot.model, env.robot.data
    cam = m.camera(camera).id
    R = d.cam_xmat[cam].reshape(3, 3)  # camera axes in the world: x right, y up, -z forward
    p_cam = R.T @ (point_world - d.cam_xpos[cam])  # (3,) m in the camera frame
    H, W = env.config.sim.camera_hw
    f_px = 0.5 * H / math.tan(math.radians(m.cam_fovy[cam]) / 2)
    col = W / 2 + f_px * p_cam[0] / -p_cam[2]
    row = H / 2 - f_px * p_cam[1] / -p_cam[2]
    return row, col
