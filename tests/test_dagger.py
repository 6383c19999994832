"""DAgger (sata.data.dagger): the labelling expert against the expert itself, its recovery rule against the task's
own geometry, and a round's dataset against what the fake env emits and the labeller returns."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fake_env import FakeEnv, FakeExpert, expected_action, factory

from sata.data.collect import collect, load_collection_metadata
from sata.data.dagger import DaggerActor, collect_dagger, round_summary


def test_every_task_config_round_trips_through_its_json():
    from sata import envs

    for task in envs.TASKS:
        cls = envs.task_class(task).config_class
        config = cls()
        assert cls.from_json_dict(config.to_json_dict()) == config, task
    with pytest.raises(ValueError, match=r"no field.*not_a_field"):
        envs.task_class("usb_mate").config_class.from_json_dict({"not_a_field": 1})


def _mate_expert(env, blind: bool):
    from sata.envs.usb_mate import MateExpert

    expert = MateExpert(env, blind=blind)
    for servo in (expert.port, expert.plug):
        servo.noise_m = servo.noise_rad = 0.0
    return expert


def test_a_resynced_labeller_on_the_experts_own_path_gives_the_experts_actions():
    """Driven by the expert's own commands, the labeller (resynced to each) must command what the expert does:
    resync's forward kinematics and the servo's inverse kinematics undo each other, and the phases follow the
    same state. The blind expert's in-hand belief is constant, so the two agree to rounding."""
    from sata import envs

    env = envs.make("usb_mate", cameras=())
    expert, labeller = _mate_expert(env, blind=True), _mate_expert(env, blind=True)
    env.reset(seed=3)
    expert.reset()
    labeller.reset()
    previous, worst, phases = None, 0.0, set()
    for _ in range(150):
        action = expert.act()
        if previous is not None:
            labeller.resync(previous)
        label = labeller.act()
        worst = max(worst, float(np.max(np.abs(label - action))))
        phases.add(labeller.phase)
        assert labeller.phase == expert.phase
        previous = action
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert worst < 1e-6, worst
    assert {"turn", "approach"} <= phases


def test_a_resynced_label_steps_from_the_learners_command_at_the_servos_speed():
    """A learner that commanded the palm 2 cm off: the label moves the tool from *that* command one step of the
    servo's free-space speed (speed_m_s * dt) toward the expert's target, not from the expert's own command."""
    from sata import envs
    from sata.robot import ARM_JOINTS

    env = envs.make("usb_mate", cameras=())
    u = env.unwrapped
    env.reset(seed=4)
    labeller = _mate_expert(env, blind=True)
    labeller.reset()
    start = labeller._p_plug_start.copy()  # the turn's target position (the plug turns where it is)
    own = labeller.act()  # the expert's own first command
    q0 = u.joint_names.index("right_arm_x")
    learner = own.copy()
    learner[q0] += 0.02  # the right palm commanded 2 cm along the arm's x
    labeller.resync(learner)
    label = labeller.act()

    def tool(action):
        q_arm = np.asarray(action[q0 : q0 + len(ARM_JOINTS)], dtype=np.float64)
        return (u.palm_for_arm_q(q_arm, side="right_") @ labeller.plug.tool_in_palm())[:3, 3]

    step = tool(label) - tool(learner)
    speed = labeller.plug.speed_m_s * u.dt_s
    assert np.linalg.norm(step) == pytest.approx(speed, rel=1e-6)
    toward = (start - tool(learner)) / np.linalg.norm(start - tool(learner))
    np.testing.assert_allclose(step / np.linalg.norm(step), toward, atol=1e-6)


def test_the_labellers_slot_frame_matches_the_tasks_tip_and_an_off_axis_push_backs_out():
    from sata import envs

    env = envs.make("usb_mate", cameras=())
    env.reset(seed=5)
    labeller = _mate_expert(env, blind=False)  # privileged: the true poses
    labeller.recover = True
    labeller.reset()
    tip_m, lateral_m, _ = labeller.plug_in_slot_frame()
    tip = env.unwrapped.tip_in_port()  # the task's own success geometry (MuJoCo body poses)
    assert tip_m == pytest.approx(tip[0], abs=1e-9)
    assert lateral_m == pytest.approx(np.linalg.norm(tip[1:]), abs=1e-9)
    assert lateral_m > labeller.off_axis_m  # at reset the plug is far from the slot
    labeller.phase, labeller.depth_m = "insert", 0.004  # as if a learner had pushed it in from there
    labeller.act()
    assert labeller.phase == "align" and labeller.depth_m == labeller.pre_m


class _LabellingExpert(FakeExpert):
    """The fake env's expert with DAgger's interface; it records the commands it is resynced to."""

    recover = False

    def __init__(self, env, blind):
        super().__init__(env, blind)
        self.resynced: list[tuple[int, int, np.ndarray]] = []

    def resync(self, action):
        self.resynced.append((self.env.seed, self.env.t, np.asarray(action).copy()))


class _Learner:
    def __init__(self, name="fake_learner", stop_at=None):
        self.name, self.stop_at, self.calls = name, stop_at, 0

    def reset(self):
        pass

    def __call__(self, obs):
        self.calls += 1
        if self.calls == self.stop_at:
            raise KeyboardInterrupt
        return (obs["observation.state"] * -1.0 + 7.0).astype(np.float32)  # never the label


def test_a_round_records_the_labels_resumes_and_the_next_round_appends(tmp_path, monkeypatch):
    from lerobot.datasets import LeRobotDataset

    steps = 4
    monkeypatch.setattr(FakeEnv, "make_expert", lambda self, blind=False: _LabellingExpert(self, blind))
    base = collect("usb_insert", 2, tmp_path / "base", env_factory=factory(steps=steps), progress=False)
    base_meta = (base / "meta" / "sata.json").read_bytes()
    def env_factory(task, task_config):
        return FakeEnv(task, steps=task_config["steps"])

    out = tmp_path / "aggregated"
    with pytest.raises(KeyboardInterrupt):  # cut off in the round's second episode
        collect_dagger(out, 3, data=base, learner=_Learner(stop_at=steps + 2), env_factory=env_factory,
                       progress=False)  # fmt: skip
    assert len(load_collection_metadata(out)["episodes"]) == 3  # the base's 2 and the round's first
    collect_dagger(out, 3, data=base, learner=_Learner(), env_factory=env_factory, progress=False)
    meta = load_collection_metadata(out)
    assert [e["seed"] for e in meta["episodes"]] == [0, 1, 2, 3, 4]  # the collection's next seeds
    assert [e.get("source") for e in meta["episodes"]] == ["expert"] * 2 + ["dagger"] * 3
    assert [r["round"] for r in meta["dagger"]["rounds"]] == [1]
    assert round_summary(meta, 1)["episodes"] == 3
    ds = LeRobotDataset("local/x", root=out)
    assert ds.meta.total_episodes == 5
    for i in range(len(ds)):
        item = ds[i]
        seed, t = int(meta["episodes"][int(item["episode_index"])]["seed"]), int(item["frame_index"])
        np.testing.assert_array_equal(item["action"].numpy(), expected_action(seed, t))  # the label, recorded
    assert (base / "meta" / "sata.json").read_bytes() == base_meta  # the demonstrations are not touched

    collect_dagger(out, 2, learner=_Learner(name="second"), env_factory=env_factory, progress=False)
    meta = load_collection_metadata(out)
    assert [r["round"] for r in meta["dagger"]["rounds"]] == [1, 2]
    assert [e.get("dagger_round") for e in meta["episodes"]] == [None, None, 1, 1, 1, 2, 2]
    assert LeRobotDataset("local/x", root=out).meta.total_episodes == 7
    assert json.loads((out / "meta" / "sata.json").read_text())["dagger"]["base"] == str(base)


def test_the_actor_runs_the_learner_and_resyncs_the_labeller_to_it():
    env = FakeEnv("usb_insert", steps=3)
    labeller, learner = _LabellingExpert(env, False), _Learner()
    actor = DaggerActor(labeller, learner, beta=0.0)
    obs, _ = env.reset(seed=9)
    actor.reset()
    ran = []
    for _ in range(3):
        label = actor.act(obs)
        np.testing.assert_array_equal(label, expected_action(9, env.t))
        action = actor.execute(obs, label)
        np.testing.assert_array_equal(action, obs["observation.state"] * -1.0 + 7.0)
        ran.append(action)
        obs, *_ = env.step(action)
    assert [t for _, t, _ in labeller.resynced] == [1, 2]
    for (_, _, got), want in zip(labeller.resynced, ran[:2], strict=True):
        np.testing.assert_array_equal(got, want)
    always_label = DaggerActor(_LabellingExpert(env, False), _Learner(), beta=1.0)
    obs, _ = env.reset(seed=9)
    always_label.reset()
    label = always_label.act(obs)
    np.testing.assert_array_equal(always_label.execute(obs, label), label)
    with pytest.raises(ValueError, match="beta"):
        DaggerActor(labeller, learner, beta=1.5)


def test_a_task_whose_expert_cannot_label_is_refused(tmp_path):
    from sata.data.dagger import make_labeller

    with pytest.raises(ValueError, match=r"cannot label.*usb_mate"):
        make_labeller(FakeEnv("usb_insert"))


def test_collections_from_distinct_seeds_merge_into_one_and_the_merge_is_not_resumed(tmp_path):
    import pyarrow.parquet as pq
    from lerobot.datasets import LeRobotDataset

    from sata.data.collect import CollectionMismatchError
    from sata.data.collect_parallel import merge_collections

    # a: recorded by two processes and merged from their shards, as `sata collect --workers 2` does
    a = collect("usb_insert", 2, tmp_path / "a", env_factory=factory(steps=3), progress=False, workers=2)
    b = collect("usb_insert", 3, tmp_path / "b", env_factory=factory(steps=3), seed_start=100, progress=False)
    a_files = {p.relative_to(a): p.read_bytes() for p in a.rglob("*") if p.is_file()}
    out = merge_collections([a, b], tmp_path / "ab")
    assert {p.relative_to(a): p.read_bytes() for p in a.rglob("*") if p.is_file()} == a_files  # read, not changed
    meta = load_collection_metadata(out)
    assert sorted(e["seed"] for e in meta["episodes"]) == [0, 1, 100, 101, 102]
    assert [m["episodes"] for m in meta["merged_from"]] == [2, 3]
    ds = LeRobotDataset("local/x", root=out)
    assert ds.meta.total_episodes == 5 and len(ds) == 15
    for path in (out / "meta" / "episodes").glob("chunk-*/file-*.parquet"):  # each row names its own file
        rows = pq.read_table(path, columns=["meta/episodes/file_index"]).column(0).to_pylist()
        assert set(rows) == {int(path.stem.split("-")[1])}
    again = merge_collections([out, collect("usb_insert", 1, tmp_path / "d", env_factory=factory(steps=3),
                                            seed_start=300, progress=False)], tmp_path / "abd")  # fmt: skip
    assert LeRobotDataset("local/x", root=again).meta.total_episodes == 6
    for i in range(len(ds)):
        item = ds[i]
        seed, t = meta["episodes"][int(item["episode_index"])]["seed"], int(item["frame_index"])
        np.testing.assert_array_equal(item["action"].numpy(), expected_action(seed, t))
    with pytest.raises(CollectionMismatchError, match="merged from"):  # resuming would reuse seeds
        collect("usb_insert", 6, out, env_factory=factory(steps=3), progress=False)
    with pytest.raises(CollectionMismatchError, match="seed 0 was used by both"):
        merge_collections([a, a], tmp_path / "aa")
    c = collect("usb_insert", 1, tmp_path / "c", env_factory=factory(steps=4), seed_start=200, progress=False)
    with pytest.raises(CollectionMismatchError, match="not the same collection"):
        merge_collections([a, c], tmp_path / "ac")
