"""Align: forward kinematics from a URDF gives every tactile sensor's pose in the hand frame.

Paper: "Spatially-Anchored Tactile Representation" (choice of spatial reference frame) and the
world-frame ablation. The rotation conventions are stated in ``sata.kinematics.pose``.
"""

from sata.kinematics.pose import (
    ROTATION_DIMS,
    invert_transform,
    matrix_to_rot6d,
    matrix_to_rotvec,
    pose_feature_dim,
    pose_features,
    pose_from_features,
    rot6d_to_matrix,
    rotvec_to_matrix,
)
from sata.kinematics.sensor_kinematics import SensorKinematics, SensorPoses
from sata.kinematics.urdf import URDFError, read_urdf_tree

__all__ = [
    "ROTATION_DIMS",
    "SensorKinematics",
    "SensorPoses",
    "URDFError",
    "invert_transform",
    "matrix_to_rot6d",
    "matrix_to_rotvec",
    "pose_feature_dim",
    "pose_features",
    "pose_from_features",
    "read_urdf_tree",
    "rot6d_to_matrix",
    "rotvec_to_matrix",
]
