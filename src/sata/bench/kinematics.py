"""``sata bench kinematics``: the cost of anchoring, FK + pose features + Fourier encoding.

Measured on the bimanual hand (S = 10 sensors, each anchored to its own palm), on one CPU thread,
for several batch sizes, for each kinematics backend. Target: B = 64, S = 10 in 2 ms or less.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from sata.bench.timing import environment, time_ms
from sata.kinematics import SensorKinematics, pose_features
from sata.kinematics.sensor_kinematics import BACKENDS
from sata.nn import FourierPoseEncoding
from sata.robot import bimanual_urdf_path, robot_names


def bimanual_kinematics(backend: str = "paths") -> SensorKinematics:
    """Both arms' joints in q, the ten fingertip sensors, each anchored to its own palm."""
    names = robot_names("bimanual")
    return SensorKinematics.from_urdf(bimanual_urdf_path(), names.joints, names.bases, names.sensors, backend=backend)


def run(
    batches: Sequence[int] = (1, 64, 1024),
    backends: Sequence[str] = BACKENDS,
    threads: int = 1,
    rotation: str = "rotvec",
    budget_s: float = 2.0,
    frames: Sequence[str] = ("hand", "world"),
) -> dict:
    """Returns {"benchmark", "environment", "config", "rows"}; a row per (backend, frame, batch).

    frame "hand" encodes T_base_sensor (SaTA); "world" encodes T_world_sensor (the world-frame ablation).
    """
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        encoder = FourierPoseEncoding(rotation=rotation)
        rows = []
        for backend in backends:
            kin = bimanual_kinematics(backend)
            lo, hi = kin.joint_limits()
            for frame in frames:
                attr = {"hand": "T_base_sensor", "world": "T_world_sensor"}[frame]
                for batch in batches:
                    g = torch.Generator().manual_seed(batch)
                    q = lo + (hi - lo) * torch.rand(batch, kin.num_joints, generator=g)  # (B, J) within limits

                    def step(q=q, kin=kin, attr=attr):
                        with torch.no_grad():
                            poses = getattr(kin(q), attr)  # (B, S, 4, 4)
                            return encoder(pose_features(poses, rotation))  # (B, S, out_dim)

                    stats = time_ms(step, budget_s=budget_s)
                    rows.append(
                        {"backend": backend, "frame": frame, "batch": batch, "sensors": kin.num_sensors, **stats}
                    )
        return {
            "benchmark": "kinematics",
            "what": "SensorKinematics forward + pose_features + FourierPoseEncoding of the sensor poses in the "
            "hand frame (T_base_sensor) or the world frame (T_world_sensor), no grad",
            "environment": environment(),
            "config": {
                "threads": threads,
                "rotation": rotation,
                "fourier_out_dim": encoder.out_dim,
                "urdf": bimanual_urdf_path().name,
                "target_ms_b64": 2.0,
            },
            "rows": rows,
        }
    finally:
        torch.set_num_threads(previous_threads)


def format_table(result: dict) -> str:
    lines = [
        f"{'backend':<20} {'frame':<6} {'batch':>6} {'sensors':>7} {'ms_median':>10} {'ms_p10':>8} {'ms_p90':>8}",
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['backend']:<20} {r['frame']:<6} {r['batch']:>6} {r['sensors']:>7} {r['ms_median']:>10.3f} "
            f"{r['ms_p10']:>8.3f} {r['ms_p90']:>8.3f}"
        )
    env = result["environment"]
    lines.append(f"torch {env['torch']}, {env['torch_threads']} thread(s), {env['processor']}")
    return "\n".join(lines)
