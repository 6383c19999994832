"""``bulb_install``: a light bulb pinched by its flat grip collar between thumb and index, pushed along its axis
into a socket and turned until its thread engages.

Paper: "Task Design" (bulb installation). The socket is a static fixture at a random pose; the bulb is held with
a random tilt in the grasp, which touch reveals.

- Bulb (frame ``bulb``: x its axis, pointing from the glass to the base; origin at the grip's centre), 8 g:
  a flat-sided grip collar, the part the pinch holds, a 26 x 12 x 4 mm box (x along the axis, z its thickness,
  across the pinch); the glass globe beyond it (an 11 mm-radius sphere at x = -26 mm, seen but not touched);
  a 3 mm-radius neck; the threaded base, a cylinder of radius 6 mm from x = 18 mm to the base tip at
  x = ``BASE_TIP_X_M`` = 34 mm. Its axis lies in the pad plane, 280 deg about the pinch normal from the pinch's
  x (sideways, away from the index's curl, where the fingers leave room for the socket).
- Socket (frame ``socket``: x points into the bore, the mouth at x = 0): a 12-sided bore of inscribed radius
  6.5 mm (0.5 mm radial clearance), 14 mm deep, in 3 mm walls of low friction (0.05, a smooth shell), behind a
  1 mm-deep lip, the rim, of high friction (1.0) whose opening is 7 mm in radius. A base that arrives more than
  about 1 mm off the axis (a tilt of about 2 deg at the base tip is 1.2 mm) lands on the lip and sticks there:
  it jams on the rim.
- Thread (modelled in the environment): the bore's floor is a separate kinematic (mocap) disc, first at the seat
  depth ``seat_depth_m`` (8 mm). Each control step, while the bulb is *seated* (its base tip within
  ``seat_tol_m`` of the floor's face) and *aligned* (its axis within ``align_tol_rad`` of the socket's), its rotation
  about the socket axis during the step is added to the thread's turn (screwing in is positive about the
  socket's x, i.e. clockwise seen from behind the bulb; the turn is clipped at 0). The floor's depth is
  ``seat_depth_m + thread_pitch_m * turn / (2 pi)``, so the bulb can go deeper only while it is turned; turning
  while misaligned or unseated slips and does nothing.
- Randomised per episode: the arm's base (TaskConfig); the bulb's pose in the grasp: its tilt about the pinch
  normal, the key randomisation (uniform +-12 deg commanded; the grasp settles to within about 10 deg of the
  nominal), and offsets along (+-3 mm) and across (+-2 mm) its axis; the socket's pose: its mouth 40 mm
  beyond the nominal base tip, +-10 mm laterally, its axis tilted by up to +-15 deg about two axes.
- Success: the thread turned by ``engage_turn_rad`` (a quarter turn) and the base tip, inside the bore, at
  least at the engaged depth (``seat_depth_m + thread_pitch_m * engage_turn_rad / (2 pi)`` = 9.5 mm; it
  rests at about 8.6 mm on the floor before any turn). Failure:
  ``dropped`` (the bulb moved more than 10 mm in the hand, or touched the floor). A jam on the rim, or a
  misaligned bulb whose thread never catches, ends in ``timeout``. Contact: any bulb geom touches the socket
  (walls, rim or floor). Progress (for first contact): the base tip's depth along the socket axis, which a good
  attempt only increases (in through the bore, then deeper as the thread turns); first-contact success is
  success without it falling back more than 2 mm after the first contact (TaskConfig.backoff_m). Graded
  progress (``info["progress"]``): half the base tip's depth inside the bore as a fraction of the engaged
  depth, plus half the thread's turn as a fraction of a quarter turn (the largest value of the episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from sata.envs.base import SataEnv, TaskEvents, WorkspaceCameraConfig, pose9
from sata.envs.experts import PoseServoExpert
from sata.envs.grasp import grasp_in_pinch, object_in_palm
from sata.robot import ARM_JOINTS
from sata.sim.robot import set_pad_contact

GRIP_HALF_M = (0.013, 0.006, 0.002)  # the flat grip: along the axis, across it in the pad plane, thickness
GRIP_X_M = 0.0
GLASS_RADIUS_M = 0.011
GLASS_X_M = -0.026
NECK_RADIUS_M = 0.003
BASE_START_X_M = 0.018
BASE_RADIUS_M = 0.006
BASE_TIP_X_M = 0.034
GRASP_AXIS_RAD = math.radians(280)  # direction of the bulb's axis in the pinch's x-y plane
BORE_RADIUS_M = 0.0065  # inscribed radius of the 12-sided bore: 0.5 mm radial clearance
BORE_DEPTH_M = 0.014
BORE_SIDES = 12
RIM_M = 0.001  # depth of the rim's lip
RIM_RADIUS_M = 0.007  # inscribed radius of the lip's opening
WALL_M = 0.003


@dataclass(frozen=True)
class BulbInstallConfig(WorkspaceCameraConfig):
    episode_s: float = 10.0
    # Bulb in the grasp: nominal offset of the grip's centre along the bulb's axis (m), then per episode uniform
    # offsets along and across the bulb's axis and a tilt of the axis about the pinch normal.
    grasp_x_m: float = 0.0
    grasp_offset_x_m: float = 0.003  # half-width, along the bulb's axis
    grasp_offset_y_m: float = 0.002  # half-width, across it (in the pad plane)
    grasp_tilt_rad: float = 0.21  # half-width (about 12 deg), about the pinch normal
    # Socket: its mouth this far beyond the nominal base tip, then a uniform lateral offset and tilts.
    socket_distance_m: float = 0.04
    socket_offset_m: float = 0.01
    socket_tilt_rad: float = 0.26  # half-width of each of two tilts of the socket axis (about 15 deg)
    # Thread.
    seat_depth_m: float = 0.008  # depth of the base tip on the floor before any turn
    seat_tol_m: float = 0.0005  # the base tip this close to the floor counts as seated
    align_tol_rad: float = 0.061  # 3.5 deg between the bulb's and the socket's axes
    thread_pitch_m: float = 0.006  # advance per full turn: a quarter turn advances 1.5 mm
    engage_turn_rad: float = math.pi / 2  # a quarter turn engages the thread
    bulb_mass_kg: float = 0.008


def _rot_x(a: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", a).as_matrix()
    return T


class BulbInstallEnv(SataEnv):
    grasped_body = "bulb"
    starts_from_grasp = True  # its socket is placed from the start grasp: arm_start_m moves the task
    name = "bulb_install"
    task_description = "Push the bulb held between thumb and index into the socket and turn it to engage the thread."
    config_class = BulbInstallConfig

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        c = self.config  # set before the robot's spec is built
        self._attach_head_camera(spec)
        bulb = spec.worldbody.add_body(name="bulb", pos=[0, 0, 1.0])
        bulb.add_freejoint(name="bulb_free")
        cyl = mujoco.mjtGeom.mjGEOM_CYLINDER
        x_axis = [0.7071068, 0, 0.7071068, 0]  # rotates a geom's z (its axis) onto the bulb's x
        grip = bulb.add_geom(name="bulb_grip", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[GRIP_X_M, 0, 0],
                             size=list(GRIP_HALF_M), mass=0.5 * c.bulb_mass_kg, rgba=[0.95, 0.95, 0.85, 1])  # fmt: skip
        set_pad_contact(grip)
        # The glass globe beyond the grip (seen, not touched), and the neck that joins the grip to the base.
        bulb.add_geom(name="bulb_glass", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[GLASS_X_M, 0, 0],
                      size=[GLASS_RADIUS_M, 0, 0], contype=0, conaffinity=0, mass=0.1 * c.bulb_mass_kg,
                      rgba=[0.95, 0.95, 0.8, 0.4])  # fmt: skip
        neck_x0 = GRIP_X_M + GRIP_HALF_M[0]
        bulb.add_geom(name="bulb_neck", type=cyl, quat=x_axis, pos=[0.5 * (neck_x0 + BASE_START_X_M), 0, 0],
                      size=[NECK_RADIUS_M, 0.5 * (BASE_START_X_M - neck_x0), 0], mass=0.05 * c.bulb_mass_kg,
                      rgba=[0.3, 0.3, 0.3, 1])  # fmt: skip
        base = bulb.add_geom(name="bulb_base", type=cyl, quat=x_axis, pos=[0.5 * (BASE_START_X_M + BASE_TIP_X_M), 0, 0],
                             size=[BASE_RADIUS_M, 0.5 * (BASE_TIP_X_M - BASE_START_X_M), 0],
                             mass=0.35 * c.bulb_mass_kg, rgba=[0.7, 0.7, 0.72, 1])  # fmt: skip
        base.friction = [0.05, 0.001, 0.0001]
        socket = spec.worldbody.add_body(name="socket", pos=[0.3, 0, 0.2], mocap=True)
        # The bore's walls (smooth) behind the rim: a lip of rubbery friction whose face is the socket's mouth,
        # its opening 0.5 mm wider than the bore, so only a base that arrives off the axis lands on it.
        outer = BORE_RADIUS_M + WALL_M
        rings = {"wall": (BORE_RADIUS_M, RIM_M, BORE_DEPTH_M, [0.05, 0.001, 0.0001]),
                 "rim": (RIM_RADIUS_M, 0.0, RIM_M, [1.0, 0.005, 0.0001])}  # fmt: skip
        for kind, (r_in, x0, x1, friction) in rings.items():
            half_t = r_in * math.tan(math.pi / BORE_SIDES) + (outer - r_in)  # tangential half-width, overlapping
            r = 0.5 * (r_in + outer)
            for k in range(BORE_SIDES):
                a = 2 * math.pi * k / BORE_SIDES
                q = np.zeros(4)
                mujoco.mju_axisAngle2Quat(q, [1.0, 0, 0], a)
                wg = socket.add_geom(name=f"socket_{kind}{k}", type=mujoco.mjtGeom.mjGEOM_BOX, quat=q.tolist(),
                                     pos=[0.5 * (x0 + x1), -r * math.sin(a), r * math.cos(a)],
                                     size=[0.5 * (x1 - x0), half_t, 0.5 * (outer - r_in)],
                                     rgba=[0.2, 0.2, 0.2, 1] if kind == "wall" else [0.5, 0.3, 0.2, 1])  # fmt: skip
                wg.friction = friction
        socket.add_geom(name="socket_back", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[BORE_DEPTH_M + WALL_M / 2, 0, 0],
                        size=[WALL_M / 2, BORE_RADIUS_M + WALL_M, BORE_RADIUS_M + WALL_M],
                        rgba=[0.2, 0.2, 0.2, 1])  # fmt: skip
        # The thread's floor: a kinematic disc inside the bore whose depth the environment sets.
        floor = spec.worldbody.add_body(name="socket_thread", pos=[0.3, 0, 0.2], mocap=True)
        fg = floor.add_geom(name="socket_thread_floor", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.001, 0, 0],
                            size=[0.001, 0.7 * BORE_RADIUS_M, 0.7 * BORE_RADIUS_M],
                            rgba=[0.8, 0.6, 0.2, 1])  # fmt: skip
        fg.friction = [0.05, 0.001, 0.0001]
        fg.solref = [0.005, 1.0]  # stiff: the base sits on it, not in it

    def __init__(self, config: BulbInstallConfig | None = None, **kw):
        super().__init__(config, **kw)
        self._socket_geoms = self.body_geoms("socket") | self.body_geoms("socket_thread")
        self._socket_mocap = self.model.body("socket").mocapid[0]
        self._thread_mocap = self.model.body("socket_thread").mocapid[0]
        self.T_world_socket = np.eye(4)
        self.turn_rad = 0.0
        self.T_palm_bulb_nominal = None
        self.T_palm_bulb_nominal = self._calibrate_nominal_grasp()

    def _calibrate_nominal_grasp(self) -> np.ndarray:
        """The in-hand bulb pose a grasp with no offset or tilt settles to: what the blind expert assumes. Also aims
        the workspace head camera 2 cm before the nominal socket's mouth."""
        T = self._grasp(np.zeros(3))
        self._aim_head_camera(T[:3, 3] + T[:3, 0] * (BASE_TIP_X_M + self.config.socket_distance_m - 0.02))
        return object_in_palm(self, "bulb")

    def _grasp(self, offset: np.ndarray) -> np.ndarray:
        """Acquires the bulb at ``offset`` = (dx m, dy m, tilt rad) in the pinch; returns the nominal bulb pose."""
        T_nominal = np.eye(4)
        T_nominal[:3, :3] = Rotation.from_euler("z", GRASP_AXIS_RAD).as_matrix()
        T_nominal[:3, 3] = T_nominal[:3, 0] * self.config.grasp_x_m
        return grasp_in_pinch(self, "bulb", "bulb_free", T_nominal, offset)

    def reset_task(self, rng: np.random.Generator) -> None:
        c = self.config
        self.grasp_offset = np.array([rng.uniform(-1, 1) * c.grasp_offset_x_m, rng.uniform(-1, 1) * c.grasp_offset_y_m,
                                      rng.uniform(-1, 1) * c.grasp_tilt_rad])  # fmt: skip
        T_world_nominal = self._grasp(self.grasp_offset)
        # The socket: in front of the nominal base tip, axis near the nominal bulb's axis, random tilts.
        tilt = Rotation.from_euler("yz", rng.uniform(-1, 1, 2) * c.socket_tilt_rad)
        R = T_world_nominal[:3, :3] @ tilt.as_matrix()
        tip = T_world_nominal[:3, 3] + T_world_nominal[:3, 0] * BASE_TIP_X_M
        lateral = (R[:3, 1] * rng.uniform(-1, 1) + R[:3, 2] * rng.uniform(-1, 1)) * c.socket_offset_m
        self.T_world_socket = np.eye(4)
        self.T_world_socket[:3, :3] = R
        self.T_world_socket[:3, 3] = tip + T_world_nominal[:3, 0] * c.socket_distance_m + lateral
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, R.reshape(-1))
        self.data.mocap_pos[self._socket_mocap] = self.T_world_socket[:3, 3]
        self.data.mocap_quat[self._socket_mocap] = q
        self.data.mocap_quat[self._thread_mocap] = q
        self.turn_rad = 0.0
        self._set_floor()
        mujoco.mj_forward(self.model, self.data)
        self._phi = self._bulb_angle()

    # ---- the thread ----------------------------------------------------------------------------------
    def floor_depth(self) -> float:
        c = self.config
        return c.seat_depth_m + c.thread_pitch_m * self.turn_rad / (2 * math.pi)

    def engaged_depth(self) -> float:
        c = self.config
        return c.seat_depth_m + c.thread_pitch_m * c.engage_turn_rad / (2 * math.pi)

    def _set_floor(self) -> None:
        self.data.mocap_pos[self._thread_mocap] = (
            self.T_world_socket[:3, 3] + self.T_world_socket[:3, 0] * self.floor_depth()
        )

    def bulb_in_socket(self) -> np.ndarray:
        """(4, 4) pose of the bulb in the socket frame."""
        return np.linalg.solve(self.T_world_socket, self.body_pose("bulb"))

    def tip_in_socket(self) -> np.ndarray:
        return (self.bulb_in_socket() @ np.array([BASE_TIP_X_M, 0, 0, 1.0]))[:3]

    def misalignment_rad(self) -> float:
        """Angle between the bulb's axis and the socket's."""
        return float(math.acos(np.clip(self.bulb_in_socket()[0, 0], -1.0, 1.0)))

    def _bulb_angle(self) -> float:
        """The bulb's rotation about the socket axis: the angle of its y axis in the socket's y-z plane."""
        y = self.bulb_in_socket()[:3, 1]
        return math.atan2(y[2], y[1])

    def _update_thread(self) -> None:
        c = self.config
        phi = self._bulb_angle()
        dphi = (phi - self._phi + math.pi) % (2 * math.pi) - math.pi
        self._phi = phi
        seated = self.tip_in_socket()[0] >= self.floor_depth() - c.seat_tol_m
        if seated and self.misalignment_rad() < c.align_tol_rad:
            self.turn_rad = float(np.clip(self.turn_rad + dphi, 0.0, c.engage_turn_rad + 0.5))
            self._set_floor()

    def evaluate(self) -> TaskEvents:
        c = self.config
        self._update_thread()  # takes effect from the next control step
        p = self.tip_in_socket()
        inside = math.hypot(p[1], p[2]) < BORE_RADIUS_M
        success = inside and self.turn_rad >= c.engage_turn_rad and p[0] >= self.engaged_depth()
        failure = "dropped" if self.held_dropped() else None
        contact = self.geoms_in_contact(self._held_geoms, self._socket_geoms)
        # Progress: half for the base tip's depth in the bore (a fraction of the engaged depth, 0 outside the
        # bore), half for the thread's turn (a fraction of engage_turn_rad).
        depth = min(max(p[0], 0.0) / self.engaged_depth(), 1.0) if inside else 0.0
        progress = 0.5 * depth + 0.5 * min(self.turn_rad / c.engage_turn_rad, 1.0)
        return TaskEvents(success=bool(success), failure=failure, contact=contact, progress_m=float(p[0]),
                          progress=float(progress))  # fmt: skip

    def task_state(self) -> dict:
        return {"grasp_offset": self.grasp_offset.tolist(), "T_world_socket": self.T_world_socket.tolist(),
                "T_world_base": self.T_world_base.tolist(), "turn_rad": self.turn_rad}  # fmt: skip

    privileged_dim = 19

    def privileged_state(self) -> np.ndarray:
        """The socket's pose in the arm's base frame and the bulb's pose in the palm (the in-hand pose), each
        ``pose9``, and the thread's turn so far (rad)."""
        return np.r_[self.in_base(self.T_world_socket), pose9(object_in_palm(self, "bulb")), self.turn_rad].astype(
            np.float32
        )

    def make_expert(self, blind: bool = False, kind: str | None = None) -> PoseServoExpert:
        return BulbExpert(self, blind=self.expert_kind(blind, kind) == "blind")


class BulbExpert(PoseServoExpert):
    """Aligns the bulb's axis with the socket's 12 mm in front of the mouth, pushes the base onto the floor,
    then turns the bulb about the socket axis with the wrist (one continuous turn, within the joints' ranges)
    while following the thread's advance, pressing a little past it.

    Privileged: the true in-hand bulb pose, re-read every step. Blind: the in-hand pose of a grasp with no
    offset or tilt (``T_palm_bulb_nominal``)."""

    pre_m = -0.012  # base tip depth of the aligned pre-insertion pose
    push_m = 0.0015  # pressed past the floor: the servo's compliance sets the force
    turn_speed_rad_s = 0.5
    turn_extra_rad = 0.2  # turns past the engaged turn, for slip and lag

    def reset(self) -> None:
        super().reset()
        env = self.env
        self.phase = "approach"
        self.depth_m = self.pre_m
        self.turn_cmd = 0.0
        self.settle = 0
        self._q_prev = None
        # Velocity feed-forward: a position servo with damping kv lags a ramp by (kv / kp) * speed, which for
        # the arm's prismatic joints is several millimetres while the wrist swings the bulb round; the bore has
        # 0.5 mm of clearance. Leading each arm target by that lag keeps the bulb on the socket's axis.
        act = [env.model.actuator(n).id for n in ARM_JOINTS]
        self._lead_s = -env.model.actuator_biasprm[act, 2] / env.model.actuator_gainprm[act, 0]
        self._T_tool_plan_inv = np.linalg.inv(self.tool_in_palm())
        # The aligned orientation closest to the believed current one: no needless spin about the axis.
        R_bulb = (env.palm_pose() @ self.tool_in_palm())[:3, :3]
        R_socket = env.T_world_socket[:3, :3]
        rv = np.cross(R_bulb[:, 0], R_socket[:, 0])
        s, cth = np.linalg.norm(rv), float(R_bulb[:, 0] @ R_socket[:, 0])
        R_min = Rotation.from_rotvec(rv / s * math.atan2(s, cth)).as_matrix() if s > 1e-9 else np.eye(3)
        # Pre-turned back by half the turn to come, so that the wrist swings symmetrically about its start.
        self.turn_end = env.config.engage_turn_rad + self.turn_extra_rad
        self.R_socket_bulb0 = _rot_x(-0.5 * self.turn_end)[:3, :3] @ R_socket.T @ R_min @ R_bulb

    def act(self, obs=None) -> np.ndarray:
        q = super().act(obs)
        # The lead follows the planned command through the in-hand pose at the start, not the per-step
        # correction for the bulb's in-hand motion: leading that feedback would amplify it.
        q_plan = self.env.arm_q_for_palm(self.T_cmd @ self._T_tool_plan_inv, q_near=self.q_arm)
        if self._q_prev is not None:
            q[: len(ARM_JOINTS)] += self._lead_s * (q_plan - self._q_prev) / self.env.dt_s
        self._q_prev = q_plan
        return q

    def tool_in_palm(self) -> np.ndarray:
        env = self.env
        return env.T_palm_bulb_nominal if self.blind else object_in_palm(env, "bulb")

    def _bulb_at(self, depth_m: float, turn_rad: float = 0.0) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_socket_bulb0
        T[0, 3] = depth_m - BASE_TIP_X_M
        return self.env.T_world_socket @ _rot_x(turn_rad) @ T

    def target_tool(self) -> np.ndarray:
        c, dt = self.env.config, self.env.dt_s
        if self.phase == "approach":
            T_pre = self._bulb_at(self.pre_m)
            if not self.reached(T_pre, tol_m=0.0005, tol_rad=0.02):
                return T_pre
            self.phase = "insert"
        seat = c.seat_depth_m + self.push_m
        if self.phase == "insert":
            self.depth_m = min(seat, self.depth_m + self.insert_speed_m_s * dt)
            if self.depth_m >= seat:
                self.settle += 1
                if self.settle > 8:
                    self.phase = "turn"
            return self._bulb_at(self.depth_m)
        self.turn_cmd = min(self.turn_end, self.turn_cmd + self.turn_speed_rad_s * dt)
        depth = seat + c.thread_pitch_m * self.turn_cmd / (2 * math.pi)
        return self._bulb_at(depth, self.turn_cmd)
