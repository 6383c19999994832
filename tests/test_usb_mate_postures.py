"""usb_mate's varied grasp postures (``UsbMateConfig.plug_postures``): the plug hand pinches in one of several
designed postures per episode, so the right pads' palm-frame poses (SaTA's anchor) change between episodes.

References: MuJoCo's body poses (the pads and the plug), the posture asset's forward-kinematics figures, and the
composition of rigid transforms the pinch-frame estimator relies on, computed here by hand."""

from __future__ import annotations

import numpy as np
import pytest

from sata.envs import make
from sata.envs.usb_mate import PLUG_POSTURES, POSTURES_PATH, UsbMateEnv

PLUG_ONLY = {"base_offset_m": (0.0, 0.0, 0.0), "base_yaw_rad": 0.0, "port_offset_x_m": 0.0,
             "port_offset_y_m": 0.0, "port_yaw_rad": 0.0}  # fmt: skip


def _pad_in_palm(env: UsbMateEnv, pad: str) -> np.ndarray:
    return np.linalg.solve(env.palm_pose("right_"), env.body_pose(f"right_{pad}_tactile"))


def test_the_pads_move_in_the_palm_between_postures_and_hold_the_plug():
    """Each posture, closed on the plug at no offset (MuJoCo's bodies): both pads touch the plug, the plug stays
    put for 100 more steps, and every other posture's pinch point (midway between the pad centres, palm frame)
    is >= 2 mm from posture 0's (the posture-free task moves its pads < 0.2 mm,
    docs/results/pose_spread/session20.json)."""
    env = make("usb_mate", cameras=(), plug_postures=len(PLUG_POSTURES), **PLUG_ONLY).unwrapped
    assert len(PLUG_POSTURES) >= 4, POSTURES_PATH
    mids = []
    for k, posture in enumerate(PLUG_POSTURES):
        env._grasp(np.zeros(3), np.zeros(3), posture)
        plug = env.body_geoms("plug")
        for pad in ("thumb", "index"):
            assert env.geoms_in_contact(env.body_geoms(f"right_{pad}_tactile"), plug), (k, pad)
        start = env.object_in_palm("plug", "right_")[:3, 3].copy()
        for _ in range(100):
            env.robot.step(env.q_hand_closed)
        assert np.linalg.norm(env.object_in_palm("plug", "right_")[:3, 3] - start) < 1e-3, k
        mids.append(0.5 * (_pad_in_palm(env, "thumb")[:3, 3] + _pad_in_palm(env, "index")[:3, 3]))
    moved_mm = np.linalg.norm(np.array(mids[1:]) - mids[0], axis=1) * 1e3
    assert moved_mm.min() > 2.0, moved_mm


def test_episodes_draw_postures_and_the_default_draws_none():
    env = make("usb_mate", cameras=(), plug_postures=len(PLUG_POSTURES), **PLUG_ONLY).unwrapped
    drawn = set()
    for seed in range(30):
        env.reset(seed=seed)
        drawn.add(env.task_state()["plug_posture"])
    assert len(drawn) >= len(PLUG_POSTURES) - 2, drawn  # 30 draws of ~10: nearly all seen
    # The same seed is the same episode; plug_postures=0 keeps the designed pinch and the old draws.
    env.reset(seed=3)
    a = env.task_state()
    env.reset(seed=3)
    assert env.task_state() == a
    plain = make("usb_mate", cameras=(), **PLUG_ONLY).unwrapped
    plain.reset(seed=3)
    assert plain.task_state()["plug_posture"] is None
    np.testing.assert_allclose(plain.task_state()["plug_offset"], a["plug_offset"])


def test_too_many_postures_names_the_asset():
    env = make("usb_mate", cameras=(), plug_postures=len(PLUG_POSTURES) + 1)
    with pytest.raises(ValueError, match=rf"{POSTURES_PATH.name} holds {len(PLUG_POSTURES)} postures"):
        env.reset(seed=0)


def test_pinch_frame_offset_composes_back_to_mujocos_plug_pose():
    """The pinch-frame target the estimator is fitted to, composed as the estimator composes its estimate
    (T_palm_pinch @ T_pinch_plug_nominal @ offset), gives back MuJoCo's pose of the plug in the palm."""
    from sata.envs.usb_mate import _offset_to_pose

    env = make("usb_mate", cameras=(), plug_postures=len(PLUG_POSTURES), **PLUG_ONLY).unwrapped
    for seed in range(3):
        env.reset(seed=seed)
        T = env.pinch_in_palm() @ env.T_pinch_plug_nominal @ _offset_to_pose(env.plug_grasp_offset("pinch"))
        np.testing.assert_allclose(T, env.object_in_palm("plug", "right_"), atol=1e-9)
    with pytest.raises(ValueError, match="frame 'hand'"):
        env.plug_grasp_offset("hand")


def test_the_postures_estimate_beats_the_nominal_grasp_on_unseen_seeds():
    """The shipped per-posture pinch-frame fit (seeds 0-2399) against MuJoCo's plug pose in the palm on ten other seeds:
    far closer than assuming posture 0's nominal grasp, which the varied postures make wrong by millimetres."""
    from scipy.spatial.transform import Rotation

    from sata.envs.usb_mate import PlugPoseEstimator

    env = make("usb_mate", cameras=(), plug_postures=len(PLUG_POSTURES), **PLUG_ONLY).unwrapped
    estimate = PlugPoseEstimator.for_env(env)
    assert estimate.frame == "pinch"
    est_err, nominal_err = [], []
    for seed in range(5000, 5010):
        obs, _ = env.reset(seed=seed)
        T_true = env.object_in_palm("plug", "right_")
        for T, errs in ((estimate(obs, env.pinch_in_palm()), est_err), (env.T_palm_plug_nominal, nominal_err)):
            d = np.linalg.solve(T_true, T)
            errs.append([np.linalg.norm(d[:3, 3]) * 1e3, np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude())])
    est_err, nominal_err = np.array(est_err), np.array(nominal_err)  # (10, 2): mm, deg
    assert est_err[:, 0].mean() < 0.3 * nominal_err[:, 0].mean(), (est_err, nominal_err)
    assert est_err[:, 1].mean() < 0.3 * nominal_err[:, 1].mean(), (est_err, nominal_err)


def test_design_pinch_moves_the_pinch_point_where_asked_per_mujoco():
    """``design_pinch`` with a pinch-point target 5 mm across the palm from PINCH_POSE's: the designed joints,
    placed in MuJoCo's model of the hand URDF, put the point midway between the thumb's and index finger's pad
    frames nearer the target than PINCH_POSE does, by at least 2 mm, with the pads still facing (normals within
    35 deg of opposite)."""
    from sata.robot import PINCH_POSE
    from sata.robot.constants import HAND_JOINTS, hand_urdf_path
    from sata.robot.mujoco_reference import load_mujoco_model, mujoco_sensor_poses
    from sata.robot.pinch import design_pinch

    model = load_mujoco_model(hand_urdf_path())
    pads = ["thumb_tactile", "index_tactile"]

    def mid_and_angle(pose):
        q = np.array([[pose.get(n, 0.0) for n in HAND_JOINTS]])
        T = mujoco_sensor_poses(model, HAND_JOINTS, q, ["palm", "palm"], pads)[0][0]  # (2, 4, 4)
        cos = -T[0, :3, 2] @ T[1, :3, 2]
        return 0.5 * (T[0, :3, 3] + T[1, :3, 3]), np.degrees(np.arccos(np.clip(cos, -1, 1)))

    mid0, _ = mid_and_angle(PINCH_POSE)
    target = mid0 + np.array([0.0, 0.005, 0.0])
    pose, _ = design_pinch(0.0, seeds=1, iterations=400, pinch_point_palm_m=target.tolist(), init_q=PINCH_POSE,
                           pinch_point_tol_m=0.0005)  # fmt: skip
    mid, angle = mid_and_angle(pose)
    assert np.linalg.norm(mid - target) < np.linalg.norm(mid0 - target) - 0.002, (mid, mid0, target)
    assert angle < 35, angle


def test_success_by_posture_counts_each_episode_under_the_posture_its_seed_draws(tmp_path):
    """The script's table against postures read off direct resets of the same seeds (a hand-made eval JSON)."""
    import importlib.util
    import json
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("sbp", Path(__file__).parents[1] / "scripts/success_by_posture.py")
    sbp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sbp)
    overrides = {**{k: list(v) if isinstance(v, tuple) else v for k, v in PLUG_ONLY.items()}, "plug_postures": 3}
    seeds = list(range(1000000, 1000006))
    wins = [True, False, True, True, False, True]
    report = {"policy_method": "sata", "env_overrides": overrides,
              "episode_records": [{"seed": s, "is_success": w} for s, w in zip(seeds, wins, strict=True)]}  # fmt: skip
    (tmp_path / "eval.json").write_text(json.dumps(report))
    sbp.main(str(tmp_path / "out.json"), str(tmp_path / "eval.json"))
    row = json.loads((tmp_path / "out.json").read_text())["rows"][0]
    env = make("usb_mate", cameras=(), plug_postures=3, **PLUG_ONLY).unwrapped
    expect_wins, expect_count = [0, 0, 0], [0, 0, 0]
    for s, w in zip(seeds, wins, strict=True):
        env.reset(seed=s)
        k = env.plug_posture
        expect_count[k] += 1
        expect_wins[k] += w
    assert row["successes"] == expect_wins and row["episodes"] == expect_count
