"""Every registered task: it builds, resets with a seed, matches its declared observation spec, stays finite
under zero and random actions, passes gymnasium's check_env, reads touch exactly where MuJoCo has pad contacts,
replays a seed exactly, and its scripted expert succeeds; the arm's inverse kinematics
agrees with MuJoCo's palm pose."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import sata  # noqa: F401  (MUJOCO_GL before mujoco)
from sata.envs import TASKS, make
from sata.robot import HAND_BASE_LINK, ROBOT_JOINTS

# Seeds from the collection range on which each task's expert is expected to succeed (it succeeds on at least
# 95% of seeds; these are the first seeds, not picked).
EXPERT_SEEDS = (0, 1, 2)


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = make(request.param)
    yield e
    e.close()


def _pad_in_contact(env) -> dict[str, bool]:
    """Sensor link (finger on one arm: "thumb"; on two: "left_thumb") -> whether MuJoCo lists a contact on it."""
    m, d = env.model, env.data
    touching = {link.removesuffix("_tactile"): False for link in env.sensor_links}
    for k in range(d.ncon):
        c = d.contact[k]
        for g in (c.geom1, c.geom2):
            body = m.body(m.geom_bodyid[g]).name
            if body.endswith("_tactile") and c.dist < 0:
                touching[body.removesuffix("_tactile")] = True
    return touching


def test_spaces_and_observations(env):
    obs, info = env.reset(seed=3)
    assert set(obs) == set(env.observation_space.spaces)
    for key, space in env.observation_space.spaces.items():
        assert obs[key].shape == space.shape and obs[key].dtype == space.dtype, key
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (len(env.joint_names),)
    for k in ("is_success", "first_contact_success", "completion_time_s", "end_event"):
        assert k in info
    meta = env.dataset_metadata()
    assert meta["base_link"] == HAND_BASE_LINK and meta["joint_names"] == list(env.joint_names)
    assert set(meta["tactile_links"]) == {k for k in obs if k.startswith("observation.images.tactile_")}


def test_touch_is_read_exactly_where_pads_touch(env):
    obs, _ = env.reset(seed=4)
    expert = env.make_expert()
    expert.reset()
    seen_touch = set()
    for step in range(150):
        touching = _pad_in_contact(env)
        for f in touching:
            depth = obs[f"observation.images.tactile_{f}"][..., 0]
            # MuJoCo's own contact list is the reference: a pad reads depth iff it is in contact.
            assert (depth.max() > 0) == touching[f], (step, f, touching, depth.max())
            if touching[f]:
                seen_touch.add(f)
        obs, _, term, trunc, _ = env.step(expert.act(obs))
        if term or trunc:
            break
    assert seen_touch, "no pad touched anything in 150 expert steps"


def test_grasp_tasks_hold_their_object_by_the_pads(env):
    if env.grasped_body is None:
        pytest.skip(f"{env.name} starts without a grasp")
    env.reset(seed=5)
    touching = _pad_in_contact(env)
    assert touching["thumb"] and touching["index"], touching
    assert not (touching["ring"] or touching["little"]), touching


@pytest.mark.parametrize("kind", ["zero", "random"])
def test_zero_and_random_actions_stay_finite(env, kind):
    env.reset(seed=6)
    rng = np.random.default_rng(0)
    for _ in range(150):
        if kind == "zero":
            a = np.zeros(env.action_space.shape, np.float32)
        else:
            a = rng.uniform(env.joint_low, env.joint_high).astype(np.float32)
        _, _, term, trunc, _ = env.step(a)
        assert np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(env.data.qvel))
        robot = np.zeros(env.model.nv, bool)
        robot[env.robot._vadr] = True
        assert np.abs(env.data.qvel[robot]).max() < 500.0  # rad/s or m/s: nothing explodes
        # The free objects, struck by a hand driven to random targets, spin fast for a step or two (usb_mate's
        # 8 g port body reached 598 rad/s on two isolated steps of this test), but stay bounded.
        assert np.abs(env.data.qvel[~robot]).max() < 2000.0
        if term or trunc:
            env.reset(seed=7)


def test_same_seed_same_episode(env):
    def episode():
        obs, _ = env.reset(seed=11)
        expert = env.make_expert()
        expert.reset()
        frames = [obs]
        for _ in range(20):
            obs, *_ = env.step(expert.act(obs))
            frames.append(obs)
        return frames, env.task_state()

    (a, sa), (b, sb) = episode(), episode()
    assert sa == sb
    for fa, fb in zip(a, b, strict=True):
        for k in fa:
            np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)


def test_gymnasium_check_env_passes(env):
    """gymnasium's own checker (spaces, reset/step signatures, seeding and determinism of obs and info) finds
    nothing but its advice to normalise the action space (ours is in joint units by contract)."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    other = [str(w.message) for w in caught if "symmetric and normalized space" not in str(w.message)]
    assert not other, other


def test_every_geom_is_where_its_model_puts_it(env):
    """After reset (which may move geoms per episode by writing ``model.geom_pos``/``geom_quat``), each geom's
    world pose in MuJoCo's data is its body's pose composed with the model's geom offset. A geom that MuJoCo's
    compiler flagged as sharing its body's frame ignores a later geom_pos: card_slide's target marker sat at the
    deck's centre, inside the deck, in every dataset before session 11."""
    import mujoco

    for seed in (0, 1):
        env.reset(seed=seed)
        m, d = env.model, env.data
        for g in range(m.ngeom):
            b = m.geom_bodyid[g]
            R_body = d.xmat[b].reshape(3, 3)
            R_geom = np.zeros(9)
            mujoco.mju_quat2Mat(R_geom, m.geom_quat[g])
            where = f"{env.name} seed {seed}: geom {m.geom(g).name or g}"
            np.testing.assert_allclose(d.geom_xpos[g], d.xpos[b] + R_body @ m.geom_pos[g], atol=1e-9, err_msg=where)
            np.testing.assert_allclose(d.geom_xmat[g].reshape(3, 3), R_body @ R_geom.reshape(3, 3), atol=1e-9,
                                       err_msg=where)  # fmt: skip


def test_card_target_marker_is_at_the_target_corner_and_in_view():
    """The green marker lies (1 mm under the card) where the card's far corner comes to rest at the target fan
    angle: the reference is MuJoCo's own card geom with the hinge turned to the target. The head camera sees it
    at the policy's 64 x 64."""
    import mujoco

    env = make("card_slide")
    m = env.model
    marker, card = m.geom("target_marker").id, m.geom("card_geom").id
    hx, hy, hz = m.geom_size[card]
    for seed in (1_000_000, 1_000_001, 1_000_002, 1_000_003):
        obs, _ = env.reset(seed=seed)
        head = obs["observation.images.head"].astype(int)  # (64, 64, 3)
        green = (head[..., 1] > 150) & (head[..., 0] < 100) & (head[..., 2] < 100)
        assert green.sum() >= 2, (seed, int(green.sum()))
        d = mujoco.MjData(m)
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = env.data.qpos, env.data.mocap_pos, env.data.mocap_quat
        d.qpos[m.jnt_qposadr[m.joint("card_hinge").id]] = env.fan_target_rad
        mujoco.mj_forward(m, d)
        R_card = d.geom_xmat[card].reshape(3, 3)
        far_corner_bottom = d.geom_xpos[card] + R_card @ np.array([hx, -hy, -hz])
        deck_normal = d.xmat[m.body("deck").id].reshape(3, 3)[:, 2]
        np.testing.assert_allclose(env.data.geom_xpos[marker], far_corner_bottom - 0.001 * deck_normal, atol=1e-6)
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds(task):
    env = make(task, cameras=())
    for seed in EXPERT_SEEDS:
        obs, info = env.reset(seed=seed)
        expert = env.make_expert()
        expert.reset()
        done, progress, best_fan, touched = False, [info["progress"]], 0.0, False
        if task == "card_slide":  # at reset the card lies flat and nothing touches it: the whole target to go
            start = env.end_state()
            assert not start["thumb_on_card"]
            assert start["first_touch_in_card_mm"] is None
            assert start["fan_error_deg"] == pytest.approx(-math.degrees(env.fan_target_rad), abs=0.5)
        while not done:
            obs, _, term, trunc, info = env.step(expert.act(obs))
            done = term or trunc
            progress.append(info["progress"])
            if task == "card_slide" and not done:
                best_fan = max(best_fan, env.fan_angle() / env.fan_target_rad)
                assert info["progress"] == pytest.approx(min(best_fan, 1.0), abs=1e-9)
                touched |= env.end_state()["thumb_on_card"]
        assert info["is_success"], (seed, info)
        if task == "card_slide":  # success is the thumb lifted off with the card within tolerance of the target
            end = env.end_state()
            assert touched and not end["thumb_on_card"]
            assert abs(end["fan_error_deg"]) <= end["fan_tol_deg"] == env.config.fan_tol_deg
            # The pad lifts off above the press point it dragged by (74, -31.5) mm in the card frame, nothing else
            # touching: the reference is the expert's own target, PRESS_IN_CARD_M.
            from sata.envs.card_slide import PRESS_IN_CARD_M

            assert end["pad_in_card_mm"] == pytest.approx([1000 * v for v in PRESS_IN_CARD_M], abs=2.0)
            # It landed there too (the privileged expert descends along the card's normal onto the press point).
            assert end["first_touch_in_card_mm"] == pytest.approx([1000 * v for v in PRESS_IN_CARD_M], abs=2.0)
            assert not end["other_finger_on_card"] and not end["hand_on_obstacle"]
        assert 0 < info["completion_time_s"] <= env.config.episode_s
        # Graded progress: 0 at reset, never decreasing, 1 at success.
        assert progress[0] == 0.0 and progress[-1] == 1.0
        assert all(b >= a for a, b in itertools.pairwise(progress))
    env.close()


def _privileged_expert_episode(env, obs) -> dict:
    """Runs the task's privileged expert from ``obs`` (just after a reset) to the episode's end; its last info."""
    expert = env.make_expert()
    expert.reset()
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(expert.act(obs))
        done = term or trunc
    return info


def test_card_press_offset_moves_where_the_expert_lands_and_nothing_else():
    """``press_offset_m``: each episode's press point is drawn within the half-widths around PRESS_IN_CARD_M, the
    privileged expert lands and lifts off there (MuJoCo's pad position in the card frame), and the default draws
    nothing: its episodes (deck, target) are those of a config without the field."""
    from sata.envs.card_slide import PRESS_IN_CARD_M

    half = (0.008, 0.012)
    plain, varied = make("card_slide", cameras=()), make("card_slide", cameras=(), press_offset_m=half)
    points = []
    for seed in (0, 1):
        plain.reset(seed=seed)
        obs, _ = varied.reset(seed=seed)
        assert plain.press_in_card_m.tolist() == list(PRESS_IN_CARD_M)
        press = varied.press_in_card_m
        assert np.all(np.abs(press - PRESS_IN_CARD_M) <= half) and not np.allclose(press, PRESS_IN_CARD_M)
        points.append(press)
        # The same deck and target: the press point is drawn after them.
        assert varied.deck_params["xy"] == plain.deck_params["xy"]
        assert varied.fan_target_rad == plain.fan_target_rad
        info = _privileged_expert_episode(varied, obs)
        end = varied.end_state()
        assert info["is_success"], (seed, end)
        assert end["first_touch_in_card_mm"] == pytest.approx(1000 * press, abs=2.0)
        assert end["pad_in_card_mm"] == pytest.approx(1000 * press, abs=2.0)
    assert not np.allclose(points[0], points[1])
    plain.close()
    varied.close()


def test_card_press_point_moves_where_the_expert_lands_and_is_checked():
    """``press_point_m``: the nominal press point itself. Moved inward, the episode's press point is it (no offset
    drawn), the privileged expert lands and lifts off there (MuJoCo's pad position in the card frame, the
    reference), the deck and target are the default config's, and the robot starts above it on the nominal deck;
    a point off the card is refused by name."""
    from sata.envs.card_slide import CARD_HALF_M, PRESS_IN_CARD_M

    point = (0.060, -0.0315)
    plain, moved = make("card_slide", cameras=()), make("card_slide", cameras=(), press_point_m=point)
    assert plain.config.press_point_m == PRESS_IN_CARD_M
    plain.reset(seed=0)
    obs, _ = moved.reset(seed=0)
    assert moved.press_in_card_m.tolist() == list(point)
    assert moved.deck_params["xy"] == plain.deck_params["xy"] and moved.fan_target_rad == plain.fan_target_rad
    # The start: the pad above the new point, so 14 mm nearer the pivot than the default's start (along the card).
    start_moved, start_plain = moved.pad_in_card(), plain.pad_in_card()
    assert start_plain[0] - start_moved[0] == pytest.approx(PRESS_IN_CARD_M[0] - point[0], abs=0.004)
    info = _privileged_expert_episode(moved, obs)
    end = moved.end_state()
    assert info["is_success"], end
    assert end["first_touch_in_card_mm"] == pytest.approx([1000 * v for v in point], abs=2.0)
    assert end["pad_in_card_mm"] == pytest.approx([1000 * v for v in point], abs=2.0)
    plain.close()
    moved.close()
    for bad in ((2 * CARD_HALF_M[0] + 0.001, -0.03), (0.06, 0.005)):
        with pytest.raises(ValueError, match=r"press_point_m .*expected a point on the card"):
            make("card_slide", cameras=(), press_point_m=bad)
    with pytest.raises(ValueError, match=r"press_offset_m .*half-widths >= 0"):
        make("card_slide", cameras=(), press_offset_m=(-0.001, 0.0))


def test_hold_after_success_records_what_follows_without_changing_the_outcome():
    """With ``hold_after_success_s`` the episode runs that many control steps past success; until success it is
    step for step the same episode as without (the reference), and its outcome metrics are those of the
    success step. Stepping past the hold raises, as after any ending."""
    task = "card_slide"
    ref = make(task, cameras=())
    held = make(task, cameras=(), hold_after_success_s=0.5)
    obs_r, _ = ref.reset(seed=0)
    obs_h, _ = held.reset(seed=0)
    er, eh = ref.make_expert(), held.make_expert()
    er.reset()
    eh.reset()
    steps_r = 0
    while True:
        a = er.act(obs_r)
        np.testing.assert_array_equal(a, eh.act(obs_h))
        obs_r, _, term_r, trunc_r, info_r = ref.step(a)
        obs_h, _, term_h, trunc_h, info_h = held.step(a)
        steps_r += 1
        np.testing.assert_array_equal(obs_r["observation.state"], obs_h["observation.state"])
        if term_r or trunc_r:
            break
        assert not term_h
    assert info_r["is_success"] and not term_h  # the reference ended at success, the held episode goes on
    extra = 0
    while not (term_h or trunc_h):
        obs_h, _, term_h, trunc_h, info_h = held.step(eh.act(obs_h))
        extra += 1
        for key in ("is_success", "completion_time_s", "first_contact_success", "end_event"):
            assert info_h[key] == info_r[key], key
    assert extra == round(0.5 * held.fps)
    assert info_h["time_s"] == pytest.approx((steps_r + extra) * held.dt_s)
    with pytest.raises(RuntimeError, match="ended"):
        held.step(eh.act(obs_h))
    ref.close()
    held.close()


def test_arm_ik_matches_mujoco():
    env = make(TASKS[0], cameras=())
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = env.robot.q
        q[:3] = rng.uniform(-0.2, 0.2, 3)
        q[3:6] = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        env.set_robot_q(q)
        T = env.palm_pose()  # MuJoCo's palm pose is the reference
        np.testing.assert_allclose(env.palm_for_arm_q(q[:6]), T, atol=1e-9)
        q_ik = env.arm_q_for_palm(T, q_near=q[:6])
        np.testing.assert_allclose(q_ik, q[:6], atol=1e-9)
    env.close()


GRASP_TASKS = tuple(t for t in TASKS if t != "card_slide")


@pytest.mark.parametrize("task", GRASP_TASKS)
def test_arm_start_moves_the_task_in_the_arm_frame_and_not_in_the_hand_frame(task):
    """arm_start_m (the transfer experiment's regions on the grasp tasks) moves the hand, the pads and the socket
    or port by the same vector in the arm's base frame, read from MuJoCo's bodies, and changes nothing in the hand
    frame: the pads' poses in the palm and the tactile images are those of the unmoved episode."""
    shift = np.array([0.02, 0.08, -0.01])
    e0, e1 = make(task, cameras=()), make(task, cameras=(), arm_start_m=tuple(shift))
    assert e0.starts_from_grasp
    o0, _ = e0.reset(seed=7)
    o1, _ = e1.reset(seed=7)
    J = len(ROBOT_JOINTS)  # one arm's joints; two arms: left_ then right_
    arms = [slice(J * k, J * k + 3) for k in range(len(e0.sides))]  # each arm's x, y, z joints (ARM_JOINTS first)
    for arm, side in zip(arms, e0.sides, strict=True):
        np.testing.assert_allclose(o1["observation.state"][arm] - o0["observation.state"][arm], shift, atol=1e-6)
        for link in (n for n in e0.sensor_links if n.startswith(side)):
            in_palm = [np.linalg.solve(e.palm_pose(side), e.body_pose(link)) for e in (e0, e1)]
            np.testing.assert_allclose(in_palm[1], in_palm[0], atol=1e-9)
            in_base = [np.linalg.solve(e.T_world_bases[side], e.body_pose(link)) for e in (e0, e1)]
            np.testing.assert_allclose(in_base[1][:3, 3] - in_base[0][:3, 3], shift, atol=1e-9)
            np.testing.assert_allclose(in_base[1][:3, :3], in_base[0][:3, :3], atol=1e-9)
    rest = np.ones(len(e0.joint_names), bool)
    for arm in arms:
        rest[arm] = False
    np.testing.assert_allclose(o1["observation.state"][rest], o0["observation.state"][rest], atol=1e-9)
    fixture = {"bulb_install": "socket", "usb_insert": "port"}.get(task)  # usb_mate: the port is in the left hand
    if fixture is not None:
        in_base = [np.linalg.solve(e.T_world_bases[""], e.body_pose(fixture)) for e in (e0, e1)]
        np.testing.assert_allclose(in_base[1][:3, 3] - in_base[0][:3, 3], shift, atol=1e-9)
    for key in (k for k in o0 if "tactile" in k):
        np.testing.assert_array_equal(o1[key], o0[key])
    e0.close()
    e1.close()


def test_arm_start_offset_is_drawn_per_episode_within_its_half_widths():
    half = np.array([0.05, 0.05, 0.03])
    env = make("usb_insert", cameras=(), arm_start_m=(0.0, -0.08, 0.0), arm_start_offset_m=tuple(half))
    starts = np.array([env.reset(seed=s)[0]["observation.state"][:3] for s in range(8)])
    assert np.all(np.abs(starts - [0.0, -0.08, 0.0]) <= half + 1e-9)
    assert np.ptp(starts, axis=0).min() > 0.01  # it varies between episodes in every axis
    np.testing.assert_allclose(env.reset(seed=3)[0]["observation.state"][:3], starts[3])  # and is the seed's
    env.close()


def test_a_task_that_does_not_start_from_a_grasp_refuses_an_arm_start():
    with pytest.raises(ValueError, match=r"card_slide: arm_start_m .*base_pos_m.*bulb_install"):
        make("card_slide", cameras=(), arm_start_m=(0.0, 0.05, 0.0))
    with pytest.raises(ValueError, match="half-widths >= 0"):
        make("usb_insert", cameras=(), arm_start_offset_m=(0.0, -0.01, 0.0))
