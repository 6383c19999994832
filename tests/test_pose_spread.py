"""scripts/pose_spread.py: the pads' pose spread against hand-computed cases."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sata.robot import robot_names

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "pose_spread.py"


@pytest.fixture(scope="module")
def pose_spread():
    spec = importlib.util.spec_from_file_location("pose_spread", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pose(angle_deg: float, x_m: float, base: np.ndarray | None = None) -> np.ndarray:
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3] = x_m
    return T if base is None else base @ T


def test_spread_of_two_poses(pose_spread):
    """+-5 deg about z and +-1 mm in x: the position's standard deviation is 1 mm, the RMS angle from the mean 5 deg,
    also about an orientation 180 deg from the reference, where a rotation vector would flip sign."""
    pos_mm, angle_deg = pose_spread._spread(np.stack([_pose(5, 0.001), _pose(-5, -0.001)]))
    assert pos_mm == pytest.approx(1.0, abs=1e-9) and angle_deg == pytest.approx(5.0, abs=1e-6)
    flipped = np.diag([1.0, -1.0, -1.0, 1.0])  # 180 deg about x
    pos_mm, angle_deg = pose_spread._spread(np.stack([_pose(5, 0, flipped), _pose(-5, 0, flipped)]))
    assert pos_mm == pytest.approx(0.0, abs=1e-9) and angle_deg == pytest.approx(5.0, abs=1e-6)


def _dataset(root: Path, states: list[np.ndarray], episodes: list[int]) -> Path:
    names = robot_names("right")
    (root / "meta").mkdir(parents=True)
    info = {"features": {"observation.state": {"dtype": "float32", "shape": [len(names.joints)],
                                               "names": list(names.joints)}}}  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "data" / "chunk-000").mkdir(parents=True)
    frame = [sum(1 for e in episodes[:i] if e == episodes[i]) for i in range(len(episodes))]
    table = pa.table({"observation.state": [s.astype(np.float32).tolist() for s in states],
                      "episode_index": episodes, "frame_index": frame})  # fmt: skip
    pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
    return root


def test_one_joint_moves_one_pad(pose_spread, tmp_path):
    """Two frames, index_dip at 0 and at 0.2 rad (everything else at 0): only the index pad moves, and it turns by
    exactly 0.2 rad about the joint's axis, so its RMS angle from the mean orientation is 0.1 rad; the other pads
    do not move at all. The episodes' last frames are the two frames (one episode each)."""
    names = robot_names("right")
    q0 = np.zeros(len(names.joints))
    q1 = q0.copy()
    q1[list(names.joints).index("index_dip")] = 0.2
    result = pose_spread.pose_spread(_dataset(tmp_path / "ds", [q0, q1], [0, 1]))
    assert result["frames"] == 2 and result["episodes"] == 2
    for name, spread in result["sensors"].items():
        if name == "index_tactile":
            assert spread["orientation_spread_deg"] == pytest.approx(math.degrees(0.1), abs=1e-2)
            assert spread["final_orientation_spread_deg"] == pytest.approx(math.degrees(0.1), abs=1e-2)
            assert spread["position_spread_mm"] > 0.1  # the pad sits beyond the joint, so it moves too
        else:
            assert spread["orientation_spread_deg"] == pytest.approx(0.0, abs=1e-3)
            assert spread["position_spread_mm"] == pytest.approx(0.0, abs=1e-3)


def test_unknown_robot_names_its_width(pose_spread, tmp_path):
    root = tmp_path / "odd"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"features": {"observation.state": {"shape": [7]}}}))
    with pytest.raises(ValueError, match="7 joints"):
        pose_spread.pose_spread(root)
