"""DART noise injection (sata.data.dart): the noise against the Ornstein-Uhlenbeck formulas (stationary std, lag-one
correlation 1 - dt/tau, exact decay in a quiet phase), which joints it touches, and a collection's labels against
what the fake env's expert returns while the env runs the noisy command."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from fake_env import FakeEnv, expected_action

from sata.data.collect import CollectionMismatchError, collect, load_collection_metadata
from sata.data.dart import DartExpert, DartNoise

ARMS = [f"{s}arm_{j}" for s in ("left_", "right_") for j in ("x", "y", "z", "yaw", "pitch", "roll")]
NAMES = [*ARMS[:6], "left_thumb_a", *ARMS[6:], "right_index_a"]  # two arms and a finger joint each


class _Expert:
    def __init__(self, n: int, phase: str | None = "approach"):
        self.n = n
        if phase is not None:
            self.phase = phase

    def reset(self):
        pass

    def act(self, obs=None):
        return np.zeros(self.n, dtype=np.float32)


def _env(seed=5, dt_s=1 / 30, low=-10.0, high=10.0):
    n = len(NAMES)
    return SimpleNamespace(joint_names=NAMES, dt_s=dt_s, episode_seed=seed, joint_low=np.full(n, low),
                           joint_high=np.full(n, high))  # fmt: skip


def _noise_run(dart: DartExpert, steps: int) -> np.ndarray:
    """(steps, J) executed minus label."""
    out = np.empty((steps, len(NAMES)))
    for t in range(steps):
        label = dart.act({})
        out[t] = dart.execute({}, label) - label
    return out


def test_the_noise_is_ou_with_the_configured_std_on_the_arm_joints_only():
    noise = DartNoise(0.002, 0.02, tau_s=0.3)
    dart = DartExpert(_env(), _Expert(len(NAMES)), noise)
    dart.reset()
    d = _noise_run(dart, 20000)
    fingers = [NAMES.index("left_thumb_a"), NAMES.index("right_index_a")]
    assert np.all(d[:, fingers] == 0.0)  # the grasp is left alone
    m = [NAMES.index(n) for n in ARMS if n.endswith(("_x", "_y", "_z"))]
    rad = [NAMES.index(n) for n in ARMS if n.endswith(("yaw", "pitch", "roll"))]
    assert d[:, m].std() == pytest.approx(0.002, rel=0.06)  # stationary from the first step: std over all of it
    assert d[:, rad].std() == pytest.approx(0.02, rel=0.06)
    a = (1 / 30) / 0.3
    lag1 = np.mean([np.corrcoef(d[:-1, j], d[1:, j])[0, 1] for j in m + rad])
    assert lag1 == pytest.approx(1 - a, abs=0.01)  # an OU step x' = (1 - a) x + ...: correlated, not white
    dart.reset()  # the same episode seed: the same noise
    np.testing.assert_array_equal(_noise_run(dart, 50), d[:50])
    other = DartExpert(_env(seed=6), _Expert(len(NAMES)), noise)
    other.reset()
    assert not np.allclose(_noise_run(other, 50), d[:50])


def test_in_a_quiet_phase_the_noise_decays_exactly_and_the_command_is_clipped():
    expert = _Expert(len(NAMES))
    dart = DartExpert(_env(), expert, DartNoise(0.002, 0.02, tau_s=0.3, quiet_phases=("insert",)))
    dart.reset()
    before = _noise_run(dart, 30)[-1]
    expert.phase = "insert"
    after = _noise_run(dart, 10)
    a = (1 / 30) / 0.3
    np.testing.assert_allclose(after[-1], before * (1 - a) ** 10, rtol=1e-6, atol=1e-9)  # the command is float32
    clipped = DartExpert(_env(low=-1e-4, high=1e-4), _Expert(len(NAMES)), DartNoise(0.002, 0.02))
    clipped.reset()
    assert np.abs(_noise_run(clipped, 100)).max() <= 1e-4 + 1e-9  # within the joints' limits


def test_bad_settings_are_refused_with_what_was_expected():
    with pytest.raises(ValueError, match="noise_m >= 0"):
        DartNoise(-0.001, 0.01)
    with pytest.raises(ValueError, match=r"no arm joint.*\['j0'"):
        DartExpert(SimpleNamespace(joint_names=["j0", "j1"], dt_s=0.03), _Expert(2), DartNoise(0.001, 0.01))
    dart = DartExpert(_env(), _Expert(len(NAMES), phase=None), DartNoise(0.001, 0.01, quiet_phases=("insert",)))
    with pytest.raises(ValueError, match=r"quiet_phases \['insert'\].*_Expert has none"):
        dart.reset()
    assert DartNoise.from_json(DartNoise(0.001, 0.01, 0.2, ("insert",)).to_json()) == DartNoise(
        0.001, 0.01, 0.2, ("insert",)
    )


def test_usb_mate_perturbs_its_twelve_arm_joints():
    from sata import envs

    env = envs.make("usb_mate", cameras=())
    dart = DartExpert(env, env.unwrapped.make_expert(), DartNoise(0.001, 0.01))
    names = [env.unwrapped.joint_names[i] for i in dart._idx]
    assert sorted(names) == sorted(ARMS)


class _ArmEnv(FakeEnv):
    """The fake env with an arm (joints arm_x, arm_yaw and two fingers) and a record of the commands it ran."""

    ran: list[tuple[int, int, np.ndarray]] = []  # noqa: RUF012 (a class-level log the test reads)
    joint_names = ("arm_x", "arm_yaw", "finger_a", "finger_b")
    dt_s = 1 / 30
    joint_low, joint_high = np.full(4, -np.inf), np.full(4, np.inf)

    @property
    def episode_seed(self):
        return self.seed

    def step(self, action):
        _ArmEnv.ran.append((self.seed, self.t, np.asarray(action).copy()))
        return super().step(action)


def _arm_env(task="usb_insert", **kwargs):
    return _ArmEnv(task, steps=4)


def test_a_dart_collection_records_the_clean_labels_and_its_noise(tmp_path):
    from lerobot.datasets import LeRobotDataset

    _ArmEnv.ran.clear()
    noise = DartNoise(0.01, 0.1, tau_s=0.2)
    out = collect("usb_insert", 2, tmp_path / "d", env_factory=_arm_env, progress=False, dart=noise)
    meta = load_collection_metadata(out)
    assert meta["expert"]["dart"] == noise.to_json()
    ds = LeRobotDataset("local/x", root=out)
    for i in range(len(ds)):
        item = ds[i]
        seed, t = int(meta["episodes"][int(item["episode_index"])]["seed"]), int(item["frame_index"])
        np.testing.assert_array_equal(item["action"].numpy(), expected_action(seed, t))  # the clean label
    ran = {(s, t): a for s, t, a in _ArmEnv.ran}
    for (seed, t), action in ran.items():
        d = action - expected_action(seed, t)
        assert d[2] == d[3] == 0.0 and abs(d[0]) > 0 and abs(d[1]) > 0  # the arm ran with noise, the fingers not
    with pytest.raises(CollectionMismatchError, match="dart"):  # resuming with other noise would mix two datasets
        collect("usb_insert", 3, out, env_factory=_arm_env, progress=False, dart=DartNoise(0.02, 0.1, tau_s=0.2))
