"""Physical pinch grasps at reset: open the thumb and index around the object, hold the object in place with
gravity compensation while the fingers close on it, let it settle, then let gravity act. Nothing is welded:
from then on the object is held by the pad contacts alone, which is what the tactile pads feel.

The pinch poses were designed by ``sata.robot.pinch.design_pinch(gap_m)`` (``scripts/design_pinch_pose.py``)
for the gaps in their names; the middle, ring and little fingers are straight and spread as in ``PINCH_POSE``.
"""

from __future__ import annotations

import numpy as np

from sata.robot import PINCH_POSE, ROBOT_JOINTS

# Thumb and index joints (rad) of pinches with the pad surfaces the named gap apart (design_pinch, 10 seeds).
PINCH_OPEN: dict[str, dict[str, float]] = {
    "8mm": {"thumb_cmc_abd": 0.418, "thumb_cmc_flex": 0.154, "thumb_cmc_rot": -0.532, "thumb_mcp": -0.164,
            "thumb_ip": -0.105, "index_mcp_abd": 0.219, "index_mcp_flex": 0.465, "index_pip": 1.221,
            "index_dip": 1.005},
    "16mm": {"thumb_cmc_abd": 0.323, "thumb_cmc_flex": 0.039, "thumb_cmc_rot": -0.561, "thumb_mcp": -0.167,
             "thumb_ip": 0.177, "index_mcp_abd": 0.215, "index_mcp_flex": 0.537, "index_pip": 1.250,
             "index_dip": 1.022},
    "24mm": {"thumb_cmc_abd": 0.159, "thumb_cmc_flex": -0.156, "thumb_cmc_rot": -0.492, "thumb_mcp": -0.081,
             "thumb_ip": 0.860, "index_mcp_abd": -0.097, "index_mcp_flex": 1.087, "index_pip": 1.387,
             "index_dip": 1.170},
}  # fmt: skip


def hand_q(pose: dict[str, float], q: np.ndarray | None = None) -> np.ndarray:
    """A full ROBOT_JOINTS vector with the hand at ``pose`` over ``PINCH_POSE`` (and ``q``'s arm joints)."""
    out = np.zeros(len(ROBOT_JOINTS)) if q is None else np.array(q, float)
    for name, value in {**PINCH_POSE, **pose}.items():
        out[ROBOT_JOINTS.index(name)] = value
    return out


def pinch_frame(env, side: str = "") -> np.ndarray:
    """(4, 4) world pose of the pinch: origin midway between the thumb and index pad centres, z along the
    thumb pad's normal (toward the index), x the thumb's sensor x (toward its tip) made orthogonal to z.
    ``side``: the hand's name prefix on a two-armed robot ("left_" / "right_")."""
    Tt, Ti = env.body_pose(f"{side}thumb_tactile"), env.body_pose(f"{side}index_tactile")
    z = Tt[:3, 2]
    x = Tt[:3, 0] - (Tt[:3, 0] @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = 0.5 * (Tt[:3, 3] + Ti[:3, 3])
    return T


def acquire_pinch(
    env,
    body: str,
    free_joint: str,
    T_pinch_object: np.ndarray,
    q_open: np.ndarray,
    q_closed: np.ndarray,
    close_steps: int = 12,
    settle_steps: int = 12,
) -> None:
    """Puts ``body`` at ``T_pinch_object`` in the open pinch, closes the hand to ``q_closed`` and settles it.

    ``q_open`` / ``q_closed``: full joint vectors (the env's ``joint_names``) with the same arm joints. The
    object floats (gravity compensated) while the fingers close, then falls under gravity into the grasp for
    ``settle_steps``.
    """
    acquire_pinches(env, [(body, free_joint, T_pinch_object, "")], q_open, q_closed, close_steps, settle_steps)


def acquire_pinches(env, grasps, q_open: np.ndarray, q_closed: np.ndarray, close_steps: int = 12,
                    settle_steps: int = 12) -> None:  # fmt: skip
    """``acquire_pinch`` for several hands at once: ``grasps`` lists (body, free joint, T_pinch_object, side)."""
    env.set_robot_q(q_open)
    bids = []
    for body, free_joint, T_pinch_object, side in grasps:
        env.set_free_body(free_joint, pinch_frame(env, side) @ T_pinch_object)
        bids.append(env.model.body(body).id)
    env.model.body_gravcomp[bids] = 1.0
    for k in range(close_steps):
        env.robot.step(q_open + (q_closed - q_open) * (k + 1) / close_steps)
    for _ in range(settle_steps // 2):
        env.robot.step(q_closed)
    env.model.body_gravcomp[bids] = 0.0
    for _ in range(settle_steps):
        env.robot.step(q_closed)


def object_in_palm(env, body: str) -> np.ndarray:
    """(4, 4) pose of ``body`` in the palm (hand) frame: the in-hand pose (privileged)."""
    return env.object_in_palm(body)


def grasp_in_pinch(env, body: str, free_joint: str, T_pinch_nominal: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The reset grasp of the plug-like tasks: the arm at its start (zero but its x, y, z at the episode's
    ``arm_start_m``), the 8 mm open pinch closing to ``PINCH_POSE`` on ``body`` placed at its nominal pose in the
    pinch frame, ``T_pinch_nominal``, turned by ``offset[2]`` (rad) about the pinch normal and shifted by
    ``offset[:2]`` (m) along its own x and y.

    Sets ``env.q_hand_closed`` (what the experts hold) and returns the nominal pose in the world, (4, 4)."""
    env.robot.reset()
    q_arm = env.arm_start_q(np.zeros(len(ROBOT_JOINTS)))  # the arm's prismatic joints at TaskConfig.arm_start_m
    q_open, q_closed = hand_q(PINCH_OPEN["8mm"], q_arm), hand_q({}, q_arm)
    env.set_robot_q(q_open)
    c, s = np.cos(offset[2]), np.sin(offset[2])
    turn = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    T = T_pinch_nominal @ turn
    T[:3, 3] += T[:3, :2] @ offset[:2]
    T_world_nominal = pinch_frame(env) @ T_pinch_nominal
    acquire_pinch(env, body, free_joint, T, q_open, q_closed)
    env.q_hand_closed = q_closed
    return T_world_nominal
