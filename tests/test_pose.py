"""Rotation conversions and pose features, against scipy and hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sata.kinematics import (
    invert_transform,
    matrix_to_rot6d,
    matrix_to_rotvec,
    pose_feature_dim,
    pose_features,
    pose_from_features,
    rot6d_to_matrix,
    rotvec_to_matrix,
)


def hard_rotations(n_random: int = 2000) -> Rotation:
    """Random rotations plus the hard cases: angles within 1e-12..1e-1 of 0 and of pi, and exactly pi."""
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(600, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [10 ** rng.uniform(-12, -1, 200), np.pi - 10 ** rng.uniform(-12, -1, 200), np.full(200, np.pi)]
    )
    special = Rotation.from_rotvec(axes * angles[:, None])
    # Half turns about coordinate axes and about axes with zero components (sign pitfalls).
    simple = Rotation.from_rotvec(
        np.pi
        * np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, -1, 0], [0, 1, -1], [1, 0, 1], [-1, 0, 1]])
        / np.array([[1], [1], [1], [2**0.5], [2**0.5], [2**0.5], [2**0.5]])
    )
    return Rotation.concatenate([Rotation.random(n_random, random_state=1), special, simple, Rotation.identity(1)])


def test_rotvec_matches_scipy_and_round_trips():
    rots = hard_rotations()
    R = torch.from_numpy(rots.as_matrix())
    v = matrix_to_rotvec(R).numpy()
    ref = rots.as_rotvec()
    angle = np.linalg.norm(ref, axis=1)
    assert np.all(np.linalg.norm(v, axis=1) <= np.pi + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), angle, atol=1e-12)
    below_pi = angle < np.pi - 1e-6  # at pi, v and -v are the same rotation
    np.testing.assert_allclose(v[below_pi], ref[below_pi], atol=1e-12)
    # R -> v -> R is exact everywhere, pi included (Rodrigues checked against scipy too).
    np.testing.assert_allclose(rotvec_to_matrix(torch.from_numpy(v)).numpy(), rots.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(Rotation.from_rotvec(v).as_matrix(), rots.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(torch.from_numpy(ref)).numpy(), rots.as_matrix(), atol=1e-12)


def test_rotvec_hand_computed():
    c, s = math.cos(0.5), math.sin(0.5)
    Rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(matrix_to_rotvec(Rz), torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64))
    half_turn_x = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    v = matrix_to_rotvec(half_turn_x)
    assert torch.allclose(v.abs(), torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64))


def test_rot6d_is_the_first_two_columns_and_round_trips():
    # Hand-computed: R_z(90 deg) has columns (0, 1, 0) and (-1, 0, 0).
    Rz90 = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(
        matrix_to_rot6d(Rz90), torch.tensor([0.0, 1.0, 0.0, -1.0, 0.0, 0.0], dtype=torch.float64)
    )
    R = torch.from_numpy(hard_rotations(500).as_matrix())
    torch.testing.assert_close(rot6d_to_matrix(matrix_to_rot6d(R)), R, rtol=0, atol=1e-12)
    # Gram-Schmidt makes any non-degenerate 6D vector a rotation.
    d6 = torch.randn(100, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    M = rot6d_to_matrix(d6)
    torch.testing.assert_close(
        M @ M.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(100, 3, 3), rtol=0, atol=1e-12
    )
    assert torch.allclose(torch.linalg.det(M), torch.ones(100, dtype=torch.float64))


@pytest.mark.parametrize("rotation", ["rotvec", "rot6d"])
def test_pose_features_round_trip(rotation):
    rots = Rotation.random(200, random_state=3)
    T = np.tile(np.eye(4), (200, 1, 1))
    T[:, :3, :3] = rots.as_matrix()
    T[:, :3, 3] = np.random.default_rng(0).uniform(-0.3, 0.3, size=(200, 3))
    T = torch.from_numpy(T).reshape(10, 20, 4, 4)
    x = pose_features(T, rotation)
    assert x.shape == (10, 20, pose_feature_dim(rotation))
    torch.testing.assert_close(x[..., :3], T[..., :3, 3])  # position first, in metres
    torch.testing.assert_close(pose_from_features(x, rotation), T, rtol=0, atol=1e-12)


def test_invert_transform_matches_numpy():
    rots = Rotation.random(50, random_state=4)
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3] = rots.as_matrix()
    T[:, :3, 3] = np.random.default_rng(1).normal(size=(50, 3))
    np.testing.assert_allclose(invert_transform(torch.from_numpy(T)).numpy(), np.linalg.inv(T), atol=1e-12)


def test_rotvec_gradients_are_finite_and_correct():
    # d v / d R at the identity is the axial map: v ~ (R21 - R12, R02 - R20, R10 - R01) / 2.
    eye = torch.eye(3, dtype=torch.float64, requires_grad=True)
    matrix_to_rotvec(eye).sum().backward()
    expected = 0.5 * torch.tensor([[0, -1, 1], [1, 0, -1], [-1, 1, 0]], dtype=torch.float64)
    torch.testing.assert_close(eye.grad, expected)
    v = torch.tensor(
        [[0.3, -0.2, 0.5], [1e-6, 2e-6, 0.0], [0.0, 0.0, 3.1], [2.0, 1.0, -1.5]],
        dtype=torch.float64,
        requires_grad=True,
    )
    assert torch.autograd.gradcheck(lambda x: matrix_to_rotvec(rotvec_to_matrix(x)), (v,))
    assert torch.autograd.gradcheck(lambda x: matrix_to_rot6d(rotvec_to_matrix(x)), (v,))
    near_pi = torch.from_numpy(Rotation.from_rotvec([[0.0, math.pi, 0.0]]).as_matrix()).requires_grad_()
    matrix_to_rotvec(near_pi).sum().backward()
    assert torch.isfinite(near_pi.grad).all()


def test_unknown_rotation_is_named():
    with pytest.raises(ValueError, match=r"unknown rotation representation 'quat'.*rot6d.*rotvec"):
        pose_features(torch.eye(4), "quat")
