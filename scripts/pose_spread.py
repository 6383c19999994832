"""How much the tactile pads' poses in the hand frame vary over a recorded dataset: what SaTA's anchoring can
carry that a per-sensor identity embedding cannot. A pose that is the same in every frame tells the policy
nothing the sensor's index does not.

    python scripts/pose_spread.py OUT.json DATASET_ROOT [DATASET_ROOT ...]

Each dataset must be one of the packaged robot's (`sata collect`; 28 joints: one arm and hand, 56: both). The
poses are computed as the policy computes them (``SensorKinematics`` from the packaged URDF, each pad anchored
to its own palm, ``T_base_sensor``), in float64, from every frame's ``observation.state``. Per pad: the spread
of its position (the norm of the three per-axis standard deviations, mm) and of its orientation (the angle of
the rotation between each frame's orientation and the pad's mean orientation: root mean square, degrees), over
all frames and over the episodes' last frames (the final grasp). The orientation spread is measured on the
rotation itself, not on a rotation vector, so a pad near 180 degrees from its palm (where the rotation vector
flips sign; the policy uses the continuous 6D representation) is measured correctly.
"""

from __future__ import annotations

import glob
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import torch

from sata.kinematics import SensorKinematics
from sata.policies.sata.modeling_sata import resolve_urdf
from sata.robot import robot_names


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> the chordal L2 mean rotation (3, 3): the SVD projection of the mean matrix onto SO(3)."""
    U, _, Vt = np.linalg.svd(R.mean(0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _spread(T: np.ndarray) -> tuple[float, float]:
    """(N, 4, 4) poses -> (position spread mm, orientation spread deg)."""
    pos_mm = float(np.linalg.norm(T[:, :3, 3].std(0)) * 1e3)
    R, R_mean = T[:, :3, :3], _mean_rotation(T[:, :3, :3])
    cos = (np.einsum("ij,nij->n", R_mean, R) - 1.0) / 2.0  # trace(R_mean^T R) = 1 + 2 cos(angle)
    angle_deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))  # (N,)
    return pos_mm, float(np.sqrt((angle_deg**2).mean()))


def pose_spread(root: str | Path) -> dict:
    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    state = info["features"]["observation.state"]
    configuration = {28: "right", 56: "bimanual"}.get(state["shape"][0])
    if configuration is None:
        raise ValueError(f"{root}: observation.state has {state['shape'][0]} joints; expected the packaged robot's "
                         "28 (one arm and hand) or 56 (both)")  # fmt: skip
    names = robot_names(configuration)
    if list(state["names"]) != list(names.joints):
        raise ValueError(f"{root}: observation.state's joint names are not the packaged {configuration} robot's")
    kinematics = SensorKinematics.from_urdf(
        resolve_urdf(f"sata:{configuration}"), list(names.joints), list(names.bases), list(names.sensors)
    ).to(torch.float64)
    files = sorted(glob.glob(str(root / "data" / "*" / "*.parquet")))
    columns = ["observation.state", "episode_index", "frame_index"]
    frames = pd.concat([pq.read_table(f, columns=columns).to_pandas() for f in files])
    frames = frames.sort_values(["episode_index", "frame_index"])
    q = torch.tensor(np.stack(frames["observation.state"].to_numpy()), dtype=torch.float64)  # (N, J)
    with torch.no_grad():
        T = kinematics(q).T_base_sensor.numpy()  # (N, S, 4, 4), each pad in its own palm's frame
    episode = frames["episode_index"].to_numpy()
    last = np.r_[episode[1:] != episode[:-1], True]  # (N,) the last frame of each episode
    sensors = {}
    for s, name in enumerate(names.sensors):
        (p_all, r_all), (p_end, r_end) = _spread(T[:, s]), _spread(T[last, s])
        sensors[name] = {"position_spread_mm": round(p_all, 3), "orientation_spread_deg": round(r_all, 3),
                         "final_position_spread_mm": round(p_end, 3),
                         "final_orientation_spread_deg": round(r_end, 3)}  # fmt: skip
    sata_meta = root / "meta" / "sata.json"  # what `sata collect` recorded: the task and its env overrides
    meta = json.loads(sata_meta.read_text()) if sata_meta.exists() else {}
    return {"dataset": str(root), "task": meta.get("task"), "expert": meta.get("expert"), "frames": len(frames),
            "episodes": int(last.sum()), "sensors": sensors}  # fmt: skip


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    out, roots = argv[0], argv[1:]
    results = []
    print(f"{'dataset':24s} {'pad':22s} {'all frames':>20s} {'episode ends':>20s}")
    for root in roots:
        r = pose_spread(root)
        results.append(r)
        for name, v in r["sensors"].items():
            print(f"{Path(root).name:24s} {name:22s} {v['position_spread_mm']:7.2f} mm"
                  f" {v['orientation_spread_deg']:6.2f} deg {v['final_position_spread_mm']:7.2f} mm"
                  f" {v['final_orientation_spread_deg']:6.2f} deg")  # fmt: skip
    tmp = Path(out).with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
