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
