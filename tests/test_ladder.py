"""The learnability ladder's pieces: the privileged environment state (rung 0) against MuJoCo's own body poses,
and the observed card expert, whose actions must not depend on what the policy cannot observe."""

from __future__ import annotations

import numpy as np
import pytest

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata.envs import TASKS, make
from sata.envs.base import ENV_STATE_KEY


def _pose9_from_mujoco(data, body: str, frame: np.ndarray) -> np.ndarray:
    """MuJoCo's pose of ``body`` expressed in ``frame`` (4, 4, world), as position + rotation columns x, y."""
    b = data.body(body)
    T = np.eye(4)
    T[:3, :3] = b.xmat.reshape(3, 3)
    T[:3, 3] = b.xpos
    T_rel = np.linalg.inv(frame) @ T
    return np.concatenate([T_rel[:3, 3], T_rel[:3, 0], T_rel[:3, 1]])


@pytest.mark.parametrize("task", TASKS)
def test_privileged_state_is_mujocos_object_poses_in_the_base_frame(task):
    env = make(task, cameras=(), privileged_state=True)
    assert ENV_STATE_KEY in env.observation_space.spaces
    obs, _ = env.reset(seed=3)
    expert = env.make_expert()
    expert.reset()
    for _ in range(40):  # somewhere mid-approach: objects and hand have moved
        obs, *_ = env.step(expert.act(obs))
    s = obs[ENV_STATE_KEY]
    assert s.shape == env.observation_space[ENV_STATE_KEY].shape and s.dtype == np.float32
    d = env.data

    def frame(body: str) -> np.ndarray:
        T = np.eye(4)  # MuJoCo's pose of the body
        T[:3, :3] = d.body(body).xmat.reshape(3, 3)
        T[:3, 3] = d.body(body).xpos
        return T

    n = env.privileged_dim
    assert s.shape == (n + len(env.joint_names),)
    # The joint velocities close it: MuJoCo's qvel of each robot joint, in ROBOT_JOINTS order.
    qvel = [d.qvel[env.model.jnt_dofadr[env.model.joint(j).id]] for j in env.joint_names]
    np.testing.assert_allclose(s[n:], qvel, rtol=1e-6, atol=1e-6)
    assert np.abs(s[n:]).max() > 1e-3  # the arm is moving
    if task == "usb_mate":  # both held objects, each in its own hand's palm
        np.testing.assert_allclose(s[:9], _pose9_from_mujoco(d, "port", frame("left_palm")), atol=1e-5)
        np.testing.assert_allclose(s[9:18], _pose9_from_mujoco(d, "plug", frame("right_palm")), atol=1e-5)
    else:
        target = {"card_slide": "deck", "usb_insert": "port", "bulb_install": "socket"}[task]
        np.testing.assert_allclose(s[:9], _pose9_from_mujoco(d, target, frame("base")), atol=1e-5)
    if task == "card_slide":
        assert s[9] == pytest.approx(env.fan_target_rad) and s[10] == pytest.approx(d.qpos[env._hinge_q], abs=1e-6)
    elif task != "usb_mate":  # the held object in the palm: the in-hand pose
        held = {"usb_insert": "plug", "bulb_install": "bulb"}[task]
        np.testing.assert_allclose(s[9:18], _pose9_from_mujoco(d, held, frame("palm")), atol=1e-5)
    env.close()
    # Off by default: a dataset carries no privileged information unless asked to.
    assert ENV_STATE_KEY not in make(task, cameras=()).observation_space.spaces


def test_usb_mate_plug_in_port_is_mujocos_relative_pose():
    """``privileged_plug_in_port`` appends the plug's pose in the port body's frame, from MuJoCo's body poses;
    the first 18 entries and the joint velocities stay where they were."""
    env = make("usb_mate", cameras=(), privileged_state=True, privileged_plug_in_port=True, plug_postures=6)
    obs, _ = env.reset(seed=5)
    expert = env.make_expert()
    expert.reset()
    for _ in range(60):
        obs, *_ = env.step(expert.act(obs))
    s, d = obs[ENV_STATE_KEY], env.data
    assert env.privileged_dim == 27 and s.shape == (27 + len(env.joint_names),)
    T_port = np.eye(4)
    T_port[:3, :3], T_port[:3, 3] = d.body("port").xmat.reshape(3, 3), d.body("port").xpos
    np.testing.assert_allclose(s[18:27], _pose9_from_mujoco(d, "plug", T_port), atol=1e-5)
    T_palm = np.eye(4)
    T_palm[:3, :3], T_palm[:3, 3] = d.body("right_palm").xmat.reshape(3, 3), d.body("right_palm").xpos
    np.testing.assert_allclose(s[9:18], _pose9_from_mujoco(d, "plug", T_palm), atol=1e-5)
    qvel = [d.qvel[env.model.jnt_dofadr[env.model.joint(j).id]] for j in env.joint_names]
    np.testing.assert_allclose(s[27:], qvel, rtol=1e-6, atol=1e-6)
    env.close()


def _actions_until_contact(kind: str, seed: int, **config) -> list[np.ndarray]:
    env = make("card_slide", cameras=(), **config)
    obs, _ = env.reset(seed=seed)
    expert = env.make_expert(kind=kind)
    expert.reset()
    actions = []
    for _ in range(env.max_steps):
        if obs["observation.images.tactile_thumb"][..., 0].max() > 0:  # the pad has touched: touch now differs
            break
        actions.append(expert.act(obs))
        obs, _, term, trunc, _ = env.step(actions[-1])
        if term or trunc:
            break
    env.close()
    return actions


def test_observed_card_expert_cannot_see_the_hidden_deck_height_and_tilt():
    """Two episodes that differ only in the deck's hidden height and tilt (the same seed, so the same random
    draws, with those two half-widths set to zero in one of them): until the pad first touches the card the
    observed expert must act identically in both, while the privileged expert already acts differently."""
    seed = 4
    flat = {"deck_tilt_rad": 0.0, "deck_height_offset_m": 0.0}
    obs_a, obs_b = _actions_until_contact("observed", seed, **flat), _actions_until_contact("observed", seed)
    n = min(len(obs_a), len(obs_b))
    assert n > 30  # it approaches and descends for a while before it touches
    np.testing.assert_array_equal(np.array(obs_a[:n]), np.array(obs_b[:n]))
    priv_a, priv_b = _actions_until_contact("privileged", seed, **flat), _actions_until_contact("privileged", seed)
    m = min(len(priv_a), len(priv_b))
    assert np.abs(np.array(priv_a[:m]) - np.array(priv_b[:m])).max() > 1e-3


def test_observed_card_expert_succeeds_and_unknown_kinds_are_listed():
    env = make("card_slide", cameras=())
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        expert = env.make_expert(kind="observed")
        expert.reset()
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(expert.act(obs))
            done = term or trunc
        assert info["is_success"], (seed, info)
    with pytest.raises(ValueError, match="privileged, blind, observed"):
        env.make_expert(kind="oracle")
    env.close()
    usb = make("usb_insert", cameras=())
    with pytest.raises(ValueError, match="its experts: privileged, blind"):
        usb.make_expert(kind="observed")
    usb.close()
