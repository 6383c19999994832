"""``usb_insert``: a USB-C-like plug pinched between thumb and index, inserted into a port.

Paper: "Task Design" (bimanual USB-C mating). First version: the port is a free-floating fixture at a random
pose (a static body) instead of a plug held by a second hand; the bimanual version is the stated next step.

- Plug: a 36 x 12 x 4 mm box (x its long axis, the tip at +x; z its thickness, across the pinch), 5 g.
- Port: a 13 x 5 mm slot, 8 mm deep (0.5 mm clearance per side), in the frame ``port``: x points into the
  slot, the mouth is at x = 0 and the bottom at x = 8 mm.
- Randomised per episode: the arm's base (TaskConfig), the plug's pose in the grasp (offset along and across
  the plug, yaw about the pinch normal) and the port's pose (position and direction around the nominal
  approach).
- Success: the plug's tip at least ``success_depth_m`` inside the slot. Failure: ``dropped`` (the plug moved
  more than 10 mm in the hand, or touched the floor). Progress (for first contact): the tip's depth. Graded
  progress (``info["progress"]``): the largest depth of the tip inside the slot as a fraction of
  ``success_depth_m`` (0 until the tip is inside the slot's outline).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from sata.envs.base import SataEnv, TaskEvents, WorkspaceCameraConfig, pose9
from sata.envs.experts import PoseServoExpert
from sata.envs.grasp import grasp_in_pinch, object_in_palm
from sata.sim.robot import set_pad_contact

PLUG_HALF_M = (0.018, 0.006, 0.002)
SLOT_HALF_M = (0.0065, 0.0025)  # half width (port y) and half height (port z) of the slot
SLOT_DEPTH_M = 0.008
WALL_M = 0.003


@dataclass(frozen=True)
class UsbInsertConfig(WorkspaceCameraConfig):
    episode_s: float = 8.0
    # Plug in the grasp: nominal offset along the pinch x (m), then uniform offsets and yaw per episode.
    grasp_x_m: float = 0.008
    grasp_offset_x_m: float = 0.003  # half-width, along the plug
    grasp_offset_y_m: float = 0.002  # half-width, across the plug
    grasp_yaw_rad: float = 0.17  # half-width (about 10 deg), about the pinch normal
    # Port: its mouth this far beyond the nominal plug tip, then a uniform lateral offset and direction.
    port_distance_m: float = 0.04
    port_offset_m: float = 0.01
    port_tilt_rad: float = 0.26  # half-width of each of two tilts of the insertion axis (about 15 deg)
    port_roll_rad: float = 0.17
    success_depth_m: float = 0.0075  # of SLOT_DEPTH_M = 8 mm
    plug_mass_kg: float = 0.005


class UsbInsertEnv(SataEnv):
    name = "usb_insert"
    task_description = "Insert the USB-C plug held between thumb and index into the port."
    config_class = UsbInsertConfig
    grasped_body = "plug"
    starts_from_grasp = True  # its port is placed from the start grasp: arm_start_m moves the task

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        c = self.config  # set before the robot's spec is built
        self._attach_head_camera(spec)
        plug = spec.worldbody.add_body(name="plug", pos=[0, 0, 1.0])
        plug.add_freejoint(name="plug_free")
        g = plug.add_geom(name="plug_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PLUG_HALF_M),
                          mass=c.plug_mass_kg, rgba=[0.75, 0.75, 0.8, 1])  # fmt: skip
        set_pad_contact(g)
        port = spec.worldbody.add_body(name="port", pos=[0.3, 0, 0.2], mocap=True)
        hy, hz, d, w = SLOT_HALF_M[0], SLOT_HALF_M[1], SLOT_DEPTH_M / 2, WALL_M / 2
        walls = {
            "top": ([d, 0, hz + w], [d, hy + 2 * w, w]),
            "bottom": ([d, 0, -hz - w], [d, hy + 2 * w, w]),
            "left": ([d, hy + w, 0], [d, w, hz]),
            "right": ([d, -hy - w, 0], [d, w, hz]),
            "back": ([2 * d + w, 0, 0], [w, hy + 2 * w, hz + 2 * w]),
        }
        for name, (pos, size) in walls.items():
            wg = port.add_geom(name=f"port_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
                               rgba=[0.2, 0.45, 0.85, 1])  # fmt: skip
            wg.friction = [0.3, 0.005, 0.0001]

    def __init__(self, config: UsbInsertConfig | None = None, **kw):
        super().__init__(config, **kw)
        self._port_geoms = self.body_geoms("port")
        self._port_mocap = self.model.body("port").mocapid[0]
        self.T_palm_plug_nominal = self._calibrate_nominal_grasp()

    def _calibrate_nominal_grasp(self) -> np.ndarray:
        """The in-hand plug pose a grasp with no offset settles to: what the blind expert assumes. Also aims the
        workspace head camera 2 cm before the nominal port's mouth."""
        T = self._grasp(np.zeros(3))
        self._aim_head_camera(T[:3, 3] + T[:3, 0] * (PLUG_HALF_M[0] + self.config.port_distance_m - 0.02))
        return object_in_palm(self, "plug")

    def _grasp(self, offset: np.ndarray) -> np.ndarray:
        """Acquires the plug at ``offset`` = (dx m, dy m, yaw rad) in the pinch; returns the nominal plug pose."""
        T_nominal = np.eye(4)
        T_nominal[0, 3] = self.config.grasp_x_m
        return grasp_in_pinch(self, "plug", "plug_free", T_nominal, offset)

    def reset_task(self, rng: np.random.Generator) -> None:
        c = self.config
        self.grasp_offset = np.array([rng.uniform(-1, 1) * c.grasp_offset_x_m, rng.uniform(-1, 1) * c.grasp_offset_y_m,
                                      rng.uniform(-1, 1) * c.grasp_yaw_rad])  # fmt: skip
        T_world_nominal = self._grasp(self.grasp_offset)
        # The port: in front of the nominal plug tip, axis near the nominal plug's x, random tilt and roll.
        tilt = Rotation.from_euler("yzx", [rng.uniform(-1, 1) * c.port_tilt_rad, rng.uniform(-1, 1) * c.port_tilt_rad,
                                           rng.uniform(-1, 1) * c.port_roll_rad])  # fmt: skip
        R = T_world_nominal[:3, :3] @ tilt.as_matrix()
        tip = T_world_nominal[:3, 3] + T_world_nominal[:3, 0] * PLUG_HALF_M[0]
        lateral = R[:3, 1] * rng.uniform(-1, 1) * c.port_offset_m + R[:3, 2] * rng.uniform(-1, 1) * c.port_offset_m
        self.T_world_port = np.eye(4)
        self.T_world_port[:3, :3] = R
        self.T_world_port[:3, 3] = tip + T_world_nominal[:3, 0] * c.port_distance_m + lateral
        self.data.mocap_pos[self._port_mocap] = self.T_world_port[:3, 3]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, R.reshape(-1))
        self.data.mocap_quat[self._port_mocap] = q
        mujoco.mj_forward(self.model, self.data)

    def tip_in_port(self) -> np.ndarray:
        tip = self.body_pose("plug") @ np.array([PLUG_HALF_M[0], 0, 0, 1.0])
        return np.linalg.solve(self.T_world_port, tip)[:3]

    def evaluate(self) -> TaskEvents:
        p = self.tip_in_port()
        inside = abs(p[1]) < SLOT_HALF_M[0] and abs(p[2]) < SLOT_HALF_M[1]
        success = inside and p[0] >= self.config.success_depth_m
        failure = "dropped" if self.held_dropped() else None
        contact = self.geoms_in_contact(self._held_geoms, self._port_geoms)
        # Progress: the tip's depth in the slot as a fraction of the success depth (0 outside the slot).
        progress = max(p[0], 0.0) / self.config.success_depth_m if inside else 0.0
        return TaskEvents(success=bool(success), failure=failure, contact=contact, progress_m=float(p[0]),
                          progress=float(progress))  # fmt: skip

    def task_state(self) -> dict:
        return {"grasp_offset": self.grasp_offset.tolist(), "T_world_port": self.T_world_port.tolist(),
                "T_world_base": self.T_world_base.tolist()}  # fmt: skip

    privileged_dim = 18

    def privileged_state(self) -> np.ndarray:
        """The port's pose in the arm's base frame and the plug's pose in the palm (the in-hand pose), each
        ``pose9``."""
        return np.r_[self.in_base(self.T_world_port), pose9(object_in_palm(self, "plug"))].astype(np.float32)

    def make_expert(self, blind: bool = False, kind: str | None = None) -> PoseServoExpert:
        return UsbExpert(self, blind=self.expert_kind(blind, kind) == "blind")


class UsbExpert(PoseServoExpert):
    """Aligns the plug with the slot 12 mm in front of the mouth, then pushes it in along the slot's axis.

    Privileged: the true in-hand plug pose, re-read every step (so it corrects for slip). Blind: the in-hand
    pose of a grasp with no offset (``T_palm_plug_nominal``), i.e. no knowledge of the in-hand offset."""

    pre_m = -0.012  # tip depth of the aligned pre-insertion pose
    end_m = SLOT_DEPTH_M + 0.0015  # pushes a little past the bottom: the servo's compliance sets the force

    def reset(self) -> None:
        super().reset()
        self.phase = "approach"
        self.depth_m = self.pre_m

    def tool_in_palm(self) -> np.ndarray:
        env = self.env
        return env.T_palm_plug_nominal if self.blind else object_in_palm(env, "plug")

    def _plug_at(self, depth_m: float) -> np.ndarray:
        T_port_plug = np.eye(4)
        T_port_plug[0, 3] = depth_m - PLUG_HALF_M[0]
        return self.env.T_world_port @ T_port_plug

    def target_tool(self) -> np.ndarray:
        if self.phase == "approach":
            T_pre = self._plug_at(self.pre_m)
            if not self.reached(T_pre, tol_m=0.0007, tol_rad=0.02):
                return T_pre
            self.phase = "insert"
        self.depth_m = min(self.end_m, self.depth_m + self.insert_speed_m_s * self.env.dt_s)
        return self._plug_at(self.depth_m)
