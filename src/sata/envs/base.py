"""The common part of the simulated tasks: a gymnasium environment around ``SimRobot`` with the observation
and action contract of README.md, per-episode randomisation of the arm's base, the time limit, and the paper's
episode metrics (success, first-contact success, completion time).

A task subclasses ``SataEnv`` and provides: ``add_objects(spec)`` (its bodies, before the model compiles),
``reset_task(rng)`` (places the robot and objects, acquires the grasp), ``evaluate()`` (one ``TaskEvents`` per
control step) and ``make_expert(blind)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

import sata
from sata.envs.arm import arm_q_for_palm, palm_in_world
from sata.robot import ARM_JOINTS, HAND_BASE_LINK, bimanual_urdf_path, hand_urdf_path
from sata.sim.robot import SimConfig, SimRobot, _look_quat


@dataclass(frozen=True)
class TaskConfig:
    """What every task randomises and how long it runs; tasks extend it with their own fields."""

    sim: SimConfig = field(default_factory=SimConfig)
    episode_s: float = 8.0  # time limit (s): the episode is truncated after episode_s * control_hz steps
    cameras: tuple[str, ...] = ("head", "wrist")
    # The arm's base is placed at the nominal pose plus a uniform offset (m) and yaw (rad), per episode, so
    # that world-frame and hand-frame poses differ between episodes (the world-frame ablation needs this).
    base_pos_m: tuple[float, float, float] = (0.0, 0.0, 0.35)
    base_offset_m: tuple[float, float, float] = (0.05, 0.05, 0.03)  # half-widths of the uniform offset
    base_yaw_rad: float = 0.5  # half-width of the uniform yaw
    # The arm's start posture, on the tasks that start from a grasp and place their objects from it
    # (``SataEnv.starts_from_grasp``: bulb_install, usb_insert, usb_mate): the palm's position in its arm's base
    # frame (the arm's prismatic joints x, y, z, m) at reset is arm_start_m plus a uniform offset with half-widths
    # arm_start_offset_m, drawn per episode after the base's pose (only when an offset is non-zero, so that zero
    # leaves every other draw as it was). The socket or port then moves with the hand in the arm's frame: the
    # poses of the pads in the arm's root frame (``sata_world``) and the arm's joint state change, those in the
    # hand frame do not. The transfer experiment's regions on those tasks (``transfer_regions``); moving the base
    # (base_pos_m) moves these scenes whole and changes no observation. Two arms: each arm's own base frame.
    arm_start_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    arm_start_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # half-widths of the uniform offset
    # First-contact success: after the first contact, the task's progress (m) may not fall back by more
    # than this (backing off to re-approach). Contact itself may flicker while an object slides along a wall.
    backoff_m: float = 0.002
    # Add ``observation.environment_state`` to the observations: the task's privileged low-dimensional state
    # (``SataEnv.privileged_state``). Off by default, so datasets carry no information a deployed policy could
    # not have; on for the learnability ladder's rung 0 (the pipeline's ceiling, docs/experiments.md).
    privileged_state: bool = False
    # Keep stepping this long after success before the episode terminates (s). The outcome and its metrics are
    # fixed at the success step; later failures are ignored. For recording demonstrations: an episode that ends
    # the moment the thumb lifts off (or the plug seats) holds only a few frames of what comes after reaching the
    # goal, and the chunks of its last steps are padding, so a policy never learns to stop (it drags the card on
    # past the target, which no demonstration shows). Evaluation keeps 0: the episode ends at success.
    hold_after_success_s: float = 0.0

    def __post_init__(self) -> None:
        """Refuses values no episode can run with, naming the field and what it expects."""
        name = type(self).__name__
        if not self.episode_s > 0:
            raise ValueError(f"{name}.episode_s = {self.episode_s}: expected a time limit > 0 s")
        if not self.hold_after_success_s >= 0:
            raise ValueError(f"{name}.hold_after_success_s = {self.hold_after_success_s}: expected seconds >= 0")
        if self.base_yaw_rad < 0 or any(o < 0 for o in self.base_offset_m) or self.backoff_m < 0:
            raise ValueError(
                f"{name}: base_offset_m, base_yaw_rad and backoff_m are half-widths and tolerances, "
                f"expected >= 0; got {self.base_offset_m}, {self.base_yaw_rad}, {self.backoff_m}"
            )
        if len(self.arm_start_m) != 3 or len(self.arm_start_offset_m) != 3 or min(self.arm_start_offset_m) < 0:
            raise ValueError(
                f"{name}: arm_start_m = {self.arm_start_m} and arm_start_offset_m = {self.arm_start_offset_m}: "
                f"expected three positions (m, the arm's x, y, z joints) and three half-widths >= 0"
            )
        if len(set(self.cameras)) != len(self.cameras):  # () is fine: experts and rung 0 run without cameras
            raise ValueError(f"{name}.cameras = {self.cameras}: expected distinct camera names")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json_dict(self) -> dict[str, Any]:
        """``to_dict`` as JSON gives it back (tuples as lists): the form ``meta/sata.json`` records."""
        return json.loads(json.dumps(self.to_dict(), default=list))

    @classmethod
    def from_json_dict(cls, d: dict[str, Any]):
        """The config ``to_json_dict`` wrote (a dataset's recorded ``task_config``): nested configs rebuilt, lists
        back to tuples. A field this version does not have is refused by name."""
        return _dataclass_from_json(cls, d)


def _dataclass_from_json(cls, d: dict[str, Any]):
    import typing

    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected a JSON object of its fields, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no field(s) {', '.join(unknown)}; its fields: {', '.join(sorted(names))}")
    hints = typing.get_type_hints(cls)
    return cls(**{k: _value_from_json(hints[k], v) for k, v in d.items()})


def _value_from_json(tp, v):
    import types
    import typing

    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _dataclass_from_json(tp, v)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None:
            return None
        (tp,) = [a for a in args if a is not type(None)][:1] or [object]
        return _value_from_json(tp, v)
    if origin is tuple and isinstance(v, list):
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value_from_json(args[0], x) for x in v)
        return tuple(_value_from_json(a, x) for a, x in zip(args, v, strict=False)) if args else tuple(v)
    return v


@dataclass(frozen=True)
class WorkspaceCameraConfig(TaskConfig):
    """A task whose target is placed relative to the hand at reset (``usb_insert``, ``bulb_install``): its head
    camera looks at where the held object meets the target."""

    # "workspace": the head camera rides on the arm's base (as a head on the robot's torso: it follows the
    # randomised base) and looks at the point 2 cm before the target's nominal mouth, where the held object's tip
    # meets it, from head_camera_distance_m at head_camera_elevation_deg above the base's xy plane and
    # head_camera_azimuth_deg about the base's z from its x (90: from the side of the insertion axis), with a
    # head_camera_fovy_deg field of view (about 2 mm per pixel at 64 x 64 and 0.25 m): the target and the tip
    # are both in view, the hand at the edge. "palm": the robot's default camera behind the arm, tracking the
    # palm; from there the arm's base marker fills the view and the target is a few pixels (docs/envs.md), the
    # camera of the datasets recorded before session 6.
    head_camera: str = "workspace"
    head_camera_distance_m: float = 0.25
    head_camera_elevation_deg: float = 35.0
    head_camera_azimuth_deg: float = 90.0
    head_camera_fovy_deg: float = 30.0


@dataclass
class TaskEvents:
    """What a task reports after each control step."""

    success: bool  # the goal is reached (the episode ends)
    failure: str | None = None  # the name of a failure event (the episode ends), e.g. "dropped"
    contact: bool = False  # the held object (or the thumb) touches the target this step
    progress_m: float = 0.0  # task progress along the approach (m), larger is further; for first contact
    # How much of the task is done, in [0, 1] (1 at success): each task defines it (its module docstring). The
    # episode reports the largest value reached, a graded measure for comparing policies that rarely succeed.
    progress: float = 0.0


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(-1))
    return q


def pose9(T: np.ndarray) -> np.ndarray:
    """(4, 4) pose -> (9,) position (m) then the first two columns of its rotation (the continuous 6D rotation,
    column x then column y)."""
    return np.concatenate([T[:3, 3], T[:3, 0], T[:3, 1]])


ENV_STATE_KEY = "observation.environment_state"


def tactile_key(sensor_link: str) -> str:
    """The observation key of a tactile sensor link: "left_thumb_tactile" -> "observation.images.tactile_left_thumb"."""
    return f"observation.images.tactile_{sensor_link.removesuffix('_tactile')}"


def body_pose(data: mujoco.MjData, body: str) -> np.ndarray:
    """(4, 4) pose of a body in the world frame."""
    b = data.body(body)
    T = np.eye(4)
    T[:3, :3] = b.xmat.reshape(3, 3)
    T[:3, 3] = b.xpos
    return T


class SataEnv(gym.Env):
    """A SaTA task. Observations follow the README contract; the action is the target joint positions."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 30}
    name = "base"
    task_description = ""
    config_class = TaskConfig
    grasped_body: str | None = None  # the body a grasp task holds between thumb and index from reset on
    # Every body a grasp holds from reset on, with the side of the hand that holds it (two arms); None: the
    # grasped_body, if any, in the one hand.
    held_bodies: tuple[tuple[str, str | None], ...] | None = None
    privileged_dim = 0  # length of privileged_state()
    # The arm starts at arm_start_m (TaskConfig) and the task places its objects from the grasp it starts with, so
    # that the task moves with the arm's start posture; False: the task refuses a non-zero arm start.
    starts_from_grasp = False
    # Raised whenever a change alters what the task's observations show for the same seed and config (a fixed
    # rendering defect, a moved prop): recorded in every dataset's metadata, so that a policy trained on images
    # of an older scene is flagged when it is evaluated on the new one (sata eval warns).
    scene_revision = 1
    drop_m = 0.01  # a held body that moves this far in the hand (or touches the floor) has been dropped

    def __init__(self, config: TaskConfig | None = None, render_mode: str | None = "rgb_array", **overrides):
        config = config or self.config_class()
        if overrides:
            known = [f.name for f in dataclasses.fields(config)]
            unknown = sorted(set(overrides) - set(known))
            if unknown:
                raise TypeError(f"unknown {type(config).__name__} fields {unknown}; known: {', '.join(known)}")
            config = dataclasses.replace(config, **overrides)
        if not self.starts_from_grasp and (any(config.arm_start_m) or any(config.arm_start_offset_m)):
            from sata.envs import TASKS, task_class

            movable = [n for n in TASKS if task_class(n).starts_from_grasp]
            raise ValueError(
                f"{self.name}: arm_start_m = {config.arm_start_m}, arm_start_offset_m = {config.arm_start_offset_m}: "
                f"this task does not start from a grasp (move the arm's base, base_pos_m, instead); tasks with an arm "
                f"start: {', '.join(movable)}"
            )
        self.config = config
        self.render_mode = render_mode
        # The palm's start position in the arm's base frame (m): the nominal one until reset draws the episode's.
        self.arm_start_m = np.asarray(config.arm_start_m, dtype=float)
        self.robot = SimRobot(config.sim, add_task=self.add_objects)
        self.model, self.data = self.robot.model, self.robot.data
        self.fps = round(config.sim.control_hz)
        self.dt_s = 1.0 / config.sim.control_hz
        self.max_steps = round(config.episode_s * config.sim.control_hz)
        # One arm (sides ("",)) or two (("left_", "right_"), SimConfig.robot="bimanual"): names carry the prefix.
        self.sides = self.robot.sides
        self.joint_names = self.robot.joint_names
        self.sensor_links = self.robot.sensor_links
        self._base_bodies = {side: self.model.body(f"{side}base").id for side in self.sides}
        # Each base's nominal pose: the task config's base_pos_m for one arm; the URDF's placement for two.
        self._nominal_bases = {side: (self.model.body_pos[b].copy(), self.model.body_quat[b].copy())
                               for side, b in self._base_bodies.items()}  # fmt: skip
        lo, hi = self.model.jnt_range[[self.model.joint(n).id for n in self.joint_names]].T
        self.joint_low, self.joint_high = lo.astype(np.float32), hi.astype(np.float32)
        self.action_space = gym.spaces.Box(self.joint_low, self.joint_high, dtype=np.float32)
        H, W = config.sim.camera_hw
        R, C = config.sim.tactile.rows, config.sim.tactile.cols
        # MuJoCo's joint limits are soft, and a finger jammed between the hand and the table goes well past its
        # range (random actions for 20 episodes: card_slide's ring abduction 0.47 rad past it, usb_insert's
        # middle flexion 0.16; gymnasium's check_env found a 0.07 rad overshoot about one run in three with a
        # 0.05 rad margin). So observation.state's space allows half a turn beyond every range; the ranges
        # themselves are the action space's bounds (joint_low/high).
        margin = np.float32(np.pi)
        spaces = {
            "observation.state": gym.spaces.Box(self.joint_low - margin, self.joint_high + margin, dtype=np.float32)
        }
        for cam in config.cameras:
            spaces[f"observation.images.{cam}"] = gym.spaces.Box(0, 255, (H, W, 3), dtype=np.uint8)
        for link in self.sensor_links:
            spaces[tactile_key(link)] = gym.spaces.Box(0, 255, (R, C, 3), dtype=np.uint8)
        if config.privileged_state:
            dim = self.privileged_dim + len(self.joint_names)  # the task's part, then the joint velocities
            spaces[ENV_STATE_KEY] = gym.spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.T_world_bases = {side: np.eye(4) for side in self.sides}
        self._step = 0
        self._held_geoms_of = {body: self.body_geoms(body) for body, _ in self._held()}
        self._floor_geoms = {self.model.geom("floor").id}
        if self.grasped_body is not None:
            self._held_geoms = self._held_geoms_of[self.grasped_body]

    # ---- what a task provides ------------------------------------------------------------------------
    def add_objects(self, spec: mujoco.MjSpec) -> None:
        """Adds the task's bodies to the robot's spec before it compiles."""

    def reset_task(self, rng: np.random.Generator) -> None:
        """Places the robot and the objects for a new episode (the base is already placed)."""
        raise NotImplementedError

    def evaluate(self) -> TaskEvents:
        raise NotImplementedError

    expert_kinds: tuple[str, ...] = ("privileged", "blind")
    """The experts a task has: ``privileged`` (re-reads the true state every step), ``blind`` (the same with the
    hidden state at its nominal value) and, where built, ``observed`` (acts only on what the policy observes)."""

    def make_expert(self, blind: bool = False, kind: str | None = None):
        raise NotImplementedError

    def expert_kind(self, blind: bool = False, kind: str | None = None) -> str:
        """The expert kind asked for (``kind``, else ``blind`` or ``privileged``), checked against the task's."""
        kind = kind or ("blind" if blind else "privileged")
        if kind not in self.expert_kinds:
            raise ValueError(f"task {self.name!r} has no {kind!r} expert; its experts: {', '.join(self.expert_kinds)}")
        if blind and kind != "blind":
            raise ValueError(f"blind=True contradicts kind={kind!r}")
        return kind

    def task_state(self) -> dict[str, Any]:
        """Privileged, JSON-serialisable facts of the episode (the sampled randomisation)."""
        return {}

    def end_state(self) -> dict[str, Any]:
        """JSON-serialisable facts of the state now, for telling failures apart after an episode (``sata eval``
        records them per episode as ``end_state``); tasks add their own. Computed from the simulation, never
        observed by a policy."""
        return {}

    def privileged_state(self) -> np.ndarray:
        """(privileged_dim,) float32: what the privileged expert knows and the observations do not carry
        directly, as poses in the arm's base frame (``pose9``: m, then the 6D rotation) and task scalars. Each
        task's docstring lists its entries. ``observation.environment_state`` when ``privileged_state`` is on."""
        raise NotImplementedError

    @property
    def T_world_base(self) -> np.ndarray:
        """(4, 4) the arm's base in the world (one arm; with two, the right one: ``T_world_bases[side]``)."""
        return self.T_world_bases[self.sides[-1]]

    def in_base(self, T_world: np.ndarray, side: str | None = None) -> np.ndarray:
        """(9,) ``pose9`` of a world pose in an arm's base frame (the frame its joint angles act in)."""
        return pose9(np.linalg.solve(self.T_world_bases[self.sides[-1] if side is None else side], T_world))

    # ---- gymnasium -----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.episode_seed = seed
        rng = self.np_random
        self._place_bases(rng)
        c = self.config
        self.arm_start_m = np.asarray(c.arm_start_m, dtype=float)
        if any(c.arm_start_offset_m):  # drawn only then, so that zero leaves the task's draws as they were
            self.arm_start_m = self.arm_start_m + rng.uniform(-1, 1, 3) * np.asarray(c.arm_start_offset_m)
        self.robot.reset()
        self.reset_task(rng)
        self._T_palm_held_start = {body: self.object_in_palm(body, side) for body, side in self._held()}
        self._step = 0
        self._first_contact_step: int | None = None
        self._best_progress = -math.inf
        self._max_progress = 0.0
        self._backed_off = False
        self._success_step: int | None = None
        self._end_event: str | None = None
        return self._observation(), self._info()

    def _place_bases(self, rng: np.random.Generator) -> None:
        """Each arm's base at its nominal pose plus a uniform offset (``base_offset_m``) and yaw
        (``base_yaw_rad``), drawn side by side (left first)."""
        c = self.config
        for side in self.sides:
            if side == "":
                pos0, yaw0 = np.asarray(c.base_pos_m), 0.0
            else:
                pos0, q0 = self._nominal_bases[side]
                yaw0 = 2 * math.atan2(q0[3], q0[0])  # the URDF's bases are turned about z only
            pos = pos0 + rng.uniform(-1, 1, 3) * np.asarray(c.base_offset_m)
            yaw = yaw0 + rng.uniform(-c.base_yaw_rad, c.base_yaw_rad)
            T = np.eye(4)
            T[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
            T[:3, 3] = pos
            self.T_world_bases[side] = T
            body = self._base_bodies[side]
            self.model.body_pos[body] = pos
            self.model.body_quat[body] = _quat(T[:3, :3])

    def step(self, action):
        if self._end_event is not None and not self._holding():
            raise RuntimeError(f"the episode has ended ({self._end_event}); call reset()")
        action = np.asarray(action, dtype=float)
        J = len(self.joint_names)
        if action.shape != (J,) or not np.all(np.isfinite(action)):
            raise ValueError(f"expected a finite action of shape ({J},) (target joint positions in "
                             f"the order {list(self.joint_names)}), got shape {action.shape}")  # fmt: skip
        self.robot.step(action)
        self._step += 1
        if self._success_step is not None:  # holding after success: the outcome is fixed
            self.evaluate()  # its events are ignored, but a task may advance its own state in it (bulb's thread)
            terminated = not self._holding()
            return self._observation(), 0.0, terminated, False, self._info()
        ev = self.evaluate()
        self._track_first_contact(ev)
        self._max_progress = max(self._max_progress, 1.0 if ev.success else min(max(ev.progress, 0.0), 1.0))
        terminated = ev.success or ev.failure is not None
        truncated = not terminated and self._step >= self.max_steps
        if ev.success:
            self._success_step, self._end_event = self._step, "success"
            terminated = not self._holding()
        elif ev.failure is not None:
            self._end_event = ev.failure
        elif truncated:
            self._end_event = "timeout"
        return self._observation(), float(ev.success), terminated, truncated, self._info()

    def _holding(self) -> bool:
        """After success, whether the episode still runs its ``hold_after_success_s``."""
        if self._success_step is None:
            return False
        return self._step < self._success_step + round(self.config.hold_after_success_s * self.fps)

    def _track_first_contact(self, ev: TaskEvents) -> None:
        if ev.contact and self._first_contact_step is None:
            self._first_contact_step = self._step
        if self._first_contact_step is not None:
            if ev.progress_m < self._best_progress - self.config.backoff_m:
                self._backed_off = True
            self._best_progress = max(self._best_progress, ev.progress_m)

    def _info(self) -> dict[str, Any]:
        success = self._success_step is not None
        return {
            "is_success": success,
            # A success with no contact before it (a clean insertion) has nothing to back off from: it counts.
            "first_contact_success": success and not self._backed_off,
            # None (not NaN) before a success: NaN != NaN, so gymnasium's check_env would call a NaN info
            # non-deterministic.
            "completion_time_s": self._success_step * self.dt_s if success else None,
            "end_event": self._end_event,
            "first_contact_time_s": None if self._first_contact_step is None else self._first_contact_step * self.dt_s,
            "time_s": self._step * self.dt_s,
            "progress": self._max_progress,  # the largest TaskEvents.progress so far, in [0, 1]
        }

    def _observation(self) -> dict[str, np.ndarray]:
        obs = self.robot.observation(self.config.cameras)
        if self.config.privileged_state:
            # The full low-dimensional state: the task's hidden part, then the joint velocities (rad/s, m/s), which
            # observation.state (positions only) lacks: without them a commanded target that leads a moving joint
            # and one that holds a stopped joint look the same.
            obs[ENV_STATE_KEY] = np.r_[self.privileged_state(), self.robot.qvel].astype(np.float32)
        return {k: obs[k] for k in self.observation_space}

    def render(self):
        return self.robot.render(self.config.cameras[0])

    def render_cameras(self, size_px: int) -> dict[str, np.ndarray]:
        """Every observed camera rendered now at ``size_px`` x ``size_px`` ({"observation.images.<cam>": (S, S, 3)
        uint8}), for videos a person watches: the policy's observation keeps ``camera_hw``."""
        return {f"observation.images.{cam}": self.robot.render(cam, (size_px, size_px)) for cam in self.config.cameras}

    def close(self):
        self.robot.close()

    # ---- the workspace head camera (WorkspaceCameraConfig) ---------------------------------------------
    def _attach_head_camera(self, spec: mujoco.MjSpec) -> None:
        """In ``add_objects``: with ``head_camera="workspace"``, moves the head camera onto the arm's base (its
        pose there is set by ``_aim_head_camera`` once the model is compiled)."""
        mode = self.config.head_camera
        if mode == "workspace":
            spec.delete(spec.camera("head"))
            spec.body("base").add_camera(name="head")
        elif mode != "palm":
            raise ValueError(f"{self.name}: unknown head_camera {mode!r}; known: 'workspace', 'palm'")

    def _aim_head_camera(self, p_world_target: np.ndarray) -> None:
        """Points the workspace head camera at ``p_world_target`` (m, world frame, with the base where it is now)
        from the config's distance, elevation and azimuth in the base's frame; a no-op for ``"palm"``."""
        c = self.config
        if c.head_camera != "workspace":
            return
        T_world_base = self.body_pose("base")
        target = np.linalg.solve(T_world_base, np.r_[p_world_target, 1.0])[:3]  # base frame
        el, az = math.radians(c.head_camera_elevation_deg), math.radians(c.head_camera_azimuth_deg)
        pos = target + c.head_camera_distance_m * np.array([math.cos(el) * math.cos(az),
                                                             math.cos(el) * math.sin(az), math.sin(el)])  # fmt: skip
        cam = self.model.camera("head").id
        self.model.cam_pos[cam] = pos
        self.model.cam_quat[cam] = _look_quat(forward=target - pos, up=(0.0, 0.0, 1.0))  # the base's z is up
        self.model.cam_fovy[cam] = c.head_camera_fovy_deg

    # ---- helpers for tasks and experts ---------------------------------------------------------------
    def body_pose(self, body: str) -> np.ndarray:
        return body_pose(self.data, body)

    def palm_pose(self, side: str | None = None) -> np.ndarray:
        """(4, 4) world pose of a hand's palm (``side`` "left_" / "right_" on two arms; default the right one)."""
        return body_pose(self.data, (self.sides[-1] if side is None else side) + HAND_BASE_LINK)

    def object_in_palm(self, body: str, side: str | None = None) -> np.ndarray:
        """(4, 4) pose of ``body`` in the palm (hand) frame: the in-hand pose (privileged)."""
        return np.linalg.solve(self.palm_pose(side), self.body_pose(body))

    def held_dropped(self) -> bool:
        """A held body moved more than ``drop_m`` in its hand since reset, or touches the floor."""
        for body, side in self._held():
            moved = np.linalg.norm(self.object_in_palm(body, side)[:3, 3] - self._T_palm_held_start[body][:3, 3])
            if moved > self.drop_m or self.geoms_in_contact(self._held_geoms_of[body], self._floor_geoms):
                return True
        return False

    def _held(self) -> tuple[tuple[str, str | None], ...]:
        """(body, hand side) of every object held from reset on (``held_bodies``, else ``grasped_body``)."""
        if self.held_bodies is not None:
            return self.held_bodies
        return () if self.grasped_body is None else ((self.grasped_body, None),)

    def arm_q_for_palm(self, T_world_palm: np.ndarray, q_near: np.ndarray | None = None,
                       side: str | None = None) -> np.ndarray:  # fmt: skip
        return arm_q_for_palm(T_world_palm, self.T_world_bases[self.sides[-1] if side is None else side], q_near)

    def arm_start_q(self, q: np.ndarray) -> np.ndarray:
        """``q`` (one arm's ROBOT_JOINTS vector) with the arm's prismatic joints at the episode's ``arm_start_m``
        (its other arm joints as they are): the posture a grasp task starts in."""
        out = np.array(q, dtype=float)
        out[:3] = self.arm_start_m  # ARM_JOINTS: arm_x, arm_y, arm_z first
        return out

    def palm_for_arm_q(self, q_arm: np.ndarray, side: str | None = None) -> np.ndarray:
        return palm_in_world(q_arm, self.T_world_bases[self.sides[-1] if side is None else side])

    def set_robot_q(self, q: np.ndarray) -> None:
        """Teleports the robot to ``q`` with the servos holding it (reset only)."""
        self.data.qpos[self.robot._qadr] = q
        self.data.qvel[self.robot._vadr] = 0.0
        self.data.ctrl[self.robot._act] = q
        mujoco.mj_forward(self.model, self.data)

    def set_free_body(self, joint: str, T_world: np.ndarray) -> None:
        adr = self.model.jnt_qposadr[self.model.joint(joint).id]
        vadr = self.model.jnt_dofadr[self.model.joint(joint).id]
        self.data.qpos[adr : adr + 3] = T_world[:3, 3]
        self.data.qpos[adr + 3 : adr + 7] = _quat(T_world[:3, :3])
        self.data.qvel[vadr : vadr + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def geoms_in_contact(self, geoms_a: set[int], geoms_b: set[int]) -> bool:
        for k in range(self.data.ncon):
            c = self.data.contact[k]
            g1, g2 = c.geom1, c.geom2
            if (g1 in geoms_a and g2 in geoms_b) or (g1 in geoms_b and g2 in geoms_a):
                return True
        return False

    def body_geoms(self, body: str) -> set[int]:
        b = self.model.body(body).id
        return {g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] == b and self.model.geom_contype[g]}

    def dataset_metadata(self) -> dict[str, Any]:
        """Everything a policy needs to anchor touch, and the task's config, for a dataset's metadata."""
        return {
            "task": self.name,
            "task_description": self.task_description,
            "sata_version": sata.__version__,
            "urdf": "sata:right" if self.sides == ("",) else "sata:bimanual",
            "urdf_text": (hand_urdf_path("right") if self.sides == ("",) else bimanual_urdf_path()).read_text(),
            "joint_names": list(self.joint_names),
            "arm_joints": [side + j for side in self.sides for j in ARM_JOINTS],
            "base_link": HAND_BASE_LINK,  # each sensor's hand frame: "<side>palm"
            "tactile_links": {tactile_key(link): link for link in self.sensor_links},
            "camera_keys": [f"observation.images.{c}" for c in self.config.cameras],
            "fps": self.fps,
            "scene_revision": self.scene_revision,
            "task_config": self.config.to_json_dict(),
        }
