"""Designs sata.robot.PINCH_POSE: a thumb-index precision pinch whose pads face each other and touch, with no
other part of the hand in contact. Prints the joint values to paste into sata/robot/constants.py.

    .venv/bin/python scripts/design_pinch_pose.py

Optimises, through the differentiable SensorKinematics, the pad centres' distance and the pads' normals
(opposite), with a penalty on capsule-capsule clearance (segment distances) between the thumb, index and
middle fingers; the middle, ring and little fingers are held straight and spread. tests/test_hand_description.py
checks the result in MuJoCo, independently (contacts of the compiled model).
"""

from __future__ import annotations

import itertools

import torch

from sata.kinematics import SensorKinematics
from sata.robot import HAND_JOINTS, hand_urdf_path
from sata.robot.description import HandSpec

OTHERS = {"middle_mcp_flex": 0.0, "middle_pip": 0.0, "middle_dip": 0.0, "middle_mcp_abd": 0.15,
          "ring_mcp_flex": 0.0, "ring_pip": 0.0, "ring_dip": 0.0, "ring_mcp_abd": 0.25, "little_cmc": 0.0,
          "little_mcp_flex": 0.0, "little_pip": 0.0, "little_dip": 0.0, "little_mcp_abd": 0.35}  # fmt: skip
CLEARANCE_M = 0.001  # between capsules of different fingers
PAD_PROUD_M = 0.001  # each pad stands this far off its capsule, so touching pads leave 2 mm between capsules


def segments():
    fingers = {f.name: f for f in HandSpec().fingers}
    out = []
    for name in ("thumb", "index", "middle"):
        f = fingers[name]
        parts = ["metacarpal", "proximal", "distal"] if name == "thumb" else ["proximal", "middle", "distal"]
        for k, part in enumerate(parts):
            length = f.phalanx_lengths_m[k] - (f.radius_m if k == 2 else 0.0)  # the capsule's axis
            out.append((f"{name}_{part}", length, f.radius_m, name))
    return out


def segment_distance(p1, q1, p2, q2):
    """Closest distance between segments p1-q1 and p2-q2 (clamped closest points)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = (d1 * d1).sum(), (d2 * d2).sum(), (d2 * r).sum()
    c, b = (d1 * r).sum(), (d1 * d2).sum()
    s = torch.clamp((b * f - c * e) / (a * e - b * b).clamp_min(1e-12), 0, 1)
    t = torch.clamp((b * s + f) / e, 0, 1)
    s = torch.clamp((b * t - c) / a, 0, 1)
    return ((p1 + d1 * s) - (p2 + d2 * t)).norm()


def main() -> None:
    segs = segments()
    links = ["thumb_tactile", "index_tactile"] + [s[0] for s in segs]
    kin = SensorKinematics.from_urdf(hand_urdf_path(), HAND_JOINTS, "palm", links, dtype=torch.float64)
    lo, hi = kin.joint_limits()
    pairs = [(i, j) for i, j in itertools.combinations(range(len(segs)), 2) if segs[i][3] != segs[j][3]]
    fixed = torch.tensor([HAND_JOINTS.index(n) for n in OTHERS])
    fixed_values = torch.tensor(list(OTHERS.values()), dtype=torch.float64)
    best = None
    for seed in range(12):
        z = torch.logit(
            torch.rand(22, generator=torch.Generator().manual_seed(seed), dtype=torch.float64).clamp(0.1, 0.9)
        )
        z.requires_grad_()
        opt = torch.optim.Adam([z], lr=0.05)
        for _ in range(500):
            u = torch.sigmoid(z)
            q = (lo + (hi - lo) * u).index_put((fixed,), fixed_values)
            T = kin(q[None]).T_base_sensor[0]  # (2 + segments, 4, 4)
            pads = ((T[0, :3, 3] - T[1, :3, 3]) ** 2).sum() / 1e-4 + 3 * (1 + (T[0, :3, 2] * T[1, :3, 2]).sum())
            penalty = 0.0
            for i, j in pairs:
                a0, a1 = T[2 + i, :3, 3], T[2 + i, :3, 3] + T[2 + i, :3, 2] * segs[i][1]
                b0, b1 = T[2 + j, :3, 3], T[2 + j, :3, 3] + T[2 + j, :3, 2] * segs[j][1]
                gap = segment_distance(a0, a1, b0, b1) - segs[i][2] - segs[j][2]
                both_distal = segs[i][0].endswith("distal") and segs[j][0].endswith("distal")
                need = 2 * PAD_PROUD_M - 0.0002 if both_distal else CLEARANCE_M
                penalty = penalty + torch.relu(need - gap) ** 2
            limits = (((u - 0.5) / 0.4) ** 8).sum()  # stay off the joint limits
            loss = pads + penalty / 1e-6 + 0.1 * limits
            opt.zero_grad()
            loss.backward()
            opt.step()
        if best is None or loss.item() < best[0]:
            best = (loss.item(), q.detach().clone())
    q = best[1]
    T = kin(q[None]).T_base_sensor[0]
    gap_mm = (T[0, :3, 3] - T[1, :3, 3]).norm().item() * 1e3
    angle = torch.rad2deg(torch.arccos(-(T[0, :3, 2] * T[1, :3, 2]).sum())).item()
    print(f"pad centres {gap_mm:.2f} mm apart, normals {angle:.1f} deg from opposite")
    print("PINCH_POSE = {" + ", ".join(f'"{n}": {v:.3f}' for n, v in zip(HAND_JOINTS, q.tolist(), strict=True)) + "}")


if __name__ == "__main__":
    main()
