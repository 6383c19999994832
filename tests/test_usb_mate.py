"""usb_mate, the bimanual task: its experts, and the policy on its data with no task-specific code path.

The policy test records one demonstration with `sata collect`'s code, trains `lerobot-train --policy.type=sata`
for a few steps on it (the packaged bimanual URDF is picked from the inputs, "sata:auto"), reloads the
checkpoint and checks that the ten poses reaching the tactile tokens' FiLM are MuJoCo's: each fingertip
sensor's pose relative to its own hand's palm, from the simulator the data was recorded in."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from sata.envs import make
from sata.envs.base import body_pose


def test_observations_follow_the_contract_with_two_hands():
    env = make("usb_mate")
    obs, _ = env.reset(seed=0)
    assert obs["observation.state"].shape == (56,) and env.joint_names[0] == "left_arm_x"
    assert env.joint_names[28] == "right_arm_x" and env.action_space.shape == (56,)
    tactile = sorted(k for k in obs if k.startswith("observation.images.tactile_"))
    assert len(tactile) == 10 and "observation.images.tactile_left_thumb" in tactile
    for cam in ("head", "left_wrist", "right_wrist"):
        assert obs[f"observation.images.{cam}"].shape == (64, 64, 3)
    meta = env.dataset_metadata()
    assert meta["urdf"] == "sata:bimanual" and len(meta["arm_joints"]) == 12
    assert meta["tactile_links"]["observation.images.tactile_right_index"] == "right_index_tactile"
    # Both grasps are physical and held at reset: each object sits between its hand's thumb and index pads.
    for body, side in (("port", "left_"), ("plug", "right_")):
        geoms = env.body_geoms(body)
        for finger in ("thumb", "index"):
            assert env.geoms_in_contact(env.body_geoms(f"{side}{finger}_tactile"), geoms), (body, finger)
    # The bases are randomised per arm.
    env.reset(seed=1)
    other = {s: T.copy() for s, T in env.T_world_bases.items()}
    env.reset(seed=0)
    assert all(not np.allclose(other[s], env.T_world_bases[s]) for s in env.sides)


@pytest.mark.parametrize(("blind", "low", "high"), [(False, 4, 4), (True, 0, 2)])
def test_experts(blind, low, high):
    """The privileged expert mates on these seeds; the blind one (nominal grasps), with both in-hand offsets
    unknown, mostly does not (the full rates over 100 episodes are in docs/envs.md)."""
    env = make("usb_mate")
    wins = 0
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        expert = env.make_expert(blind=blind)
        expert.reset()
        while True:
            obs, _, terminated, truncated, info = env.step(expert.act(obs))
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
    assert low <= wins <= high


def test_sata_policy_anchors_ten_sensors_to_their_own_palms(tmp_path):
    from lerobot.datasets import LeRobotDataset

    from sata.data.collect import collect
    from sata.kinematics import pose_features

    data, out = tmp_path / "data", tmp_path / "train"
    collect("usb_mate", 1, data, progress=False, env_overrides={"cameras": ("head",)})
    lerobot_train = Path(sys.executable).parent / "lerobot-train"
    env_vars = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp_path / "hf")}
    cmd = [str(lerobot_train), "--policy.type=sata", "--policy.method=sata", "--dataset.repo_id=local/sata_usb_mate",
           f"--dataset.root={data}", "--steps=2", "--batch_size=4", "--num_workers=0", "--policy.device=cpu",
           "--policy.push_to_hub=false", "--wandb.enable=false", "--save_freq=2", "--log_freq=1",
           f"--output_dir={out}"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, env=env_vars, timeout=900, check=False)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    model_dir = out / "checkpoints" / "000002" / "pretrained_model"
    assert json.loads((model_dir / "config.json").read_text())["urdf"] == "sata:auto"

    import lerobot_policy_sata  # noqa: F401
    from sata.policies.sata import SataPolicy

    policy = SataPolicy.from_pretrained(model_dir)
    assert policy.config.resolved_urdf == "sata:bimanual"
    ds = LeRobotDataset("local/sata_usb_mate", root=data)
    frames = [ds[i] for i in (0, len(ds) // 2, len(ds) - 1)]
    state = torch.stack([f["observation.state"] for f in frames])  # (3, 56) raw joint positions
    seen = {}

    def keep_poses(module, args):  # the tactile tokenizer's input: (images, poses)
        seen["poses"] = args[1]

    hook = policy.model.tactile.register_forward_pre_hook(keep_poses)
    batch = {k: torch.stack([f[k] for f in frames]) for k in frames[0] if k.startswith("observation.")}
    batch["observation.state"] = state
    with torch.no_grad():
        policy.model.tactile_tokens(batch)
    hook.remove()
    links = list(policy.config.tactile_features.values())
    assert len(links) == 10 and seen["poses"].shape[:2] == (3, 10)

    # The reference: the recording simulator's own model, the joints set to each state, MuJoCo's body poses.
    env = make("usb_mate", cameras=("head",))
    T_ref = np.zeros((3, 10, 4, 4))
    for b in range(3):
        env.set_robot_q(state[b].double().numpy())
        mujoco.mj_kinematics(env.model, env.data)
        for s, link in enumerate(links):
            side = link.split("_")[0] + "_"
            T_ref[b, s] = np.linalg.solve(body_pose(env.data, f"{side}palm"), body_pose(env.data, link))
    want = pose_features(torch.as_tensor(T_ref, dtype=torch.float64), policy.config.pose_rotation).float()
    torch.testing.assert_close(seen["poses"], want, atol=2e-5, rtol=0)
    # The two hands' sensors are anchored each to its own palm: the same finger of both hands reads nearly the
    # same pose (mirror hands in the same pinch), not poses 0.46 m apart.
    thumb_l, thumb_r = links.index("left_thumb_tactile"), links.index("right_thumb_tactile")
    assert torch.linalg.norm(seen["poses"][:, thumb_l, :3] - seen["poses"][:, thumb_r, :3], dim=-1).max() < 0.08


# ---- the observed expert: the plug's in-hand pose from touch and the hand's joints ----------------------


def test_plug_estimate_matches_mujoco_on_grasps_it_was_not_fitted_on():
    """The shipped estimator (fitted on the resets of seeds 0-399) against MuJoCo's pose of the plug in the right
    palm, on ten other seeds: within the errors the privileged expert tolerates (scripts/mate_belief_tolerance.py:
    all 20 episodes mated with 0.5 mm across and 2 deg of yaw), and far closer than the nominal grasp."""
    from scipy.spatial.transform import Rotation

    from sata.envs.usb_mate import PlugPoseEstimator

    env = make("usb_mate", cameras=())
    estimate = PlugPoseEstimator.for_env(env)
    est_err, nominal_err = [], []
    for seed in range(5000, 5010):
        obs, _ = env.reset(seed=seed)
        T_true = env.object_in_palm("plug", "right_")
        for T, errs in ((estimate(obs), est_err), (env.T_palm_plug_nominal, nominal_err)):
            d = np.linalg.solve(T_true, T)  # the error in the true plug's frame
            errs.append([*np.abs(d[:3, 3]) * 1e3, np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude())])
    est_err, nominal_err = np.array(est_err), np.array(nominal_err)  # (10, 4): |x|, |y|, |z| mm, angle deg
    assert est_err[:, 1].max() < 1.0 and est_err[:, 2].max() < 0.3 and est_err[:, 3].max() < 3.0, est_err
    assert est_err[:, 1].mean() < 0.5 * nominal_err[:, 1].mean()
    assert est_err[:, 3].mean() < 0.3 * nominal_err[:, 3].mean()


def test_observed_mate_expert_never_reads_the_plug_pose_and_mates():
    """Its actions are a function of the observations (the port's pose aside, which stands for the cameras): with
    the simulator's in-hand pose of the plug made unreadable inside the expert, it still mates."""
    env = make("usb_mate", cameras=())
    real = env.object_in_palm

    def guarded(body, side=None):
        if body == "plug":
            raise AssertionError("the observed expert read the plug's in-hand pose")
        return real(body, side)

    def call(fn, *args):
        env.object_in_palm = guarded
        try:
            return fn(*args)
        finally:
            env.object_in_palm = real

    obs, _ = env.reset(seed=5003)
    expert = call(env.make_expert, False, "observed")
    call(expert.reset)
    while True:
        obs, _, terminated, truncated, info = env.step(call(expert.act, obs))
        if terminated or truncated:
            break
    assert info["is_success"], info
    with pytest.raises(AssertionError, match="read the plug"):
        call(env.make_expert().reset)  # the guard works: the privileged expert reads it at once


def test_plug_estimator_refuses_a_grasp_it_was_not_fitted_for():
    env = make("usb_mate", cameras=(), plug_yaw_rad=0.3)
    with pytest.raises(ValueError, match=r"plug_yaw_rad=0.3 \(fitted at 0.17\).*fit_mate_plug_estimator"):
        env.make_expert(kind="observed")


def test_end_state_places_the_tip_against_mujocos_geoms():
    """``end_state``'s tip and axis error, against the plug's box geom and the port's plate as MuJoCo places
    them (the tip: the box's centre plus its half length along its x; the slot's axis: the port body's x), at
    reset and at the end of a privileged expert's mating (tip past the success depth, axes aligned)."""
    from sata.envs.usb_mate import PLUG_HALF_M

    env = make("usb_mate", cameras=())
    obs, _ = env.reset(seed=2)
    expert = env.make_expert()
    expert.reset()
    for step in range(1000):
        d = env.data
        plug, port = d.geom("plug_geom"), d.body("port")
        R_port = port.xmat.reshape(3, 3)
        tip_world = plug.xpos + plug.xmat.reshape(3, 3)[:, 0] * PLUG_HALF_M[0]
        tip_mm = 1000 * R_port.T @ (tip_world - port.xpos)
        cos = float(plug.xmat.reshape(3, 3)[:, 0] @ R_port[:, 0])
        end = env.end_state()
        np.testing.assert_allclose(end["tip_in_port_mm"], tip_mm, atol=0.01)
        assert abs(end["axis_error_deg"] - np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 0.01
        assert end["dropped"] is False
        if step == 0:
            assert end["tip_in_port_mm"][0] < -10  # at reset the plug is well outside the slot
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        if terminated or truncated:
            break
    assert info["is_success"]
    end = env.end_state()
    assert end["tip_in_port_mm"][0] >= 1000 * env.config.success_depth_m - 1e-6 and end["axis_error_deg"] < 5, end
