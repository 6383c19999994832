"""Sensor poses as MuJoCo computes them: the independent reference for our kinematics.

MuJoCo loads the same URDF (with the ``<mujoco><compiler fusestatic="false"/></mujoco>`` tag, so
fixed sensor links stay bodies); ``mj_kinematics`` then gives every body's world pose (``xpos``,
``xmat``), which we express relative to a base body. Used by the tests and by ``sata hand``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np


def load_mujoco_model(urdf_path: str | Path) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(urdf_path))


def mujoco_sensor_poses(
    model: mujoco.MjModel,
    joint_names: Sequence[str],
    q: np.ndarray,
    base_links: Sequence[str],
    sensor_links: Sequence[str],
) -> tuple[np.ndarray, np.ndarray]:
    """q: (B, J) in ``joint_names`` order (other joints at 0). Returns (T_base_sensor, T_world_sensor),
    each (B, S, 4, 4) float64, from MuJoCo's ``xpos``/``xmat`` after ``mj_kinematics``.

    The URDF root link is MuJoCo's world body's child at the identity, so MuJoCo's world frame is the
    URDF root frame (or the root link is named ``world`` and is MuJoCo's world body itself).
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    data = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(n).id] for n in joint_names]
    sensor_ids = [model.body(n).id for n in sensor_links]
    base_ids = [model.body(n).id for n in base_links]
    T_world = np.zeros((q.shape[0], len(sensor_links), 4, 4))
    T_base = np.zeros_like(T_world)
    for b in range(q.shape[0]):
        data.qpos[:] = 0.0
        data.qpos[adr] = q[b]
        mujoco.mj_kinematics(model, data)
        for s, (sid, bid) in enumerate(zip(sensor_ids, base_ids, strict=True)):
            T_ws = _pose(data.xpos[sid], data.xmat[sid])
            T_wb = _pose(data.xpos[bid], data.xmat[bid])
            T_world[b, s] = T_ws
            T_base[b, s] = np.linalg.inv(T_wb) @ T_ws
    return T_base, T_world


def _pose(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = xmat.reshape(3, 3)
    T[:3, 3] = xpos
    return T


def rotation_error_rad(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (rad) of R_a^T R_b, from its antisymmetric part: |dR - dR^T|_F / (2 sqrt 2) = sin(angle).

    Precise for small angles, where arccos((trace - 1) / 2) cannot resolve below about 1e-8 rad.
    """
    dR = np.swapaxes(R_a, -1, -2) @ R_b
    skew = dR - np.swapaxes(dR, -1, -2)
    sin = np.linalg.norm(skew, axis=(-2, -1)) / (2 * np.sqrt(2))
    cos = (np.trace(dR, axis1=-2, axis2=-1) - 1) / 2
    return np.arctan2(sin, cos)
