"""Multi-scale Fourier features of a sensor pose (NeRF-style positional encoding).

Paper: "Fine-grained Spatial Encoding": Fourier positional encoding of the complete 6D pose, whose
low frequencies capture coarse pose relationships and high frequencies fine adjustments (1 mm, 2 deg).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from sata.kinematics.pose import ROTATION_DIMS
from sata.utils.exact import ExactConstantsModule


class FourierPoseEncoding(ExactConstantsModule):
    """gamma(x) = [x~, sin(2^0 pi x~), cos(2^0 pi x~), ..., sin(2^(L-1) pi x~), cos(2^(L-1) pi x~)].

    Input: pose features (..., D) from ``sata.kinematics.pose_features``: position (m) then rotation.
    They are scaled first, x~ = [p / length_scale_m, r / pi] for ``rotvec`` (angles in rad become
    [-1, 1]) or [p / length_scale_m, r] for ``rot6d`` (already in [-1, 1]).

    Output: (..., out_dim) with out_dim = D * (2 * num_bands + include_input), D = 6 (rotvec) or
    9 (rot6d). Layout: the scaled input x~ (D values, if ``include_input``), then for each band
    k = 0..L-1 the D sines followed by the D cosines. ``num_bands=0`` with ``include_input`` gives the
    scaled raw pose (the paper's "w/o Fourier" ablation).

    With the defaults (length_scale_m=0.1, num_bands=10) the finest band has a period of
    2 * 0.1 m / 2^9 = 0.39 mm in position and 2 pi / 2^9 = 0.7 deg in rotation vector components.
    """

    def __init__(
        self,
        num_bands: int = 10,
        length_scale_m: float = 0.1,
        rotation: str = "rotvec",
        include_input: bool = True,
    ):
        super().__init__()
        if rotation not in ROTATION_DIMS:
            raise ValueError(f"unknown rotation representation {rotation!r}; known: {sorted(ROTATION_DIMS)}")
        if num_bands < 0:
            raise ValueError(f"num_bands must be >= 0, got {num_bands}")
        if not length_scale_m > 0:
            raise ValueError(f"length_scale_m must be > 0 (metres), got {length_scale_m}")
        if num_bands == 0 and not include_input:
            raise ValueError("num_bands=0 with include_input=False would encode nothing")
        self.num_bands = num_bands
        self.length_scale_m = float(length_scale_m)
        self.rotation = rotation
        self.include_input = include_input
        self.in_dim = 3 + ROTATION_DIMS[rotation]
        rot_scale = 1.0 / math.pi if rotation == "rotvec" else 1.0
        scale = torch.tensor(
            [1.0 / self.length_scale_m] * 3 + [rot_scale] * ROTATION_DIMS[rotation], dtype=torch.float64
        )
        self.register_exact_buffer("input_scale", scale)  # (D,)
        # The bands as one affine map: angle[(k, c, d)] = pi 2^k x~_d + c pi / 2, so that a single sin
        # gives the sines (c = 0) and the cosines (c = 1, sin(a + pi/2) = cos(a)) in the output's layout.
        D, L = self.in_dim, num_bands
        proj = torch.zeros(D, L, 2, D, dtype=torch.float64)
        for k in range(L):
            for c in range(2):
                proj[:, k, c, :] = torch.diag(math.pi * 2.0**k * scale)
        phase = torch.zeros(L, 2, D, dtype=torch.float64)
        phase[:, 1, :] = math.pi / 2
        self.register_exact_buffer("proj", proj.reshape(D, L * 2 * D))  # (D, 2LD)
        self.register_exact_buffer("phase", phase.reshape(L * 2 * D))  # (2LD,)

    @property
    def out_dim(self) -> int:
        return self.in_dim * (2 * self.num_bands + int(self.include_input))

    def forward(self, pose: Tensor) -> Tensor:
        """pose: (..., D) -> (..., out_dim)."""
        if pose.shape[-1] != self.in_dim:
            raise ValueError(
                f"FourierPoseEncoding({self.rotation!r}) expects pose features of width {self.in_dim}, "
                f"got shape {tuple(pose.shape)}"
            )
        flat = pose.reshape(-1, self.in_dim)  # (M, D)
        parts = [flat * self.input_scale.to(pose.dtype)] if self.include_input else []  # x~
        if self.num_bands:
            angles = torch.addmm(self.phase.to(pose.dtype), flat, self.proj.to(pose.dtype))  # (M, 2LD)
            parts.append(angles.sin())  # band by band: D sines, then D cosines
        out = torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]  # (M, out_dim)
        return out.reshape(*pose.shape[:-1], self.out_dim)  # (..., out_dim)

    def extra_repr(self) -> str:
        return (
            f"num_bands={self.num_bands}, length_scale_m={self.length_scale_m}, rotation={self.rotation!r}, "
            f"include_input={self.include_input}, out_dim={self.out_dim}"
        )
