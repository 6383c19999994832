"""Designing thumb-index pinches: joint angles whose pads face each other at a chosen gap, with the fingers'
capsules kept clear of each other. Used offline (``scripts/design_pinch_pose.py``) to make ``PINCH_POSE`` and the
grasp poses of the simulated tasks; the results are checked in MuJoCo by the tests.

Optimises, through the differentiable ``SensorKinematics``: the index pad centre on the thumb pad's normal at
``gap_m`` (pad surfaces ``gap_m`` apart), opposite normals, and a penalty on capsule-capsule clearance (segment
distances) between the thumb, index and middle fingers. The middle, ring and little fingers are held straight
and spread.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch

from sata.kinematics import SensorKinematics
from sata.robot.constants import HAND_JOINTS, hand_urdf_path
from sata.robot.description import HandSpec, PadSpec

OTHER_FINGERS = {"middle_mcp_flex": 0.0, "middle_pip": 0.0, "middle_dip": 0.0, "middle_mcp_abd": 0.15,
                 "ring_mcp_flex": 0.0, "ring_pip": 0.0, "ring_dip": 0.0, "ring_mcp_abd": 0.25, "little_cmc": 0.0,
                 "little_mcp_flex": 0.0, "little_pip": 0.0, "little_dip": 0.0, "little_mcp_abd": 0.35}  # fmt: skip
CLEARANCE_M = 0.001  # between capsules of different fingers


def _segments(hand: HandSpec | None = None):
    fingers = {f.name: f for f in (hand or HandSpec()).fingers}
    out = []
    for name in ("thumb", "index", "middle"):
        f = fingers[name]
        parts = ["metacarpal", "proximal", "distal"] if name == "thumb" else ["proximal", "middle", "distal"]
        for k, part in enumerate(parts):
            axis_m = f.phalanx_lengths_m[k] - (f.radius_m if k == 2 else 0.0)  # the capsule's axis length
            out.append((f"{name}_{part}", axis_m, f.radius_m, name))
    return out


def _segment_distance(p1, q1, p2, q2):
    """(P, 3) segments p1-q1 and p2-q2 -> (P,) closest distances (clamped closest points)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = (d1 * d1).sum(-1), (d2 * d2).sum(-1), (d2 * r).sum(-1)
    c, b = (d1 * r).sum(-1), (d1 * d2).sum(-1)
    s = torch.clamp((b * f - c * e) / (a * e - b * b).clamp_min(1e-12), 0, 1)
    t = torch.clamp((b * s + f) / e, 0, 1)
    s = torch.clamp((b * t - c) / a, 0, 1)
    return ((p1 + d1 * s[:, None]) - (p2 + d2 * t[:, None])).norm(dim=-1)


def design_pinch(
    gap_m: float = 0.0,
    seeds: int = 12,
    iterations: int = 500,
    urdf_path=None,
    hand: HandSpec | None = None,
    limit_weight: float = 0.1,
    pinch_point_palm_m: Sequence[float] | None = None,
    init_q: dict[str, float] | None = None,
    pinch_point_tol_m: float = 0.001,
) -> tuple[dict[str, float], dict]:
    """Hand joint angles (rad) of a pinch with the pad surfaces ``gap_m`` apart, and its figures.

    ``urdf_path`` / ``hand``: another hand description to design for (the packaged right hand by default).
    ``limit_weight``: weight of the barrier that keeps joints inside about 90% of their ranges.
    ``pinch_point_palm_m``: (3,) where the pinch point (midway between the two pad centres) should be in the palm
    frame (m); None leaves it free. A family of such targets gives a family of grasp postures.
    ``pinch_point_tol_m``: a miss of this much costs as much as 1 mm of pad misalignment (smaller: stricter).
    ``init_q``: joint angles (rad) to start the first seed from (e.g. the closed pinch when designing its open
    twin, so the two are the same posture); the other seeds start at random."""
    segs = _segments(hand)
    links = ["thumb_tactile", "index_tactile"] + [s[0] for s in segs]
    kin = SensorKinematics.from_urdf(urdf_path or hand_urdf_path(), HAND_JOINTS, "palm", links, dtype=torch.float64)
    lo, hi = kin.joint_limits()
    pairs = [(i, j) for i, j in itertools.combinations(range(len(segs)), 2) if segs[i][3] != segs[j][3]]
    ia, ib = torch.tensor([p[0] for p in pairs]) + 2, torch.tensor([p[1] for p in pairs]) + 2
    len_a = torch.tensor([segs[i][1] for i, _ in pairs], dtype=torch.float64)
    len_b = torch.tensor([segs[j][1] for _, j in pairs], dtype=torch.float64)
    radii = torch.tensor([segs[i][2] + segs[j][2] for i, j in pairs], dtype=torch.float64)
    both_distal = torch.tensor([segs[i][0].endswith("distal") and segs[j][0].endswith("distal") for i, j in pairs])
    # Touching pads leave 2 x proud between the distal capsules; more when the pads are gap_m apart.
    need = torch.where(both_distal, 2 * PadSpec().proud_m + gap_m - 0.0002, torch.tensor(CLEARANCE_M)).double()
    fixed = torch.tensor([HAND_JOINTS.index(n) for n in OTHER_FINGERS])
    fixed_values = torch.tensor(list(OTHER_FINGERS.values()), dtype=torch.float64)
    target_mid = None if pinch_point_palm_m is None else torch.tensor(pinch_point_palm_m, dtype=torch.float64)
    best = None
    for seed in range(seeds):
        u0 = torch.rand(len(HAND_JOINTS), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        if init_q is not None and seed == 0:
            q0 = torch.tensor([init_q.get(n, 0.0) for n in HAND_JOINTS], dtype=torch.float64)
            u0 = (q0 - lo) / (hi - lo)
        z = torch.logit(u0.clamp(0.1, 0.9)).requires_grad_()
        opt = torch.optim.Adam([z], lr=0.05)
        for _ in range(iterations):
            u = torch.sigmoid(z)
            q = (lo + (hi - lo) * u).index_put((fixed,), fixed_values)
            T = kin(q[None]).T_base_sensor[0]  # (2 + segments, 4, 4)
            n_t = T[0, :3, 2]
            target = T[0, :3, 3] + gap_m * n_t  # where the index pad centre should be
            pads = ((T[1, :3, 3] - target) ** 2).sum() / 1e-4 + 3 * (1 + (n_t * T[1, :3, 2]).sum())
            a0, b0 = T[ia, :3, 3], T[ib, :3, 3]
            a1, b1 = a0 + T[ia, :3, 2] * len_a[:, None], b0 + T[ib, :3, 2] * len_b[:, None]
            gaps = _segment_distance(a0, a1, b0, b1) - radii
            penalty = (torch.relu(need - gaps) ** 2).sum()
            limits = (((u - 0.5) / 0.4) ** 8).sum()  # stay off the joint limits
            loss = pads + penalty / 1e-6 + limit_weight * limits
            if target_mid is not None:  # the pinch point where asked
                miss = ((0.5 * (T[0, :3, 3] + T[1, :3, 3]) - target_mid) ** 2).sum()
                loss = loss + miss / 1e-4 * (1e-3 / pinch_point_tol_m) ** 2
            opt.zero_grad()
            loss.backward()
            opt.step()
        if best is None or loss.item() < best[0]:
            best = (loss.item(), q.detach().clone())
    q = best[1]
    pose = {n: round(v, 3) for n, v in zip(HAND_JOINTS, q.tolist(), strict=True)}
    return pose, _figures(kin(q[None]).T_base_sensor[0])


def _figures(T: torch.Tensor) -> dict:
    """A pinch's figures from (>= 2, 4, 4) palm-frame poses of the thumb's then the index finger's pad: the gap
    along the thumb pad's normal and the offset across it (mm), the normals' angle from opposite (deg), the pinch
    point (midway between the pad centres, mm) and the thumb pad's normal."""
    d, n = T[1, :3, 3] - T[0, :3, 3], T[0, :3, 2]
    return {
        "gap_along_normal_mm": float(d @ n) * 1e3,
        "offset_across_mm": float((d - (d @ n) * n).norm()) * 1e3,
        "normals_from_opposite_deg": float(torch.rad2deg(torch.arccos(-(n * T[1, :3, 2]).sum()))),
        "pinch_point_palm_mm": [round(float(v) * 1e3, 2) for v in 0.5 * (T[0, :3, 3] + T[1, :3, 3])],
        "thumb_normal_palm": [round(float(v), 4) for v in n],
    }


def pinch_figures(pose: dict[str, float], urdf_path=None) -> dict:
    """``design_pinch``'s figures of a given pinch: hand joint angles (rad) over ``PINCH_POSE`` (others at 0)."""
    from sata.robot import PINCH_POSE

    kin = SensorKinematics.from_urdf(urdf_path or hand_urdf_path(), HAND_JOINTS, "palm",
                                     ["thumb_tactile", "index_tactile"], dtype=torch.float64)  # fmt: skip
    q = torch.tensor([{**PINCH_POSE, **pose}.get(n, 0.0) for n in HAND_JOINTS], dtype=torch.float64)
    return _figures(kin(q[None]).T_base_sensor[0])
