"""Forward kinematics against MuJoCo's own body poses (xpos, xmat) of the same URDF.

MuJoCo is the independent reference: it parses the URDF itself and composes the transforms in C.
Float64, at least 100 random configurations within limits, tolerance 1e-6 m and 1e-6 rad (the
observed error is about 1e-15).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sata.kinematics import SensorKinematics
from sata.kinematics.sensor_kinematics import BACKENDS
from sata.robot import (
    ARM_JOINTS,
    HAND_BASE_LINK,
    HAND_JOINTS,
    ROBOT_JOINTS,
    SENSOR_LINKS,
    bimanual_urdf_path,
    hand_urdf_path,
    robot_names,
)
from sata.robot.mujoco_reference import load_mujoco_model, mujoco_sensor_poses, rotation_error_rad
from sata_test_utils import random_q

TOL_M = 1e-6
TOL_RAD = 1e-6
N_CONFIGS = 100


def assert_matches_mujoco(kin: SensorKinematics, urdf, q: np.ndarray) -> None:
    model = load_mujoco_model(urdf)
    mj_base, mj_world = mujoco_sensor_poses(model, kin.joint_names, q, kin.base_links, kin.sensor_links)
    out = kin(torch.from_numpy(q))
    for ours, ref in ((out.T_base_sensor, mj_base), (out.T_world_sensor, mj_world)):
        ours = ours.detach().numpy()
        assert ours.shape == ref.shape
        pos_err = np.abs(ours[..., :3, 3] - ref[..., :3, 3]).max()
        rot_err = rotation_error_rad(ours[..., :3, :3], ref[..., :3, :3]).max()
        assert pos_err < TOL_M, f"position error {pos_err} m"
        assert rot_err < TOL_RAD, f"rotation error {rot_err} rad"
        np.testing.assert_allclose(ours[..., 3, :], ref[..., 3, :], atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("side", ["right", "left"])
def test_packaged_hand_matches_mujoco(side, backend):
    urdf = hand_urdf_path(side)
    kin = SensorKinematics.from_urdf(
        urdf, ROBOT_JOINTS, HAND_BASE_LINK, SENSOR_LINKS, dtype=torch.float64, backend=backend
    )
    assert_matches_mujoco(kin, urdf, random_q(kin, N_CONFIGS, seed=1))


@pytest.mark.parametrize("backend", BACKENDS)
def test_bimanual_ten_sensors_each_on_its_own_palm_match_mujoco(backend):
    urdf = bimanual_urdf_path()
    names = robot_names("bimanual")
    kin = SensorKinematics.from_urdf(
        urdf, names.joints, names.bases, names.sensors, dtype=torch.float64, backend=backend
    )
    assert kin.num_sensors == 10
    assert_matches_mujoco(kin, urdf, random_q(kin, N_CONFIGS, seed=2))


def test_other_base_links_match_mujoco():
    """Sensors relative to a finger's own link, and a state vector that carries only some joints."""
    urdf = hand_urdf_path("right")
    joints = ["index_pip", "index_dip", "thumb_mcp", "thumb_ip"]
    kin = SensorKinematics.from_urdf(
        urdf, joints, ["index_proximal", "thumb_metacarpal"], ["index_tactile", "thumb_tactile"], dtype=torch.float64
    )
    assert set(kin.held_joints) == set(ROBOT_JOINTS) - set(joints)
    assert_matches_mujoco(kin, urdf, random_q(kin, N_CONFIGS, seed=3))


# A second robot, structured unlike ours: three fingers of 2, 3 and 1 joints (one prismatic, one
# continuous), non-normalised and oblique joint axes, rotated joint origins on all three angles, a
# chain of fixed links between the palm and a finger, sensors at different depths, and a 2-DoF wrist.
OTHER_URDF = """<?xml version="1.0"?>
<robot name="tri_gripper">
  <mujoco><compiler discardvisual="false" fusestatic="false" balanceinertia="true"/></mujoco>
  {links}
  <joint name="wrist_lift" type="prismatic"><parent link="mount"/><child link="lift"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.1 0.2 0.3"/><axis xyz="0 0 2"/>
    <limit lower="-0.1" upper="0.25" effort="10" velocity="1"/></joint>
  <joint name="wrist_twist" type="continuous"><parent link="lift"/><child link="hand"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="0.3 -0.4 1.2"/></joint>
  <joint name="spacer_a" type="fixed"><parent link="hand"/><child link="spacer1"/>
    <origin xyz="0.02 0.01 0.03" rpy="0.7 -0.3 1.1"/></joint>
  <joint name="spacer_b" type="fixed"><parent link="spacer1"/><child link="spacer2"/>
    <origin xyz="0.0 0.015 0.01" rpy="-0.4 0.5 0.2"/></joint>
  <joint name="a_base" type="revolute"><parent link="spacer2"/><child link="a1"/>
    <origin xyz="0.01 0 0.02" rpy="0.2 0.1 -0.3"/><axis xyz="1 1 0"/>
    <limit lower="-1.2" upper="0.8" effort="1" velocity="1"/></joint>
  <joint name="a_tip" type="revolute"><parent link="a1"/><child link="a2"/>
    <origin xyz="0 0.04 0.01" rpy="0 0.3 0"/><axis xyz="0 0 -1"/>
    <limit lower="-0.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="a_sensor_mount" type="fixed"><parent link="a2"/><child link="a_pad"/>
    <origin xyz="0.005 0.03 0" rpy="1.5707963267948966 0 0.25"/></joint>
  <joint name="b_slide" type="prismatic"><parent link="hand"/><child link="b1"/>
    <origin xyz="-0.03 0 0.04" rpy="0 0 2.5"/><axis xyz="0.6 0.8 0"/>
    <limit lower="-0.02" upper="0.03" effort="1" velocity="1"/></joint>
  <joint name="b_mid" type="revolute"><parent link="b1"/><child link="b2"/>
    <origin xyz="0 0 0.035" rpy="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="1" velocity="1"/></joint>
  <joint name="b_end" type="revolute"><parent link="b2"/><child link="b3"/>
    <origin xyz="0 0.01 0.03" rpy="0 0 -0.6"/><axis xyz="-1 0.2 0.1"/>
    <limit lower="-0.3" upper="2.6" effort="1" velocity="1"/></joint>
  <joint name="b_sensor_mount" type="fixed"><parent link="b3"/><child link="b_pad"/>
    <origin xyz="0 0 0.02" rpy="3.0 -1.2 0.4"/></joint>
  <joint name="c_only" type="revolute"><parent link="hand"/><child link="c1"/>
    <origin xyz="0 0.04 0.02" rpy="-1.0 0 0"/><axis xyz="0 0.5 -0.5"/>
    <limit lower="-3.0" upper="3.0" effort="1" velocity="1"/></joint>
  <joint name="c_sensor_mount" type="fixed"><parent link="c1"/><child link="c_pad"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/></joint>
</robot>
"""
OTHER_LINKS = [
    "mount",
    "lift",
    "hand",
    "spacer1",
    "spacer2",
    "a1",
    "a2",
    "a_pad",
    "b1",
    "b2",
    "b3",
    "b_pad",
    "c1",
    "c_pad",
]
OTHER_JOINTS = ["b_mid", "a_tip", "wrist_twist", "c_only", "a_base", "b_end", "wrist_lift", "b_slide"]
OTHER_SENSORS = ["b_pad", "a_pad", "c_pad"]


def write_other_urdf(tmp_path) -> str:
    inertial = (
        '<inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>'
    )
    links = "\n  ".join(f'<link name="{n}">{inertial}</link>' for n in OTHER_LINKS)
    path = tmp_path / "tri_gripper.urdf"
    path.write_text(OTHER_URDF.format(links=links))
    return str(path)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_differently_structured_robot_matches_mujoco(tmp_path, backend):
    urdf = write_other_urdf(tmp_path)
    kin = SensorKinematics.from_urdf(urdf, OTHER_JOINTS, "hand", OTHER_SENSORS, dtype=torch.float64, backend=backend)
    assert_matches_mujoco(kin, urdf, random_q(kin, N_CONFIGS, seed=4))


def test_hand_frame_is_invariant_to_the_arm_and_world_frame_is_not():
    kin = SensorKinematics.from_urdf(hand_urdf_path(), ROBOT_JOINTS, HAND_BASE_LINK, SENSOR_LINKS, dtype=torch.float64)
    q = torch.from_numpy(random_q(kin, 50, seed=5))
    q_arm_moved = q.clone()
    arm = [ROBOT_JOINTS.index(j) for j in ARM_JOINTS]
    q_arm_moved[:, arm] = torch.from_numpy(random_q(kin, 50, seed=6))[:, arm]
    a, b = kin(q), kin(q_arm_moved)
    assert (a.T_base_sensor - b.T_base_sensor).abs().max() < 1e-9
    world_change = (a.T_world_sensor - b.T_world_sensor)[..., :3, 3].norm(dim=-1)  # (B, S) in m
    assert world_change.min() > 1e-3


def test_world_placement_of_the_root():
    kin = SensorKinematics.from_urdf(hand_urdf_path(), ROBOT_JOINTS, HAND_BASE_LINK, SENSOR_LINKS, dtype=torch.float64)
    q = torch.from_numpy(random_q(kin, 4, seed=7))
    c, s = np.cos(0.7), np.sin(0.7)
    W = torch.tensor([[c, -s, 0, 0.3], [s, c, 0, -0.1], [0, 0, 1, 0.8], [0, 0, 0, 1]], dtype=torch.float64)
    plain, placed = kin(q), kin(q, T_world_root=W)
    torch.testing.assert_close(placed.T_world_sensor, W @ plain.T_world_sensor, rtol=0, atol=1e-12)
    torch.testing.assert_close(placed.T_base_sensor, plain.T_base_sensor, rtol=0, atol=0)
    per_sample = torch.stack([W, torch.eye(4, dtype=torch.float64), W, W])  # (B, 4, 4)
    placed_b = kin(q, T_world_root=per_sample)
    torch.testing.assert_close(placed_b.T_world_sensor[1], plain.T_world_sensor[1], rtol=0, atol=1e-12)


def test_float32_and_dtype_round_trip_keep_float64_exact():
    urdf = hand_urdf_path()
    kin = SensorKinematics.from_urdf(urdf, HAND_JOINTS, HAND_BASE_LINK, SENSOR_LINKS)
    q = random_q(kin, 20, seed=8)
    out32 = kin(torch.from_numpy(q).float())
    assert out32.T_base_sensor.dtype == torch.float32
    kin64 = kin.double()
    assert kin64(torch.from_numpy(q)).T_base_sensor.dtype == torch.float64
    # float32 -> float64 must not keep float32-rounded constants: compare with MuJoCo at 1e-12.
    model = load_mujoco_model(urdf)
    ref, _ = mujoco_sensor_poses(model, kin.joint_names, q, kin.base_links, kin.sensor_links)
    assert np.abs(kin64(torch.from_numpy(q)).T_base_sensor.numpy() - ref).max() < 1e-12
    assert np.abs(out32.T_base_sensor.numpy() - ref).max() < 1e-5
    assert kin.state_dict() == {}  # nothing to save: the module is a function of the URDF


def test_leading_batch_dims_are_kept():
    kin = SensorKinematics.from_urdf(hand_urdf_path(), HAND_JOINTS, HAND_BASE_LINK, SENSOR_LINKS)
    q = torch.from_numpy(random_q(kin, 6, seed=9)).float().reshape(2, 3, -1)  # (B, T, J): a state history
    out = kin(q)
    assert out.T_base_sensor.shape == (2, 3, 5, 4, 4)
    assert out["T_world_sensor"].shape == (2, 3, 5, 4, 4)
    flat = kin(q.reshape(6, -1))
    torch.testing.assert_close(out.T_base_sensor.reshape(6, 5, 4, 4), flat.T_base_sensor)
