"""Gradients through the kinematics, and the errors a user sees for bad input."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from sata.kinematics import SensorKinematics, URDFError, pose_features
from sata.kinematics.sensor_kinematics import BACKENDS
from sata.nn import FourierPoseEncoding
from sata.robot import ARM_JOINTS, HAND_BASE_LINK, HAND_JOINTS, ROBOT_JOINTS, SENSOR_LINKS, hand_urdf_path
from sata_test_utils import random_q


def hand(dtype=torch.float64, backend="paths", joints=ROBOT_JOINTS):
    return SensorKinematics.from_urdf(
        hand_urdf_path(), joints, HAND_BASE_LINK, SENSOR_LINKS, dtype=dtype, backend=backend
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_gradients_reach_the_joint_angles(backend):
    kin = hand(backend=backend)
    q = torch.from_numpy(random_q(kin, 3, seed=0)).requires_grad_()
    enc = FourierPoseEncoding(num_bands=4).double()
    enc(pose_features(kin(q).T_base_sensor)).square().sum().backward()
    g = q.grad.abs().sum(0)  # (J,)
    hand_idx = [ROBOT_JOINTS.index(j) for j in HAND_JOINTS]
    arm_idx = [ROBOT_JOINTS.index(j) for j in ARM_JOINTS]
    assert (g[hand_idx] > 0).all(), "every hand joint moves some sensor in the hand frame"
    # No arm joint moves a sensor in the hand frame (exactly 0 for "paths", rounding for the whole-tree FK).
    assert (g[arm_idx] <= 1e-10 * g[hand_idx].max()).all()


def test_gradients_match_finite_differences_for_both_frames():
    kin = hand(joints=HAND_JOINTS + ARM_JOINTS[:3])
    q = torch.from_numpy(random_q(kin, 2, seed=1)).requires_grad_()

    def f(q):
        out = kin(q)
        return torch.cat([pose_features(out.T_base_sensor).flatten(), out.T_world_sensor.flatten()])

    assert torch.autograd.gradcheck(f, (q,))


def test_backends_agree_on_values_and_gradients():
    q = torch.from_numpy(random_q(hand(), 8, seed=2))
    grads = []
    for backend in BACKENDS:
        qq = q.clone().requires_grad_()
        out = hand(backend=backend)(qq)
        (out.T_base_sensor.sin().sum() + out.T_world_sensor.cos().sum()).backward()
        grads.append((out.T_base_sensor.detach(), out.T_world_sensor.detach(), qq.grad))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


# ---------------------------------------------------------------------------------------------- errors


def test_unknown_sensor_link_lists_the_links():
    with pytest.raises(ValueError) as e:
        SensorKinematics.from_urdf(hand_urdf_path(), ROBOT_JOINTS, HAND_BASE_LINK, ["index_tactle"])
    msg = str(e.value)
    assert "index_tactle" in msg and "sata_hand_right.urdf" in msg
    assert "index_tactile" in msg and "palm" in msg and "thumb_distal" in msg  # the links are listed


def test_unknown_base_link_lists_the_links():
    with pytest.raises(ValueError, match=r"unknown base link 'hand'.*links are: base, arm_x_link"):
        SensorKinematics.from_urdf(hand_urdf_path(), ROBOT_JOINTS, "hand", SENSOR_LINKS)


def test_unknown_joint_lists_the_joints():
    with pytest.raises(ValueError) as e:
        SensorKinematics.from_urdf(hand_urdf_path(), [*HAND_JOINTS, "gripper"], HAND_BASE_LINK, SENSOR_LINKS)
    msg = str(e.value)
    assert "'gripper'" in msg and "arm_x" in msg and "little_dip" in msg


def test_fixed_joint_is_rejected():
    with pytest.raises(ValueError, match=r"joint 'index_tactile_mount' .* is fixed"):
        SensorKinematics.from_urdf(
            hand_urdf_path(), [*HAND_JOINTS, "index_tactile_mount"], HAND_BASE_LINK, SENSOR_LINKS
        )


def test_missing_joint_between_base_and_sensor_is_named():
    joints = [j for j in HAND_JOINTS if j != "index_pip"]
    with pytest.raises(ValueError, match=r"joint 'index_pip' moves sensor 'index_tactile' relative to base link"):
        SensorKinematics.from_urdf(hand_urdf_path(), joints, HAND_BASE_LINK, SENSOR_LINKS)
    # Allowed once the user says where it is held.
    kin = SensorKinematics.from_urdf(
        hand_urdf_path(), joints, HAND_BASE_LINK, SENSOR_LINKS, joint_defaults={"index_pip": 0.4}
    )
    assert kin.num_joints == 21


def test_wrong_joint_vector_width_gives_the_expected_width_and_order():
    kin = hand(joints=HAND_JOINTS)
    with pytest.raises(ValueError) as e:
        kin(torch.zeros(4, 28, dtype=torch.float64))
    msg = str(e.value)
    assert "width 22" in msg and "(4, 28)" in msg and "'thumb_cmc_abd', 'thumb_cmc_flex'" in msg


def test_numpy_and_list_joint_vectors_work_like_tensors():
    import numpy as np

    kin = hand(joints=HAND_JOINTS)
    q = np.random.default_rng(0).uniform(-0.3, 0.3, (3, 22))
    want = kin(torch.from_numpy(q)).T_base_sensor
    for given in (q, q.tolist()):
        torch.testing.assert_close(kin(given).T_base_sensor, want, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"width 22 .*got shape \(4, 28\)"):  # the tensor's message
        kin(np.zeros((4, 28)))
    with pytest.raises(TypeError, match=r"q must be joint positions .*got list"):
        kin([["a"] * 22])


def test_an_integer_joint_name_is_told_to_be_a_string():
    """LEAP Hand's joints are named "0" ... "15"; 0 is not "0"."""
    from pathlib import Path

    urdf = Path(__file__).parent / "fixtures" / "leap_like_hand.urdf"
    with pytest.raises(TypeError, match=r"joint_names\[1\] is 3 \(int\); expected a URDF name as a string, e\.g\. '3'"):
        SensorKinematics.from_urdf(urdf, ["1", 3], "palm_lower", ["index_tip_head"])
    assert SensorKinematics.from_urdf(urdf, ["1", "3"], "palm_lower", ["index_tip_head"]).num_joints == 2


def test_sensor_not_below_its_base_names_the_file_and_links():
    with pytest.raises(URDFError) as e:
        SensorKinematics.from_urdf(hand_urdf_path(), ROBOT_JOINTS, "index_distal", ["thumb_tactile"])
    msg = str(e.value)
    assert "sata_hand_right.urdf" in msg and "'index_distal'" in msg and "'thumb_tactile'" in msg
    assert "thumb_distal <- " in msg  # the path it does hang from


def test_urdf_that_does_not_parse_names_the_file(tmp_path):
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(URDFError, match=re.escape(str(bad)) + r": not valid XML"):
        SensorKinematics.from_urdf(bad, [], "a", ["a"])


def test_joint_to_a_missing_link_names_the_file_and_the_link(tmp_path):
    bad = tmp_path / "missing_link.urdf"
    bad.write_text("""<robot name="x"><link name="a"/><link name="b"/>
      <joint name="j" type="revolute"><parent link="a"/><child link="c"/>
      <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""")
    with pytest.raises(URDFError, match=r"missing_link\.urdf: joint 'j' names child link 'c', which is not defined"):
        SensorKinematics.from_urdf(bad, ["j"], "a", ["b"])


def test_disconnected_links_and_bad_numbers_are_named(tmp_path):
    two_roots = tmp_path / "two_roots.urdf"
    two_roots.write_text('<robot name="x"><link name="a"/><link name="b"/></robot>')
    with pytest.raises(URDFError, match=r"expected one root link, found 2: a, b"):
        SensorKinematics.from_urdf(two_roots, [], "a", ["b"])
    bad_axis = tmp_path / "bad_axis.urdf"
    bad_axis.write_text("""<robot name="x"><link name="a"/><link name="b"/>
      <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 1"/>
      <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""")
    with pytest.raises(URDFError, match=r"joint 'j' has xyz='0 1'; expected 3 finite numbers"):
        SensorKinematics.from_urdf(bad_axis, ["j"], "a", ["b"])


def test_missing_file_and_other_mistakes():
    with pytest.raises(FileNotFoundError, match=r"nowhere\.urdf"):
        SensorKinematics.from_urdf("nowhere.urdf", [], "a", ["b"])
    with pytest.raises(ValueError, match="repeats"):
        SensorKinematics.from_urdf(hand_urdf_path(), HAND_JOINTS, HAND_BASE_LINK, ["index_tactile"] * 2)
    with pytest.raises(ValueError, match=r"base_link gives 2 links for 5 sensors"):
        SensorKinematics.from_urdf(hand_urdf_path(), HAND_JOINTS, ["palm", "palm"], SENSOR_LINKS)
    with pytest.raises(ValueError, match=r"unknown kinematics backend 'fast'; known: paths, pytorch_kinematics"):
        SensorKinematics.from_urdf(hand_urdf_path(), HAND_JOINTS, HAND_BASE_LINK, SENSOR_LINKS, backend="fast")
    with pytest.raises(KeyError, match="known"):
        hand()(torch.zeros(1, 28, dtype=torch.float64))["T_hand_sensor"]


def test_float32_module_accepts_float64_input():
    kin = hand(dtype=torch.float32)
    out = kin(torch.from_numpy(np.zeros((2, 28))))
    assert out.T_base_sensor.dtype == torch.float32
