"""Analytic inverse kinematics of the arm stand-in: the joint values that put the palm at a pose.

The chain (``sata.robot.description.ArmSpec``) is base -> prismatic x, y, z -> yaw (z) -> pitch (y) ->
roll (x) -> a fixed Ry(pi/2) -> palm, all about one wrist centre, so
``T_base_palm = Trans(x, y, z) @ Rz(yaw) @ Ry(pitch) @ Rx(roll) @ Ry(pi/2)`` and the solution is a ZYX Euler
decomposition. Experts use it to turn a desired palm pose (world frame) into arm targets.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

_R_WRIST_PALM = Rotation.from_euler("y", np.pi / 2).as_matrix()  # the fixed wrist -> palm joint


def arm_q_for_palm(T_world_palm: np.ndarray, T_world_base: np.ndarray, q_near: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) palm pose in the world -> the six arm joint values (m, m, m, rad, rad, rad) that reach it.

    ``q_near`` (6,): the angles are unwrapped to lie within pi of it, so that a continuous path stays
    continuous through +-pi. Pitch must stay inside (-pi/2, pi/2), the arm's range.
    """
    T_base_palm = np.linalg.solve(T_world_base, T_world_palm)
    R_wrist = T_base_palm[:3, :3] @ _R_WRIST_PALM.T
    yaw, pitch, roll = Rotation.from_matrix(R_wrist).as_euler("ZYX")  # intrinsic: Rz(yaw) Ry(pitch) Rx(roll)
    q = np.concatenate([T_base_palm[:3, 3], [yaw, pitch, roll]])
    if q_near is not None:
        for k in (3, 5):  # yaw and roll are full turns; pitch is not
            q[k] = q_near[k] + (q[k] - q_near[k] + np.pi) % (2 * np.pi) - np.pi
    return q


def palm_in_world(q_arm: np.ndarray, T_world_base: np.ndarray) -> np.ndarray:
    """The forward map of ``arm_q_for_palm``: six arm joint values -> (4, 4) palm pose in the world."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", q_arm[3:6]).as_matrix() @ _R_WRIST_PALM
    T[:3, 3] = q_arm[:3]
    return T_world_base @ T
