"""Pose features: 4x4 rigid transforms -> the vectors that SaTA encodes.

Paper: "Fine-grained Spatial Encoding" (Fourier features of "the complete 6D pose (3D position + 3D
rotation)").

One convention for the whole project:

* A transform ``T_a_b`` (..., 4, 4) takes coordinates in frame b to frame a: ``p_a = T_a_b @ p_b``.
  Its rotation block is R = T[..., :3, :3], its translation (the origin of b in a) t = T[..., :3, 3], m.
* ``rotvec``: the rotation vector (axis-angle) v = angle * axis with angle in [0, pi] (rad), so that
  R = exp([v]x) (Rodrigues). At angle = pi the axis sign is ambiguous; the round trip R -> v -> R is
  exact, v -> R -> v only below pi.
* ``rot6d``: the continuous 6D representation of Zhou et al. (CVPR 2019): the first two COLUMNS of R,
  (R00, R10, R20, R01, R11, R21); decoded by Gram-Schmidt. (pytorch3d's ``matrix_to_rotation_6d``
  takes rows instead; we follow the paper.)
* Pose features: ``[t_m (3), rotation (3 for rotvec, 6 for rot6d)]``.
"""

from __future__ import annotations

import torch
from torch import Tensor

ROTATION_DIMS = {"rotvec": 3, "rot6d": 6}
"""Width of each rotation representation."""


def _check_rotation(rotation: str) -> None:
    if rotation not in ROTATION_DIMS:
        raise ValueError(f"unknown rotation representation {rotation!r}; known: {sorted(ROTATION_DIMS)}")


def pose_feature_dim(rotation: str = "rotvec") -> int:
    """Width of ``pose_features``: 3 + 3 (rotvec) or 3 + 6 (rot6d)."""
    _check_rotation(rotation)
    return 3 + ROTATION_DIMS[rotation]


def _norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last dim, floored at 1e-15 so that its gradient stays finite at zero.

    (x * x).sum().sqrt() is much faster than torch.linalg.vector_norm on small trailing dims on a CPU.
    """
    return (v * v).sum(-1).clamp_min(1e-30).sqrt()


def _skew(v: Tensor) -> Tensor:
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).unflatten(-1, (3, 3))  # (..., 3, 3)


def rotvec_to_matrix(v: Tensor) -> Tensor:
    """Rodrigues: (..., 3) rotation vectors (rad) -> (..., 3, 3), with Taylor series near zero."""
    theta2 = (v * v).sum(-1, keepdim=True)  # (..., 1)
    small = theta2 < 1e-8
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    # a = sin(t)/t, b = (1 - cos(t))/t^2; series to fourth order below 1e-4 rad.
    a = torch.where(small, 1 - theta2 / 6 + theta2 * theta2 / 120, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2 * theta2 / 720, (1 - torch.cos(theta)) / safe2)
    K = _skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(K.shape)
    return eye + a.unsqueeze(-1) * K + b.unsqueeze(-1) * (K @ K)


def matrix_to_rotvec(R: Tensor) -> Tensor:
    """(..., 3, 3) rotations -> (..., 3) rotation vectors with angle in [0, pi] (rad).

    The SO(3) log map in closed form, with two branches chosen per element: away from pi the axis
    comes from the antisymmetric part (R - R^T) / 2 = sin(angle) [n]x, with a series for
    angle / sin(angle) near zero; near pi, where that part vanishes, from the symmetric part
    (R + R^T) / 2 - cos(angle) I = (1 - cos(angle)) n n^T, its sign taken from the antisymmetric part.
    Both branches are computed with safe denominators, so gradients are finite everywhere.
    """
    anti = (R - R.transpose(-1, -2)).flatten(-2)  # (..., 9)
    axial = anti.index_select(-1, _AXIAL.to(anti.device))  # (..., 3) = (r21 - r12, r02 - r20, r10 - r01) = 2 sin n
    cos = ((R.diagonal(0, -2, -1).sum(-1) - 1.0) * 0.5).clamp(-1.0, 1.0)
    sin = 0.5 * _norm(axial)  # floored at 5e-16, so angle / sin stays finite
    angle = torch.atan2(sin, cos)  # (...,) in [0, pi]
    # Regular branch: v = angle / (2 sin) * axial, with angle / sin = 1 + angle^2 / 6 + ... near 0.
    ratio = torch.where(angle < 1e-4, 1.0 + angle * angle / 6.0, angle / sin)
    v = (0.5 * ratio).unsqueeze(-1) * axial
    # Near pi: R + R^T - 2 cos I = 2 (1 - cos) n n^T; its column with the largest diagonal entry (the
    # largest |n_j|) is the best conditioned multiple of n. The sign comes from the antisymmetric part.
    # (Comparisons instead of argmax/gather: those are slow on small trailing dims on a CPU.)
    sym = R + R.transpose(-1, -2) - (2.0 * cos)[..., None, None] * _EYE3.to(R)
    d0, d1, d2 = sym.diagonal(0, -2, -1).unbind(-1)
    use0 = ((d0 >= d1) & (d0 >= d2)).unsqueeze(-1)
    use1 = (d1 >= d2).unsqueeze(-1)
    n = torch.where(use0, sym[..., 0], torch.where(use1, sym[..., 1], sym[..., 2]))  # rows = columns (symmetric)
    n = n * (angle / _norm(n)).unsqueeze(-1)  # length: the angle
    n = torch.where((n * axial).sum(-1, keepdim=True) < 0, -n, n)
    return torch.where((cos < -0.9).unsqueeze(-1), n, v)


_AXIAL = torch.tensor([7, 2, 3])  # flat indices of (2, 1), (0, 2), (1, 0) in a 3x3 matrix
_EYE3 = torch.eye(3)


def matrix_to_rot6d(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns of R, column after column."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)  # (..., 6)


def rot6d_to_matrix(d6: Tensor) -> Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (Zhou et al. 2019)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)  # (..., 3, 3), columns b1 b2 b3


def pose_features(T: Tensor, rotation: str = "rotvec") -> Tensor:
    """(..., 4, 4) transforms -> (..., 3 + r): position (m) then the rotation representation."""
    _check_rotation(rotation)
    t = T[..., :3, 3]
    R = T[..., :3, :3]
    rot = matrix_to_rotvec(R) if rotation == "rotvec" else matrix_to_rot6d(R)
    return torch.cat([t, rot], dim=-1)  # (..., 6) or (..., 9)


def pose_from_features(x: Tensor, rotation: str = "rotvec") -> Tensor:
    """Inverse of ``pose_features``: (..., 3 + r) -> (..., 4, 4)."""
    dim = pose_feature_dim(rotation)
    if x.shape[-1] != dim:
        raise ValueError(f"{rotation} pose features have width {dim}, got shape {tuple(x.shape)}")
    R = rotvec_to_matrix(x[..., 3:]) if rotation == "rotvec" else rot6d_to_matrix(x[..., 3:])
    T = torch.zeros(*x.shape[:-1], 4, 4, dtype=x.dtype, device=x.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = x[..., :3]
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: Tensor) -> Tensor:
    """Inverse of rigid transforms (..., 4, 4): [R t; 0 1]^-1 = [R^T, -R^T t; 0 1]."""
    R_inv = T[..., :3, :3].transpose(-1, -2)
    t_inv = -(R_inv @ T[..., :3, 3:4])  # (..., 3, 1)
    top = torch.cat([R_inv, t_inv], dim=-1)  # (..., 3, 4)
    bottom = torch.zeros_like(T[..., 3:4, :])
    bottom[..., 3] = 1.0
    return torch.cat([top, bottom], dim=-2)  # (..., 4, 4)
