"""A tiny stand-in for the ``sata.envs`` task contract (see docs/data.md): J = 4 joints, 8 x 8 cameras, two
8 x 6 tactile pads, a fixed number of steps. Everything it emits is a pure function of (seed, step), so tests
can recompute what a recorded frame must contain."""

from __future__ import annotations

import functools
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

J = 4
CAM = (8, 8, 3)
TACTILE = (8, 6, 3)
FINGERS = ("thumb", "index")
JOINTS = tuple(f"j{i}" for i in range(J))


def expected_obs(seed: int, t: int, cam_shape: tuple[int, int, int] = CAM) -> dict[str, np.ndarray]:
    rng = np.random.default_rng([seed, t])
    obs = {"observation.state": rng.uniform(-1, 1, J).astype(np.float32)}
    for cam in ("head", "wrist"):
        obs[f"observation.images.{cam}"] = rng.integers(0, 256, cam_shape, dtype=np.uint8)
    for f in FINGERS:
        obs[f"observation.images.tactile_{f}"] = rng.integers(0, 256, TACTILE, dtype=np.uint8)
    return obs


def expected_action(seed: int, t: int, blind: bool = False) -> np.ndarray:
    return (expected_obs(seed, t)["observation.state"] * 0.5 + (0.0 if blind else 0.25) + t).astype(np.float32)


class FakeExpert:
    def __init__(self, env: FakeEnv, blind: bool):
        self.env, self.blind, self.resets = env, blind, 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, obs: dict) -> np.ndarray:
        if self.env.interrupt_at == (self.env.seed, self.env.t):
            raise KeyboardInterrupt
        if self.env.crash_at == (self.env.seed, self.env.t):
            raise RuntimeError("simulated crash")
        return expected_action(self.env.seed, self.env.t, self.blind)


class FakeEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": []}
    fps = 30

    def __init__(self, task: str = "usb_insert", steps: int = 5, fail_seeds=(), interrupt_at=None, crash_at=None,
                 variant: str = "default", cam_shape=CAM):  # fmt: skip
        self.task, self.steps, self.fail_seeds = task, steps, set(fail_seeds)
        self.interrupt_at, self.crash_at, self.variant = interrupt_at, crash_at, variant
        self.task_description = f"do the {task}"
        self.cam_shape = tuple(cam_shape)
        image = {f"observation.images.{c}": spaces.Box(0, 255, self.cam_shape, np.uint8) for c in ("head", "wrist")}
        tactile = {f"observation.images.tactile_{f}": spaces.Box(0, 255, TACTILE, np.uint8) for f in FINGERS}
        self.observation_space = spaces.Dict(
            {"observation.state": spaces.Box(-np.inf, np.inf, (J,), np.float32), **image, **tactile}
        )
        self.action_space = spaces.Box(-np.inf, np.inf, (J,), np.float32)
        self.seed, self.t = None, 0
        self.seeds_reset: list[int] = []

    def dataset_metadata(self) -> dict:
        return {
            "urdf": "<robot name='fake'/>",
            "joint_names": list(JOINTS),
            "base_link": "palm",
            "tactile_sensors": {f"observation.images.tactile_{f}": f"{f}_tactile" for f in FINGERS},
            "task": self.task,
            "task_config": {"variant": self.variant, "steps": self.steps},
        }

    def make_expert(self, blind: bool = False) -> FakeExpert:
        return FakeExpert(self, blind)

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        self.seed, self.t = seed, 0
        self.seeds_reset.append(seed)
        return expected_obs(seed, 0, self.cam_shape), {}

    def step(self, action):
        self.t += 1
        done = self.t >= self.steps
        success = done and self.seed not in self.fail_seeds
        info = {
            "is_success": success,
            "first_contact_success": success,
            "completion_time_s": self.t / self.fps if success else float("nan"),
            "end_event": ("inserted" if success else "dropped") if done else None,
        }
        return expected_obs(self.seed, self.t, self.cam_shape), float(success), done, False, info


def factory(**kwargs):
    """An ``env_factory`` for ``collect``/``render_episode``: ``factory(fail_seeds={2})``."""

    return functools.partial(FakeEnv, **kwargs)  # picklable: parallel collection sends it to its workers


def fake_envs_module(**kwargs):
    """A stand-in for the ``sata.envs`` package (``TASKS``, ``make``) to put into ``sys.modules``."""
    import types

    mod = types.ModuleType("sata.envs")
    mod.TASKS = ("usb_insert", "bulb_install", "card_slide")

    def make(task: str, **overrides):
        if task not in mod.TASKS:
            raise ValueError(f"unknown task {task!r}")
        return FakeEnv(task, **{**kwargs, **overrides})

    mod.make = make
    return mod
