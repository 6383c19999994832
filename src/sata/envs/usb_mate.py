"""``usb_mate``: bimanual USB-C mating in free space, the paper's headline task, with ten tactile sensors.

Paper: "Task Design" (bimanual USB-C mating). Both arms of the packaged bimanual robot (``sata_bimanual.urdf``,
56 joints ``left_`` then ``right_``, ten fingertip pads); nothing is mounted: the left hand pinches the port
body, the right hand the plug, and the two meet in the air.

- Plug (right hand): ``usb_insert``'s plug, a 36 x 12 x 4 mm box (x its long axis, the tip at +x), 5 g.
- Port body (left hand), frame ``port``: x points into the slot, the mouth at x = 0. A housing with a 5 x 13 mm
  slot (0.5 mm clearance per side around the plug), 8 mm deep, its long side along the port's z, in 3 mm walls;
  behind it a phone-like plate, 40 x 14 x 4 mm (thin along z), which the pinch holds flat between the pads, the
  slot's mouth pointing out past the fingertips. 8 g.
- The two hands face each other (bases 0.46 m apart, both palms down at reset), their middle, ring and little
  fingers raised 15 deg (``IDLE_FINGERS``; level, they would meet the other hand's).
  Mating needs the plug's width along the slot's long side, so the plug hand turns the plug a quarter turn about
  its axis.
- Randomised per episode: each arm's base (+-2 cm, +-0.1 rad of yaw), each grasp's in-hand offset along and
  across the held object (+-3 mm, +-2 mm) and its yaw about the pinch normal (+-0.17 rad, about 10 deg).
- Success: the plug's tip at least ``success_depth_m`` inside the slot with both grasps held. Failures:
  ``dropped`` (either object moved more than 10 mm in its hand since reset, or touches the floor); ``jammed``
  (the plug pressed on the port outside the slot's outline for ``jam_s``); ``timeout``. Contact: any plug geom
  touches the port body. Progress (first contact): the tip's depth along the slot's axis. Graded progress
  (``info["progress"]``): the tip's largest depth inside the slot as a fraction of ``success_depth_m``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from sata.envs.base import SataEnv, TaskConfig, TaskEvents, pose9
from sata.envs.experts import PoseServoExpert, pose_error
from sata.envs.grasp import PINCH_OPEN, acquire_pinches, hand_q, pinch_frame
from sata.envs.usb_insert import PLUG_HALF_M, SLOT_DEPTH_M, WALL_M
from sata.robot import ROBOT_JOINTS
from sata.sim.robot import SimConfig, _look_quat, set_pad_contact
from sata.utils.ridge import cross_validated_errors, fit_ridge, predict_ridge

# The slot's half sizes across the port: along y (its short side) and along z (its long side).
SLOT_HALF_YZ_M = (0.0025, 0.0065)
PLATE_HALF_M = (0.02, 0.007, 0.002)
PLATE_X_M = SLOT_DEPTH_M + WALL_M + PLATE_HALF_M[0]  # the plate's centre along the port's x, behind the housing
SIDES = ("left_", "right_")
# The plug hand's grasp postures (``UsbMateConfig.plug_postures``): each a closed pinch and its 8 mm open twin
# (thumb and index joints, rad), designed by ``design_pinch`` for a pinch point elsewhere in the palm.
POSTURES_PATH = Path(__file__).with_name("assets") / "usb_mate_plug_postures.json"
PLUG_POSTURES: list[dict] = json.loads(POSTURES_PATH.read_text())["postures"] if POSTURES_PATH.exists() else []
# The middle, ring and little fingers raised to the end of their range (rad, 15 deg up from the palm's plane):
# straight, they reach 85 mm past the pinch and would meet the other hand's fingers (tried: curled into the
# palm, they push on the thumb and the held plate).
IDLE_FINGERS: dict[str, float] = {f"{f}_mcp_flex": -0.26 for f in ("middle", "ring", "little")}


def _turn_z(offset: np.ndarray) -> np.ndarray:
    """(4, 4) the in-pinch offset (dx m, dy m, yaw rad about the pinch normal) as a transform."""
    c, s = np.cos(offset[2]), np.sin(offset[2])
    return np.array([[c, -s, 0, offset[0]], [s, c, 0, offset[1]], [0, 0, 1, 0], [0, 0, 0, 1.0]])


@dataclass(frozen=True)
class UsbMateConfig(TaskConfig):
    sim: SimConfig = field(default_factory=lambda: SimConfig(robot="bimanual"))
    episode_s: float = 8.0
    cameras: tuple[str, ...] = ("head", "left_wrist", "right_wrist")
    base_offset_m: tuple[float, float, float] = (0.02, 0.02, 0.02)  # per arm, around the URDF's placement
    base_yaw_rad: float = 0.1
    # Between the two bases (along the world's y): the straight fingers of the two hands (0.2 m from each palm)
    # clear each other at reset.
    base_separation_m: float = 0.46
    # Plug in the right pinch: nominal offset along the pinch x (m), then uniform offsets and yaw per episode.
    plug_grasp_x_m: float = 0.008
    plug_offset_x_m: float = 0.003
    plug_offset_y_m: float = 0.002
    plug_yaw_rad: float = 0.17
    # Grasp postures of the plug hand. 0: the one designed pinch (closing from PINCH_OPEN["8mm"] to PINCH_POSE) in
    # every episode, so the right pads' palm-frame poses never change. N > 0: each episode draws one of the first
    # N postures of ``PLUG_POSTURES`` (assets/usb_mate_plug_postures.json, scripts/design_plug_postures.py):
    # pinches whose pinch point sits elsewhere in the palm, so where the pads are (SaTA's anchor) differs between
    # episodes as it does between a real hand's retrievals.
    plug_postures: int = 0
    # Privileged state (``--privileged-state``) only: append the plug's pose in the port body's frame (``pose9``,
    # 9 entries after the two in-hand poses), the relative pose the experts servo on, so that rung 0 does not
    # have to compose it from the arms' joint states and the in-hand poses (docs/results.md, session 23).
    privileged_plug_in_port: bool = False
    # Port body in the left pinch: the plate's centre at the pinch, then uniform offsets and yaw per episode.
    port_offset_x_m: float = 0.003
    port_offset_y_m: float = 0.002
    port_yaw_rad: float = 0.17
    # Where the port hand presents the mouth, relative to where it is at reset (m, world frame).
    present_shift_m: tuple[float, float, float] = (0.0, -0.01, 0.02)
    success_depth_m: float = 0.0075
    plug_mass_kg: float = 0.005
    port_mass_kg: float = 0.008
    jam_s: float = 1.0


class UsbMateEnv(SataEnv):
    name = "usb_mate"
    task_description = "Mate the USB-C plug held in the right hand with the port held in the left hand."
    config_class = UsbMateConfig
    held_bodies = (("port", "left_"), ("plug", "right_"))
    starts_from_grasp = True  # both hands start holding port and plug: arm_start_m moves the task in each arm's frame

    @property
    def privileged_dim(self) -> int:
        return 27 if self.config.privileged_plug_in_port else 18

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        c = self.config
        for side, sign in zip(SIDES, (1, -1), strict=True):
            base = spec.body(f"{side}base")
            base.pos = [base.pos[0], sign * c.base_separation_m / 2, base.pos[2]]
        plug = spec.worldbody.add_body(name="plug", pos=[0, 0, 1.0])
        plug.add_freejoint(name="plug_free")
        g = plug.add_geom(name="plug_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PLUG_HALF_M),
                          mass=c.plug_mass_kg, rgba=[0.75, 0.75, 0.8, 1])  # fmt: skip
        set_pad_contact(g)
        port = spec.worldbody.add_body(name="port", pos=[0, 0, 1.2])
        port.add_freejoint(name="port_free")
        hy, hz, d, w = SLOT_HALF_YZ_M[0], SLOT_HALF_YZ_M[1], SLOT_DEPTH_M / 2, WALL_M / 2
        parts = {
            "left": ([d, hy + w, 0], [d, w, hz + 2 * w]),
            "right": ([d, -hy - w, 0], [d, w, hz + 2 * w]),
            "top": ([d, 0, hz + w], [d, hy, w]),
            "bottom": ([d, 0, -hz - w], [d, hy, w]),
            "back": ([2 * d + w, 0, 0], [w, hy + 2 * w, hz + 2 * w]),
        }
        wall_mass = 0.5 * c.port_mass_kg / len(parts)
        for name, (pos, size) in parts.items():
            wg = port.add_geom(name=f"port_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
                               mass=wall_mass, rgba=[0.2, 0.45, 0.85, 1])  # fmt: skip
            wg.friction = [0.3, 0.005, 0.0001]
        plate = port.add_geom(name="port_plate", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[PLATE_X_M, 0, 0],
                              size=list(PLATE_HALF_M), mass=0.5 * c.port_mass_kg, rgba=[0.1, 0.1, 0.12, 1])  # fmt: skip
        set_pad_contact(plate)
        # The head camera: fixed, beside the meeting point, looking across the two hands.
        target = np.array([-0.03, 0.0, 0.32])
        pos = target + np.array([-0.22, 0.0, 0.16])
        head = spec.camera("head")
        head.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
        head.pos = pos.tolist()
        head.quat = _look_quat(forward=target - pos, up=(0.0, 0.0, 1.0))
        head.fovy = 40.0

    def __init__(self, config: UsbMateConfig | None = None, **kw):
        super().__init__(config, **kw)
        if self.sides != SIDES:
            raise ValueError(f"usb_mate needs the bimanual robot (SimConfig.robot='bimanual'), got {self.sides}")
        self._plug_geoms, self._port_geoms = self._held_geoms_of["plug"], self._held_geoms_of["port"]
        # The in-hand poses a grasp with no offset settles to: what the blind expert assumes.
        self._grasp(np.zeros(3), np.zeros(3))
        self.T_palm_port_nominal = self.object_in_palm("port", "left_")
        self.T_palm_plug_nominal = self.object_in_palm("plug", "right_")
        self.T_pinch_plug_nominal = np.linalg.solve(self.pinch_in_palm(), self.T_palm_plug_nominal)

    def pinch_in_palm(self, side: str = "right_") -> np.ndarray:
        """(4, 4) the pinch frame (``grasp.pinch_frame``: between the thumb's and index finger's pad centres) in
        that hand's palm frame: a function of the hand's joints alone (forward kinematics of the observed joint
        state gives it; read here from the simulation's bodies, which is the same)."""
        return np.linalg.solve(self.palm_pose(side), pinch_frame(self, side))

    def _grasp(self, port_offset: np.ndarray, plug_offset: np.ndarray, posture: dict | None = None) -> None:
        """Both hands at their start (zero, the arms' x, y, z at ``arm_start_m``) close their 8 mm open pinches on
        the port body's plate and the plug at the given in-pinch offsets (dx m, dy m, yaw rad); the plug hand in
        ``posture`` (an entry of ``PLUG_POSTURES``: its "open" and "closed" thumb and index joints; None: the
        designed pinch). Sets ``q_hand_closed`` (what the experts hold)."""
        c = self.config
        self.robot.reset()
        open_right, closed_right = PINCH_OPEN["8mm"], {}
        if posture is not None:
            open_right, closed_right = posture["open"], posture["closed"]
        start = self.arm_start_q  # each arm's x, y, z joints at arm_start_m, in its own base frame
        q_open = np.concatenate([start(hand_q({**PINCH_OPEN["8mm"], **IDLE_FINGERS})),
                                 start(hand_q({**open_right, **IDLE_FINGERS}))])  # fmt: skip
        q_closed = np.concatenate([start(hand_q(IDLE_FINGERS)), start(hand_q({**closed_right, **IDLE_FINGERS}))])
        # The port: the plate's centre at the pinch, the slot's mouth out past the fingertips (port x = -pinch x).
        T_pinch_port = np.eye(4)
        T_pinch_port[:3, :3] = np.diag([-1.0, -1.0, 1.0])
        T_pinch_port[:3, 3] = [PLATE_X_M, 0.0, 0.0]
        T_pinch_plug = np.eye(4)
        T_pinch_plug[0, 3] = c.plug_grasp_x_m
        grasps = [("port", "port_free", _turn_z(port_offset) @ T_pinch_port, "left_"),
                  ("plug", "plug_free", T_pinch_plug @ _turn_z(plug_offset), "right_")]  # fmt: skip
        acquire_pinches(self, grasps, q_open, q_closed)
        self.q_hand_closed = q_closed

    def reset_task(self, rng: np.random.Generator) -> None:
        c = self.config
        u = lambda: rng.uniform(-1, 1)  # noqa: E731
        self.plug_offset = np.array([u() * c.plug_offset_x_m, u() * c.plug_offset_y_m, u() * c.plug_yaw_rad])
        self.port_offset = np.array([u() * c.port_offset_x_m, u() * c.port_offset_y_m, u() * c.port_yaw_rad])
        self.plug_posture = None  # drawn last, so that plug_postures=0 leaves every other draw as it was
        if c.plug_postures > 0:
            if c.plug_postures > len(PLUG_POSTURES):
                raise ValueError(f"usb_mate: plug_postures={c.plug_postures}, but {POSTURES_PATH.name} holds "
                                 f"{len(PLUG_POSTURES)} postures (0 to {len(PLUG_POSTURES)} allowed)")  # fmt: skip
            self.plug_posture = int(rng.integers(c.plug_postures))
        posture = None if self.plug_posture is None else PLUG_POSTURES[self.plug_posture]
        self._grasp(self.port_offset, self.plug_offset, posture)
        self._jam_steps = 0

    def tip_in_port(self) -> np.ndarray:
        tip = self.body_pose("plug") @ np.array([PLUG_HALF_M[0], 0, 0, 1.0])
        return np.linalg.solve(self.body_pose("port"), tip)[:3]

    def evaluate(self) -> TaskEvents:
        c = self.config
        p = self.tip_in_port()
        inside = abs(p[1]) < SLOT_HALF_YZ_M[0] and abs(p[2]) < SLOT_HALF_YZ_M[1]
        contact = self.geoms_in_contact(self._plug_geoms, self._port_geoms)
        self._jam_steps = self._jam_steps + 1 if contact and not inside else 0
        dropped = self.held_dropped()
        success = inside and p[0] >= c.success_depth_m and not dropped
        failure = None
        if dropped:
            failure = "dropped"
        elif not success and self._jam_steps >= round(c.jam_s * self.fps):
            failure = "jammed"
        progress = max(p[0], 0.0) / c.success_depth_m if inside else 0.0
        return TaskEvents(success=bool(success), failure=failure, contact=contact, progress_m=float(p[0]),
                          progress=float(progress))  # fmt: skip

    def end_state(self) -> dict:
        """Where the plug ended against the port (what a timeout or a jam was): its tip in the port's frame (mm;
        x: depth into the slot, success at ``success_depth_m``; y, z across the slot, inside while within
        ``slot_half_mm``), the angle between the plug's axis and the slot's (deg), and whether a held
        object dropped."""
        T_port_plug = np.linalg.solve(self.body_pose("port"), self.body_pose("plug"))  # (4, 4)
        tip_mm = 1000 * self.tip_in_port()  # (3,)
        axis_deg = math.degrees(math.acos(float(np.clip(T_port_plug[0, 0], -1.0, 1.0))))
        return {"tip_in_port_mm": [round(float(v), 2) for v in tip_mm], "axis_error_deg": round(axis_deg, 2),
                "slot_half_mm": [round(1000 * SLOT_HALF_YZ_M[0], 2), round(1000 * SLOT_HALF_YZ_M[1], 2)],
                "dropped": bool(self.held_dropped())}  # fmt: skip

    def plug_grasp_offset(self, frame: str = "palm") -> np.ndarray:
        """(6,) the plug's true pose relative to the nominal grasp's (mm along its x, y, z; rotation vector in deg):
        what the observed expert's estimator is fitted to predict (privileged). ``frame``: "palm", the plug in the
        right palm; "pinch", the plug in the right pinch frame (what touch sees whatever the hand's posture)."""
        T_palm_plug = self.object_in_palm("plug", "right_")
        if frame == "pinch":
            return _pose_to_offset(np.linalg.solve(self.T_pinch_plug_nominal,
                                                   np.linalg.solve(self.pinch_in_palm(), T_palm_plug)))  # fmt: skip
        if frame != "palm":
            raise ValueError(f"plug_grasp_offset: frame {frame!r}, expected 'palm' or 'pinch'")
        return _pose_to_offset(np.linalg.solve(self.T_palm_plug_nominal, T_palm_plug))

    def task_state(self) -> dict:
        return {"plug_offset": self.plug_offset.tolist(), "port_offset": self.port_offset.tolist(),
                "plug_posture": self.plug_posture,
                "T_world_bases": {s: T.tolist() for s, T in self.T_world_bases.items()}}  # fmt: skip

    def privileged_state(self) -> np.ndarray:
        """The port body's pose in the left palm and the plug's pose in the right palm (the in-hand poses), each
        ``pose9``; with ``privileged_plug_in_port``, then the plug's pose in the port body's frame (``pose9``)."""
        parts = [pose9(self.object_in_palm("port", "left_")), pose9(self.object_in_palm("plug", "right_"))]
        if self.config.privileged_plug_in_port:
            parts.append(pose9(np.linalg.solve(self.body_pose("port"), self.body_pose("plug"))))
        return np.concatenate(parts).astype(np.float32)

    expert_kinds = ("privileged", "blind", "observed")

    def make_expert(self, blind: bool = False, kind: str | None = None) -> MateExpert:
        kind = self.expert_kind(blind, kind)
        if kind == "observed":
            return ObservedMateExpert(self)
        return MateExpert(self, blind=kind == "blind")


class _HeldServo(PoseServoExpert):
    """One arm's servo of ``MateExpert``: its tool is the object its hand holds; its target is set each step."""

    def __init__(self, env, blind: bool, side: str, body: str, nominal: np.ndarray):
        self.side, self.body, self.nominal = side, body, nominal
        super().__init__(env, blind)
        self.target = None

    belief: np.ndarray | None = None  # (4, 4) a fixed in-hand pose to act on (the observed expert's estimate)

    def tool_in_palm(self) -> np.ndarray:
        if self.belief is not None:
            return self.belief
        return self.nominal if self.blind else self.env.object_in_palm(self.body, self.side)

    def target_tool(self) -> np.ndarray:
        return self.target


class MateExpert:
    """The port hand presents the port (moves it ``present_shift_m`` and holds it there); the plug hand first turns
    the plug where it is, a quarter turn about its axis to line its width up with the slot's long side (the hands
    are still apart), then stops 30 mm, then 12 mm, in front of the mouth, then pushes it in along the slot's axis.

    Privileged: both in-hand poses re-read every step (the port's pose is the port hand's palm times its in-hand
    pose). Blind: both at the poses of a grasp with no offset (``T_palm_port_nominal``, ``T_palm_plug_nominal``)."""

    far_m, pre_m = -0.03, -0.012  # tip depths of the approach and the aligned pre-insertion pose
    end_m = SLOT_DEPTH_M + 0.0015

    def __init__(self, env: UsbMateEnv, blind: bool = False):
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        self.blind = blind
        self.port = _HeldServo(self.env, blind, "left_", "port", self.env.T_palm_port_nominal)
        self.plug = _HeldServo(self.env, blind, "right_", "plug", self.env.T_palm_plug_nominal)

    def reset(self) -> None:
        self.port.reset()
        self.plug.reset()
        self.phase = "turn"
        self.depth_m = self.pre_m
        self._p_plug_start = (self.env.palm_pose("right_") @ self.plug.tool_in_palm())[:3, 3].copy()
        T = self.env.palm_pose("left_") @ self.port.tool_in_palm()  # the port where the expert believes it is
        T[:3, 3] += np.asarray(self.env.config.present_shift_m)
        self.port.target = T

    def _plug_at(self, depth_m: float) -> np.ndarray:
        """(4, 4) world pose of the plug with its tip at ``depth_m`` along the believed slot's axis, its width
        (plug y) along the slot's long side (port z)."""
        T_port = self.env.palm_pose("left_") @ self.port.tool_in_palm()
        T_port_plug = np.eye(4)
        T_port_plug[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # plug x = port x, plug y = port z
        T_port_plug[0, 3] = depth_m - PLUG_HALF_M[0]
        return T_port @ T_port_plug

    # DAgger labelling (``sata.data.dagger``): a learner drives, this expert labels the states it visits, so its
    # phases must follow the state rather than its own progress. With ``recover`` the plug is pulled back to the
    # pre-insertion pose when it has left the slot's axis during the push (a jam), the quarter turn is made where
    # the plug is now, and the push's target stays at most ``lead_m`` ahead of the plug's tip.
    recover = False
    off_axis_m, off_axis_rad = 0.0012, 0.06  # beyond these a push is a jam to back out of (aligned: 0.7 mm, 0.02)
    lead_m = 0.003

    def resync(self, action: np.ndarray) -> None:
        """The learner's last command (``action``, both arms' joint targets) becomes both servos' last command."""
        self.port.resync(action)
        self.plug.resync(action)

    def plug_in_slot_frame(self) -> tuple[float, float, float]:
        """(depth m of the plug's tip along the believed slot's axis, the tip's distance m off that axis, the
        plug's angle rad from the aligned pose) of the believed plug (privileged: the true one)."""
        T_port = self.env.palm_pose("left_") @ self.port.tool_in_palm()
        T_plug = self.env.palm_pose("right_") @ self.plug.tool_in_palm()
        T = np.linalg.solve(T_port, T_plug)  # the plug in the port's frame (x: the slot's axis, 0 at the mouth)
        tip = T[:3, :3] @ np.array([PLUG_HALF_M[0], 0.0, 0.0]) + T[:3, 3]
        R_aligned = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # as _plug_at sets it
        angle = float(np.linalg.norm(Rotation.from_matrix(R_aligned.T @ T[:3, :3]).as_rotvec()))
        return float(tip[0]), float(np.linalg.norm(tip[1:])), angle

    @staticmethod
    def _near(servo: _HeldServo, T: np.ndarray, tol_m: float, tol_rad: float) -> bool:
        """The servo's believed tool is within tolerance of ``T`` (the target moves with the held port, so the
        command never settles on it exactly, as ``PoseServoExpert.reached`` asks)."""
        dp, dr = pose_error(servo.env.palm_pose(servo.side) @ servo.tool_in_palm(), T)
        return dp < tol_m and dr < tol_rad

    def act(self, obs=None) -> np.ndarray:
        if self.recover:
            tip_m, lateral_m, angle_rad = self.plug_in_slot_frame()
            if self.phase == "insert" and (lateral_m > self.off_axis_m or angle_rad > self.off_axis_rad):
                self.phase, self.depth_m = "align", self.pre_m  # jammed off the axis: back out and realign
            if self.phase == "insert":
                self.depth_m = max(self.pre_m, min(self.depth_m, tip_m + self.lead_m))
            if self.phase == "turn":
                self._p_plug_start = (self.env.palm_pose("right_") @ self.plug.tool_in_palm())[:3, 3].copy()
        if self.phase == "turn":
            T_turn = self._plug_at(self.far_m)
            T_turn[:3, 3] = self._p_plug_start
            self.plug.target = T_turn
            if self._near(self.plug, T_turn, 0.003, 0.05):
                self.phase = "approach"
        if self.phase == "approach":
            T_far = self._plug_at(self.far_m)
            self.plug.target = T_far
            if self._near(self.plug, T_far, 0.002, 0.05) and self._near(self.port, self.port.target, 0.002, 0.05):
                self.phase = "align"
        if self.phase == "align":
            T_pre = self._plug_at(self.pre_m)
            self.plug.target = T_pre
            if self._near(self.plug, T_pre, 0.0007, 0.02):
                self.phase = "insert"
        if self.phase == "insert":
            self.depth_m = min(self.end_m, self.depth_m + self.plug.insert_speed_m_s * self.env.dt_s)
            self.plug.target = self._plug_at(self.depth_m)
        return np.concatenate([self.port.act(), self.plug.act()]).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# The observed expert: the plug's in-hand pose read from touch and the hand's joints


# The plug's pinch: the right thumb's and index finger's pads, and those fingers' joints (the pads' place in the
# palm). The arm's joints are left out on purpose: at reset they sag by about 1e-6 rad under the held plug's
# weight, which a ridge fit reads the plug's offset from (R^2 0.95 in usb_insert) but no real encoder resolves.
ESTIMATOR_PADS = ("right_thumb", "right_index")
ESTIMATOR_JOINTS = tuple(f"right_{j}" for j in ROBOT_JOINTS if j.startswith(("thumb_", "index_")))
_STATE_NAMES = [f"{side}{j}" for side in SIDES for j in ROBOT_JOINTS]  # observation.state's order
_ESTIMATOR_JOINT_INDEX = [_STATE_NAMES.index(j) for j in ESTIMATOR_JOINTS]
ESTIMATOR_PATH = Path(__file__).with_name("assets") / "usb_mate_plug_estimator.json"
# The fit for the varied grasp postures (plug_postures > 0): targets in the pinch frame.
POSTURES_ESTIMATOR_PATH = Path(__file__).with_name("assets") / "usb_mate_plug_estimator_postures.json"
# The config fields the estimator's fit depends on (a different grasp distribution needs a new fit).
ESTIMATOR_CONFIG_FIELDS = ("plug_grasp_x_m", "plug_offset_x_m", "plug_offset_y_m", "plug_yaw_rad", "plug_mass_kg",
                           "plug_postures")  # fmt: skip


def _pad_moments(depth: np.ndarray) -> list[float]:
    """12 moments of a (rows, cols) depth image in [0, 1]: of the contact mask, then depth-weighted: the weight,
    the centroid (rows, cols, in pad units -0.5..0.5) and the three second central moments."""
    rows, cols = depth.shape
    ii, jj = np.mgrid[0:rows, 0:cols]
    ii, jj = ii / (rows - 1) - 0.5, jj / (cols - 1) - 0.5
    out = []
    for w in ((depth > 0).astype(float), depth):
        s = w.sum() + 1e-9
        ci, cj = (w * ii).sum() / s, (w * jj).sum() / s
        out += [s / depth.size, ci, cj, (w * (ii - ci) ** 2).sum() / s, (w * (jj - cj) ** 2).sum() / s,
                (w * (ii - ci) * (jj - cj)).sum() / s]  # fmt: skip
    return out


def plug_estimator_features(obs: dict) -> np.ndarray:
    """(F,) what the plug estimator reads from one observation: the depth channel of the two pinching pads'
    tactile images (uint8 / 255, flattened), their ``_pad_moments``, and the thumb's and index finger's joints
    (rad) from ``observation.state``."""
    depth = [np.asarray(obs[f"observation.images.tactile_{p}"], dtype=float)[..., 0] / 255.0 for p in ESTIMATOR_PADS]
    joints = np.asarray(obs["observation.state"], dtype=float)[_ESTIMATOR_JOINT_INDEX]
    return np.concatenate([*(d.ravel() for d in depth), *(_pad_moments(d) for d in depth), joints])


def _offset_to_pose(y: np.ndarray) -> np.ndarray:
    """(6,) (mm along the nominal plug's x, y, z; rotation vector in deg) -> (4, 4) relative transform."""
    T = np.eye(4)
    T[:3, 3] = y[:3] * 1e-3
    T[:3, :3] = Rotation.from_rotvec(np.radians(y[3:])).as_matrix()
    return T


def _pose_to_offset(T: np.ndarray) -> np.ndarray:
    return np.r_[T[:3, 3] * 1e3, np.degrees(Rotation.from_matrix(T[:3, :3]).as_rotvec())]


def fit_plug_estimator(seeds: range, ridge: float = 0.01, folds: int = 5, progress=None, plug_postures: int = 0,
                       frame: str | None = None) -> dict:  # fmt: skip
    """Fits the plug estimator on the reset observations of ``seeds`` (privileged: the true in-hand poses are the
    targets): ridge regression on standardised ``plug_estimator_features`` to the plug's pose relative to the
    nominal grasp's (mm, deg), in the palm or (``frame="pinch"``, the default with ``plug_postures`` > 0) in the
    pinch frame. Returns the JSON-ready fit, with its ``folds``-fold cross-validated rms error.

    With ``plug_postures`` > 0 one ridge map is fitted per posture (the postures squeeze the plug differently, so
    one linear map over all of them is poor: cross-validated 3-13 mm, tried), and the posture is told from the
    observed thumb and index joints: the nearest of the postures' mean reset joints (``joints_rad``)."""
    frame = frame or ("pinch" if plug_postures > 0 else "palm")
    env = UsbMateEnv(UsbMateConfig(cameras=(), plug_postures=plug_postures))
    X, Y, P, J = [], [], [], []
    for k, seed in enumerate(seeds):
        obs, _ = env.reset(seed=seed)
        X.append(plug_estimator_features(obs))
        Y.append(env.plug_grasp_offset(frame))
        P.append(-1 if env.plug_posture is None else env.plug_posture)
        J.append(np.asarray(obs["observation.state"], dtype=float)[_ESTIMATOR_JOINT_INDEX])
        if progress:
            progress(k + 1, len(seeds))
    X, Y, P, J = np.array(X), np.array(Y), np.array(P), np.array(J)  # (N, F), (N, 6), (N,), (N, 9)
    out = {
        "what": f"usb_mate's plug pose in the right {frame} frame, relative to the nominal grasp's, "
        "from one observation",
        "targets": ["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"], "frame": frame,
        "pads": list(ESTIMATOR_PADS), "joints": list(ESTIMATOR_JOINTS),
        "config": {k: asdict(env.config)[k] for k in ESTIMATOR_CONFIG_FIELDS},
        "seeds": [seeds.start, seeds.stop], "ridge": ridge, "target_std": np.round(Y.std(0), 4).tolist(),
    }  # fmt: skip

    def one_fit(rows: np.ndarray) -> dict:
        cv_rms = np.sqrt((cross_validated_errors(X[rows], Y[rows], ridge, folds) ** 2).mean(0))
        mean, std, W = fit_ridge(X[rows], Y[rows], ridge)
        return {"n": int(rows.sum()), "target_std": np.round(Y[rows].std(0), 4).tolist(),
                "cv_rms": np.round(cv_rms, 4).tolist(), "mean": mean.tolist(), "std": std.tolist(),
                "weights": W.tolist()}  # fmt: skip

    if plug_postures == 0:
        return {**out, **one_fit(np.ones(len(X), bool))}
    fits = []
    for k in range(plug_postures):
        rows = k == P
        if rows.sum() < 2 * folds:
            raise ValueError(f"fit_plug_estimator: posture {k} drawn {rows.sum()} times in {len(seeds)} resets; "
                             f"give more seeds (at least {2 * folds} per posture)")  # fmt: skip
        fits.append({"joints_rad": J[rows].mean(0).tolist(), **one_fit(rows)})
    told = np.argmin(((J[:, None] - np.array([f["joints_rad"] for f in fits])[None]) ** 2).sum(-1), axis=1)
    cv = np.sqrt(sum(f["n"] * np.array(f["cv_rms"]) ** 2 for f in fits) / len(X))
    return {**out, "cv_rms": np.round(cv, 4).tolist(), "posture_told_right": float((told == P).mean()),
            "postures": fits}  # fmt: skip


class PlugPoseEstimator:
    """The plug's in-hand pose from one observation (``fit_plug_estimator``'s linear map, loaded from JSON)."""

    def __init__(self, fit: dict, T_palm_plug_nominal: np.ndarray, T_pinch_plug_nominal: np.ndarray | None = None):
        self.frame = fit.get("frame", "palm")  # fits before the postures were all in the palm
        if self.frame == "pinch" and T_pinch_plug_nominal is None:
            raise ValueError("plug estimator: a pinch-frame fit needs T_pinch_plug_nominal")
        self.T_pinch_plug_nominal = T_pinch_plug_nominal
        # One map, or one per grasp posture (told apart by the thumb's and index finger's joints).
        self.maps = []
        for m in fit.get("postures", [fit]):
            mean, std, weights = np.asarray(m["mean"]), np.asarray(m["std"]), np.asarray(m["weights"])  # W: (F + 1, 6)
            if weights.shape != (len(mean) + 1, 6):
                raise ValueError(f"plug estimator: weights {weights.shape}, expected ({len(mean) + 1}, 6)")
            self.maps.append((mean, std, weights))
        self.posture_joints = np.array([m["joints_rad"] for m in fit["postures"]]) if "postures" in fit else None
        self.T_palm_plug_nominal = T_palm_plug_nominal

    @classmethod
    def for_env(cls, env: UsbMateEnv, path: Path | None = None) -> PlugPoseEstimator:
        path = path or (POSTURES_ESTIMATOR_PATH if env.config.plug_postures > 0 else ESTIMATOR_PATH)
        with open(path) as f:
            fit = json.load(f)
        config = asdict(env.config)
        fitted = {k: fit["config"].get(k, getattr(UsbMateConfig, k)) for k in ESTIMATOR_CONFIG_FIELDS}
        changed = {k: (v, config[k]) for k, v in fitted.items() if not np.isclose(config[k], v)}
        if changed:
            diffs = ", ".join(f"{k}={now} (fitted at {was})" for k, (was, now) in changed.items())
            raise ValueError(
                f"the observed usb_mate expert's plug estimator ({path}) was fitted for another grasp: {diffs}; "
                "refit it for this config (scripts/fit_mate_plug_estimator.py)"
            )
        return cls(fit, env.T_palm_plug_nominal, env.T_pinch_plug_nominal)

    def posture(self, obs: dict) -> int:
        """The grasp posture the observation's thumb and index joints are nearest (0 with a single map)."""
        if self.posture_joints is None:
            return 0
        joints = np.asarray(obs["observation.state"], dtype=float)[_ESTIMATOR_JOINT_INDEX]
        return int(np.argmin(((self.posture_joints - joints) ** 2).sum(-1)))

    def offset(self, obs: dict) -> np.ndarray:
        """(6,) the estimated offset from the nominal grasp (mm, deg)."""
        return predict_ridge(plug_estimator_features(obs), *self.maps[self.posture(obs)])

    def __call__(self, obs: dict, T_palm_pinch: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) the estimated pose of the plug in the right palm. ``T_palm_pinch``: (4, 4) the right pinch frame
        in the palm (``UsbMateEnv.pinch_in_palm``), which a pinch-frame fit needs."""
        if self.frame == "pinch":
            if T_palm_pinch is None:
                raise ValueError("plug estimator: a pinch-frame fit needs T_palm_pinch (UsbMateEnv.pinch_in_palm)")
            return T_palm_pinch @ self.T_pinch_plug_nominal @ _offset_to_pose(self.offset(obs))
        return self.T_palm_plug_nominal @ _offset_to_pose(self.offset(obs))


class ObservedMateExpert(MateExpert):
    """``MateExpert`` acting on what a policy observes, except the port's pose (see below).

    The plug's in-hand pose, the hidden state that touch has to close (the blind expert, assuming the nominal
    grasp, succeeds 4 %), is estimated once, from the reset observation: the two pinching pads' tactile images
    and the thumb's and index finger's joints, through a linear map fitted on privileged resets
    (``PlugPoseEstimator``; assets/usb_mate_plug_estimator.json, scripts/fit_mate_plug_estimator.py). The
    insertion then runs as the privileged expert's with that belief.

    The port is not estimated: its pose is read from the simulation every step, standing for what the head and
    left wrist cameras show (as ``card_slide``'s observed expert takes the deck's position and yaw). The port's
    settled grasp is invisible to touch (the plate covers the left thumb's pad; the index finger touches it at a
    corner), so no tactile estimate of it exists here; a policy has to read it from its cameras."""

    def __init__(self, env: UsbMateEnv):
        super().__init__(env, blind=False)
        self.estimator = PlugPoseEstimator.for_env(self.env)

    def reset(self) -> None:
        # The reset observation, as the policy receives it (no cameras: the estimate reads touch and joints).
        obs = self.env.robot.observation(())
        self.plug.belief = self.estimator(obs, self.env.pinch_in_palm())
        super().reset()
