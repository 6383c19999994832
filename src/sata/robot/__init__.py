"""The SaTA hand: a five-finger, 22-DoF tactile hand on a 6-DoF arm, described by URDF.

``hand_urdf_path(side)`` and ``bimanual_urdf_path()`` give the packaged URDF files, the single
source of truth for the simulator and for the kinematics. Names of joints and links are listed in
``sata.robot.constants``. Frame conventions: ``docs/hand.md`` and ``sata.robot.description``.
"""

from sata.robot.constants import (
    ARM_JOINTS,
    FINGERS,
    HAND_BASE_LINK,
    HAND_JOINTS,
    PINCH_POSE,
    ROBOT_JOINTS,
    SENSOR_LINKS,
    bimanual_urdf_path,
    hand_urdf_path,
    prefixed,
    robot_names,
)

__all__ = [
    "ARM_JOINTS",
    "FINGERS",
    "HAND_BASE_LINK",
    "HAND_JOINTS",
    "PINCH_POSE",
    "ROBOT_JOINTS",
    "SENSOR_LINKS",
    "bimanual_urdf_path",
    "hand_urdf_path",
    "prefixed",
    "robot_names",
]
