"""Designs usb_mate's family of plug-hand grasp postures (``UsbMateConfig.plug_postures``) and writes them to
``src/sata/envs/assets/usb_mate_plug_postures.json``.

Posture 0 is the designed pinch every other task uses (``PINCH_POSE``, opening to ``PINCH_OPEN["8mm"]``). Each
other posture asks ``design_pinch`` for a closed pinch (pads touching) with the pinch point moved by an offset in
the palm frame, starting from ``PINCH_POSE``, then for its 8 mm open twin starting from that closed pinch (same
target), so the hand closes within one posture. A candidate is kept when its pinch point moved at least 2.5 mm from
posture 0's (the optimiser trades the target against the pads' facing, so it lands short) and both pinches keep
their pads facing (gap within 1.6 mm / 2 mm of 0 / 8 mm, pad centres within 5.5 mm across the normal, normals within
30 / 35 deg of opposite; posture 0 has 2.3-2.5 mm and 18-26 deg). Whether each
posture holds the plug is then screened in MuJoCo (``screen``): the plug grasped at the eight corners of the
task's in-pinch offset box (x, y, yaw), and the spread of where it settles in the pinch frame compared with
posture 0's; a posture whose closing drags or spins the plug far more than posture 0's (some do: 15-20 mm across,
50-75 deg of yaw, or the plug thrown out) is rejected. tests/test_usb_mate_postures.py and ``sata experts`` check
the result.

    python scripts/design_plug_postures.py [SEEDS]     # design and screen: about 4 minutes on one core
    python scripts/design_plug_postures.py --screen    # screen the shipped file's postures again
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from sata.envs.grasp import PINCH_OPEN
from sata.envs.usb_mate import POSTURES_PATH
from sata.robot import PINCH_POSE
from sata.robot.constants import HAND_JOINTS
from sata.robot.pinch import design_pinch, pinch_figures

# Offsets of the pinch point from posture 0's (mm, palm frame: x out of the palm, y across it, z along the
# fingers), in the order the postures are numbered.
# Larger moves (8-10 mm, tried) make the pads slide past each other (10 mm apart across the normal): this hand
# cannot keep a thumb-index pinch facing far from posture 0's pinch point.
OFFSETS_MM = [(0, 0, 5), (0, 0, -5), (0, 5, 0), (0, -5, 0), (5, 0, 0), (-5, 0, 0),
              (4, 4, 0), (-4, -4, 0), (0, 4, 4), (0, -4, -4), (4, 0, -4), (-4, 0, 4)]  # fmt: skip
FINGER_JOINTS = [n for n in HAND_JOINTS if n.startswith(("thumb_", "index_"))]


def figures(pose: dict[str, float]) -> dict:
    """``pinch_figures`` rounded as the asset stores them (mm and deg to 0.01; no thumb normal)."""
    f = pinch_figures(pose)
    return {k: v if isinstance(v, list) else round(v, 2) for k, v in f.items() if k != "thumb_normal_palm"}


# A posture is kept while its corner spread (max - min over the eight corners) stays within these of posture 0's:
# SCREEN_RATIO times posture 0's along y and in yaw, and within SCREEN_ABS_MM / SCREEN_TILT_DEG in z and in tilt.
SCREEN_RATIO, SCREEN_ABS_MM, SCREEN_TILT_DEG = 1.3, 3.0, 15.0


def screen(postures: list[dict]) -> tuple[list[dict], list[dict]]:
    """(kept, rejected): each posture closed in MuJoCo on the plug at the corners of the task's offset box, its
    settled in-pinch offsets' spread (mm, deg) and the plug's slip over 60 more steps recorded in ``screen``."""
    import itertools

    from sata.envs.usb_mate import UsbMateConfig, UsbMateEnv

    env = UsbMateEnv(UsbMateConfig(cameras=()))
    c = env.config
    spreads = []
    for posture in postures:
        offsets, slips = [], []
        for sx, sy, sw in itertools.product((-1, 1), repeat=3):
            env._grasp(np.zeros(3), np.array([sx * c.plug_offset_x_m, sy * c.plug_offset_y_m, sw * c.plug_yaw_rad]),
                       posture=posture)  # fmt: skip
            offsets.append(env.plug_grasp_offset("pinch"))
            start = env.object_in_palm("plug", "right_")[:3, 3].copy()
            for _ in range(60):
                env.robot.step(env.q_hand_closed)
            slips.append(float(np.linalg.norm(env.object_in_palm("plug", "right_")[:3, 3] - start)) * 1e3)
        offsets = np.array(offsets)  # (8, 6): x, y, z mm, rotation vector deg, in the pinch frame
        spread = offsets.max(0) - offsets.min(0)
        spreads.append(spread)
        posture["screen"] = {"corner_spread": np.round(spread, 2).tolist(), "max_slip_mm": round(max(slips), 3)}
    ref = spreads[0]
    kept, rejected = [postures[0]], []
    for posture, spread in zip(postures[1:], spreads[1:], strict=True):
        ok = (spread[1] <= SCREEN_RATIO * ref[1] and spread[5] <= SCREEN_RATIO * ref[5] and spread[2] <= SCREEN_ABS_MM
              and max(spread[3], spread[4]) <= SCREEN_TILT_DEG)  # fmt: skip
        print(
            f"posture {posture['offset_mm']}: corner spread {posture['screen']['corner_spread']} "
            f"(posture 0: {np.round(ref, 1).tolist()}) -> {'kept' if ok else 'rejected'}",
            flush=True,
        )
        (kept if ok else rejected).append(posture)
    return kept, rejected


def write(postures: list[dict], rejected: list[dict]) -> None:
    out = {"what": "usb_mate's plug-hand grasp postures: thumb and index joints (rad) of each closed pinch and its "
                   "8 mm open twin; figures from forward kinematics (palm frame, mm, deg); screen: MuJoCo",
           "made_by": "scripts/design_plug_postures.py", "postures": postures, "rejected": rejected}  # fmt: skip
    tmp = POSTURES_PATH.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    os.replace(tmp, POSTURES_PATH)
    print(f"wrote {len(postures)} postures ({len(rejected)} rejected) to {POSTURES_PATH}")


def main(seeds: int = 3) -> None:
    closed0 = {n: PINCH_POSE[n] for n in FINGER_JOINTS}
    open0 = {n: PINCH_OPEN["8mm"][n] for n in FINGER_JOINTS}
    f0c, f0o = figures(closed0), figures(open0)
    postures = [{"offset_mm": [0, 0, 0], "closed": closed0, "open": open0, "closed_figures": f0c, "open_figures": f0o}]
    mid0 = np.array(f0c["pinch_point_palm_mm"])
    rejected = []
    for off in OFFSETS_MM:
        target = (mid0 + off) * 1e-3
        closed, _ = design_pinch(
            0.0, seeds=seeds, pinch_point_palm_m=target.tolist(), init_q=PINCH_POSE, pinch_point_tol_m=0.0005
        )
        opened, _ = design_pinch(
            0.008, seeds=1, pinch_point_palm_m=target.tolist(), init_q=closed, pinch_point_tol_m=0.0005
        )
        closed = {n: closed[n] for n in FINGER_JOINTS}
        opened = {n: opened[n] for n in FINGER_JOINTS}
        fc, fo = figures(closed), figures(opened)
        miss_mm = float(np.linalg.norm(np.array(fc["pinch_point_palm_mm"]) - mid0 - off))
        moved_mm = float(np.linalg.norm(np.array(fc["pinch_point_palm_mm"]) - mid0))
        ok = (moved_mm >= 2.5 and abs(fc["gap_along_normal_mm"]) < 1.6 and abs(fo["gap_along_normal_mm"] - 8) < 2
              and fc["normals_from_opposite_deg"] < 30 and fo["normals_from_opposite_deg"] < 35
              and fc["offset_across_mm"] < 5.5 and fo["offset_across_mm"] < 5.5)  # fmt: skip
        verdict = "kept" if ok else "rejected"
        print(
            f"offset {off} mm: moved {moved_mm:.1f} mm (missed by {miss_mm:.1f} mm), closed {fc}, open {fo} -> "
            f"{verdict}",
            flush=True,
        )
        entry = {
            "offset_mm": list(off),
            "moved_mm": round(moved_mm, 2),
            "closed": closed,
            "open": opened,
            "closed_figures": fc,
            "open_figures": fo,
        }
        (postures if ok else rejected).append(entry)
    kept, screened_out = screen(postures)
    write(kept, rejected + screened_out)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--screen"]:
        data = json.loads(POSTURES_PATH.read_text())
        kept, screened_out = screen(data["postures"])
        write(kept, [p for p in data["rejected"] if "screen" not in p] + screened_out)
    else:
        main(*(int(a) for a in sys.argv[1:2]))
