"""The packaged hand: its files, its frame conventions and its mirror, checked in MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sata.kinematics import SensorKinematics, read_urdf_tree
from sata.robot import (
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
)
from sata.robot.assets_io import stale_assets
from sata.robot.description import DEFAULT_BIMANUAL_BASES, rpy_to_matrix
from sata.robot.mujoco_reference import load_mujoco_model, mujoco_sensor_poses
from sata_test_utils import random_q


def test_packaged_urdf_files_are_what_the_generator_writes():
    assert stale_assets() == [], "run `sata urdf write-assets` and commit the result"


@pytest.mark.parametrize("side", ["right", "left"])
def test_hand_has_22_dof_five_tactile_links_and_primitive_geometry(side):
    tree = read_urdf_tree(hand_urdf_path(side))
    assert FINGERS == ("thumb", "index", "middle", "ring", "little")
    assert len(HAND_JOINTS) == 22 and len(ARM_JOINTS) == 6
    assert set(tree.movable_joints) == set(ROBOT_JOINTS)
    for s in SENSOR_LINKS:
        assert tree.parent_joint(s).kind == "fixed"
        assert HAND_BASE_LINK in tree.ancestors(s)
    text = hand_urdf_path(side).read_text()
    assert "<mesh" not in text
    model = load_mujoco_model(hand_urdf_path(side))
    assert model.njnt == 28 and model.nu == 0
    for s in SENSOR_LINKS:  # fixed sensor links survive as MuJoCo bodies (fusestatic="false")
        assert model.body(s).id > 0


def test_bimanual_description_has_two_prefixed_copies():
    tree = read_urdf_tree(bimanual_urdf_path())
    assert tree.root == "world"
    for p in ("left_", "right_"):
        assert set(prefixed(ROBOT_JOINTS, p)) <= set(tree.movable_joints)
        assert set(prefixed(SENSOR_LINKS, p)) <= set(tree.links)
    assert len(tree.movable_joints) == 56
    # Each base sits where DEFAULT_BIMANUAL_BASES says, in MuJoCo's world.
    model = load_mujoco_model(bimanual_urdf_path())
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for side, (pos, rpy) in DEFAULT_BIMANUAL_BASES.items():
        body = data.body(f"{side}_base")
        np.testing.assert_allclose(body.xpos, pos, atol=1e-12)
        np.testing.assert_allclose(body.xmat.reshape(3, 3), rpy_to_matrix(rpy), atol=1e-12)


def mj_hand_poses(side, q_hand, sensors=SENSOR_LINKS):
    model = load_mujoco_model(hand_urdf_path(side))
    T_base, _ = mujoco_sensor_poses(model, HAND_JOINTS, q_hand, [HAND_BASE_LINK] * len(sensors), sensors)
    return T_base


def test_sensor_frames_follow_the_documented_convention():
    """At zero, each fingertip's frame (from MuJoCo) has z = the palmar normal (palm +x), x along the
    finger toward the tip, origin on the pad surface just proud of the distal phalanx."""
    T = mj_hand_poses("right", np.zeros((1, 22)))[0]  # (S, 4, 4) in the palm frame
    model = load_mujoco_model(hand_urdf_path("right"))
    for s, finger in enumerate(FINGERS):
        if finger == "thumb":
            continue  # the thumb's base is rotated; checked below against its distal link
        R = T[s, :3, :3]
        np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)  # pad normal = palm x
        np.testing.assert_allclose(R[:, 0], [0, 0, 1], atol=1e-12)  # rows run toward the fingertip
        np.testing.assert_allclose(np.cross(R[:, 2], R[:, 0]), R[:, 1], atol=1e-12)  # y = z cross x
        # The origin is on the pad surface: the pad box (a child geom of the sensor body) lies at z < 0.
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(f"{finger}_tactile").id]
        for g in geoms:
            half_z = model.geom_size[g][2]
            np.testing.assert_allclose(model.geom_pos[g][2] + half_z, 0.0, atol=1e-12)
    # For every finger, the pad normal is the distal link's +x in any configuration.
    kin = SensorKinematics.from_urdf(
        hand_urdf_path(), HAND_JOINTS, [f"{f}_distal" for f in FINGERS], SENSOR_LINKS, dtype=torch.float64
    )
    T_distal = kin(torch.from_numpy(random_q(kin, 10, seed=0))).T_base_sensor.numpy()
    np.testing.assert_allclose(
        T_distal[..., :3, 2], np.broadcast_to([1.0, 0, 0], T_distal[..., :3, 2].shape), atol=1e-12
    )


def test_left_hand_is_the_mirror_image_of_the_right():
    """Same joint values: p_left = M p_right and R_left = M R_right M, M = diag(1, -1, 1) (MuJoCo poses)."""
    kin = SensorKinematics.from_urdf(hand_urdf_path("right"), HAND_JOINTS, HAND_BASE_LINK, SENSOR_LINKS)
    q = random_q(kin, 20, seed=11)
    right, left = mj_hand_poses("right", q), mj_hand_poses("left", q)
    M = np.diag([1.0, -1.0, 1.0])
    np.testing.assert_allclose(left[..., :3, 3], right[..., :3, 3] @ M, atol=1e-12)
    np.testing.assert_allclose(left[..., :3, :3], M @ right[..., :3, :3] @ M, atol=1e-12)
    # The thumb is on +y of the right palm and on -y of the left palm.
    assert right[0, 0, 1, 3] > 0 > left[0, 0, 1, 3]
    for r, l in zip(
        read_urdf_tree(hand_urdf_path("right")).joints, read_urdf_tree(hand_urdf_path("left")).joints, strict=True
    ):
        assert (r.name, r.lower, r.upper) == (l.name, l.lower, l.upper)


def test_bimanual_hand_frames_equal_the_single_hand_files():
    kin = SensorKinematics.from_urdf(hand_urdf_path("right"), HAND_JOINTS, HAND_BASE_LINK, SENSOR_LINKS)
    q = random_q(kin, 5, seed=12)
    model = load_mujoco_model(bimanual_urdf_path())
    for side in ("left", "right"):
        p = f"{side}_"
        T_bi, _ = mujoco_sensor_poses(
            model, prefixed(HAND_JOINTS, p), q, [p + HAND_BASE_LINK] * 5, prefixed(SENSOR_LINKS, p)
        )
        np.testing.assert_allclose(T_bi, mj_hand_poses(side, q), atol=1e-12)


def test_pinch_pose_brings_thumb_and_index_pads_face_to_face():
    q = np.array([[PINCH_POSE[j] for j in HAND_JOINTS]])
    T = mj_hand_poses("right", q, ["thumb_tactile", "index_tactile"])[0]
    gap_m = np.linalg.norm(T[0, :3, 3] - T[1, :3, 3])
    angle_from_opposite = np.degrees(np.arccos(-T[0, :3, 2] @ T[1, :3, 2]))
    assert gap_m < 3e-3 and angle_from_opposite < 20.0
    lo_hi = {j.name: (j.lower, j.upper) for j in read_urdf_tree(hand_urdf_path()).joints}
    assert all(lo_hi[j][0] <= v <= lo_hi[j][1] for j, v in PINCH_POSE.items())


def test_segment_distance_hand_computed():
    from sata.robot.pinch import _segment_distance

    p = torch.tensor
    # Skew segments: x-axis segment at z=0 and a y-direction segment at x=0.5, z=1 -> distance 1.
    d = _segment_distance(p([[0.0, 0, 0]]), p([[1.0, 0, 0]]), p([[0.5, -1, 1]]), p([[0.5, 1, 1]]))
    torch.testing.assert_close(d, p([1.0]))
    # Parallel, end to end along x with a 2-unit gap between the ends; and crossing segments: 0.
    d = _segment_distance(p([[0.0, 0, 0], [0.0, 0, 0]]), p([[1.0, 0, 0], [2.0, 0, 0]]),
                          p([[3.0, 0, 0], [1.0, -1, 0]]), p([[4.0, 0, 0], [1.0, 1, 0]]))  # fmt: skip
    torch.testing.assert_close(d, p([2.0, 0.0]))


def test_robot_names_of_each_configuration():
    from sata.robot import robot_names

    right, bi = robot_names("right"), robot_names("bimanual")
    assert right.joints == ROBOT_JOINTS and right.sensors == SENSOR_LINKS and set(right.bases) == {"palm"}
    assert len(bi.joints) == 56 and bi.sensors[0] == "left_thumb_tactile" and bi.bases[-1] == "right_palm"
    with pytest.raises(ValueError, match=r"unknown robot configuration 'tri'; known: 'right', 'left', 'bimanual'"):
        robot_names("tri")
