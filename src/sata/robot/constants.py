"""Names and paths of the SaTA hand (after mujoco_playground's ``<robot>_constants.py``)."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from sata.robot.description import HandSpec

ASSETS = "sata.robot.assets"

FINGERS: tuple[str, ...] = tuple(f.name for f in HandSpec().fingers)
"""Finger names, thumb first: ('thumb', 'index', 'middle', 'ring', 'little')."""

HAND_BASE_LINK = "palm"
"""The hand (wrist) frame that SaTA anchors tactile poses to."""

SENSOR_LINKS: tuple[str, ...] = tuple(f"{f}_tactile" for f in FINGERS)
"""One fixed sensor link per fingertip; its frame is the tactile image frame."""

ARM_JOINTS: tuple[str, ...] = ("arm_x", "arm_y", "arm_z", "arm_yaw", "arm_pitch", "arm_roll")
"""The 6-DoF arm stand-in: three prismatic (m), then yaw, pitch, roll (rad)."""


def _hand_joints() -> tuple[str, ...]:
    names = []
    for f in HandSpec().fingers:
        if f.name == "little":
            names.append("little_cmc")
        names.extend(f"{f.name}_{suffix}" for suffix, *_ in f.joints)
    return tuple(names)


HAND_JOINTS: tuple[str, ...] = _hand_joints()
"""The 22 hand joints, finger by finger from the palm outward (the order of ``observation.state``)."""

ROBOT_JOINTS: tuple[str, ...] = ARM_JOINTS + HAND_JOINTS
"""All 28 joints of one arm + hand, arm first."""


def prefixed(names: tuple[str, ...] | list[str], prefix: str) -> tuple[str, ...]:
    """Names of the bimanual URDF, e.g. ``prefixed(SENSOR_LINKS, 'left_')``."""
    return tuple(prefix + n for n in names)


def _asset(name: str) -> Path:
    return Path(str(resources.files(ASSETS).joinpath(name)))


def hand_urdf_path(side: str = "right") -> Path:
    """Path of the packaged single-arm URDF for ``side`` in {'right', 'left'}."""
    if side not in ("right", "left"):
        raise ValueError(f"unknown hand side {side!r}; known: 'right', 'left'")
    return _asset(f"sata_hand_{side}.urdf")


def bimanual_urdf_path() -> Path:
    """Path of the packaged two-arm URDF (prefixes ``left_`` and ``right_``, root link ``world``)."""
    return _asset("sata_bimanual.urdf")


# A thumb-index precision pinch of the right (or left) hand: the pads face each other and touch (centres
# 2.37 mm apart, normals 17.7 deg from opposite, so their edges overlap about 2 mm: a squeeze target), and only
# the thumb's and the index's tips are in contact; the middle, ring and little fingers are straight and spread.
# Designed by sata.robot.pinch.design_pinch(0.0) (scripts/design_pinch_pose.py); tests check it in MuJoCo.
# A starting point for grasps, in rad.
PINCH_POSE: dict[str, float] = {
    "thumb_cmc_abd": 0.471, "thumb_cmc_flex": 0.228, "thumb_cmc_rot": -0.300, "thumb_mcp": -0.187,
    "thumb_ip": -0.150, "index_mcp_abd": 0.205, "index_mcp_flex": 0.447, "index_pip": 1.302,
    "index_dip": 1.017, "middle_mcp_abd": 0.150, "middle_mcp_flex": 0.000, "middle_pip": 0.000,
    "middle_dip": 0.000, "ring_mcp_abd": 0.250, "ring_mcp_flex": 0.000, "ring_pip": 0.000,
    "ring_dip": 0.000, "little_cmc": 0.000, "little_mcp_abd": 0.350, "little_mcp_flex": 0.000,
    "little_pip": 0.000, "little_dip": 0.000,
}  # fmt: skip


@dataclass(frozen=True)
class RobotNames:
    """The names a configuration of the packaged robot is driven by."""

    joints: tuple[str, ...]  # the order of observation.state and of the action
    sensors: tuple[str, ...]  # tactile sensor links
    bases: tuple[str, ...]  # each sensor's hand frame


def robot_names(configuration: str = "right") -> RobotNames:
    """'right' / 'left' (one arm + hand) or 'bimanual' (left_ then right_, ten sensors each on its own palm)."""
    if configuration in ("right", "left"):
        prefixes = ("",)
    elif configuration == "bimanual":
        prefixes = ("left_", "right_")
    else:
        raise ValueError(f"unknown robot configuration {configuration!r}; known: 'right', 'left', 'bimanual'")
    return RobotNames(
        joints=tuple(j for p in prefixes for j in prefixed(ROBOT_JOINTS, p)),
        sensors=tuple(s for p in prefixes for s in prefixed(SENSOR_LINKS, p)),
        bases=tuple(p + HAND_BASE_LINK for p in prefixes for _ in SENSOR_LINKS),
    )
