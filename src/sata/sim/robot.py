"""The SaTA hand as a MuJoCo robot: the packaged URDF, position actuators on every joint, tactile fingertips,
cameras, and the contact and solver settings that keep a pinch grasp from slipping.

Paper: "Hardware Platform" (target joint positions out, 30 Hz control). The action is the vector of target
joint positions in ``joint_names`` order; physics runs at 1/480 s, 16 substeps per 30 Hz control step.
The task environments (a later step) add their objects to the spec before it compiles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sata.robot import (
    ARM_JOINTS,
    FINGERS,
    HAND_BASE_LINK,
    ROBOT_JOINTS,
    SENSOR_LINKS,
    bimanual_urdf_path,
    hand_urdf_path,
    robot_names,
)
from sata.robot.description import rpy_to_matrix
from sata.sim.tactile import TactilePadConfig, TactileReader, add_tactile_pads


@dataclass(frozen=True)
class SimConfig:
    """The simulated robot: one arm + right hand, or both arms and hands (``robot="bimanual"``)."""

    # "right": sata_hand_right.urdf (28 joints, five pads, cameras head and wrist). "bimanual":
    # sata_bimanual.urdf (56 joints left_ then right_, ten pads, cameras head, left_wrist and right_wrist; the
    # bases where the URDF puts them, facing each other 0.6 m apart, raised by base_pos_m's z).
    robot: str = "right"
    control_hz: float = 30.0
    substeps: int = 17  # physics steps per control step: timestep = 1 / (30 * 17) s = 1.96 ms
    tactile: TactilePadConfig = field(default_factory=TactilePadConfig)
    camera_hw: tuple[int, int] = (64, 64)  # (H, W) of every RGB camera
    # Where the arm's base sits in the world (m, rad); tasks randomise it per episode.
    base_pos_m: tuple[float, float, float] = (0.0, 0.0, 0.35)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Position-servo stiffness; damping is critical (dampratio 1).
    kp_arm_prismatic: float = 2000.0  # N/m
    kp_arm_revolute: float = 50.0  # N m / rad
    kp_finger: float = 2.0  # N m / rad
    armature_finger: float = 0.001  # kg m^2: keeps light finger links stable under stiff servos
    armature_arm: float = 0.01

    @property
    def timestep_s(self) -> float:
        return 1.0 / (self.control_hz * self.substeps)


# Contact parameters of the fingertip pads, from the pinch-grasp prototype (stack facts): soft-ish, elliptic
# friction cone with torsional and rolling friction (condim 6).
PAD_CONTACT = {
    "condim": 6,
    "friction": [1.0, 0.005, 0.0001],
    "solref": [0.004, 1.0],
    "solimp": [0.95, 0.99, 0.001, 0.5, 2.0],  # MuJoCo's last two defaults (midpoint, power)
}


def set_pad_contact(geom) -> None:
    """Gives an MjSpec geom the fingertip pads' contact parameters (``PAD_CONTACT``): the pads themselves, and the
    gripped surfaces of held objects."""
    geom.condim, geom.friction = PAD_CONTACT["condim"], PAD_CONTACT["friction"]
    geom.solref, geom.solimp = PAD_CONTACT["solref"], PAD_CONTACT["solimp"]


def _mat_quat(R: np.ndarray) -> list[float]:
    """3x3 rotation -> MuJoCo quaternion (w, x, y, z)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(-1))
    return q.tolist()


def robot_sides(config: SimConfig) -> tuple[str, ...]:
    """The name prefixes of the robot's arms: ("",) for one arm, ("left_", "right_") for both."""
    if config.robot not in ("right", "bimanual"):
        raise ValueError(f"unknown SimConfig.robot {config.robot!r}; known: 'right', 'bimanual'")
    return ("",) if config.robot == "right" else ("left_", "right_")


def build_robot_spec(config: SimConfig, add_task: Callable[[mujoco.MjSpec], None] | None = None) -> mujoco.MjSpec:
    """The MjSpec of the robot in a world with a floor, a light and the cameras; ``add_task`` adds objects."""
    sides = robot_sides(config)
    names = robot_names(config.robot)
    urdf = hand_urdf_path("right") if sides == ("",) else bimanual_urdf_path()
    spec = mujoco.MjSpec.from_file(str(urdf))
    spec.option.timestep = config.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.option.noslip_iterations = 5
    spec.visual.quality.shadowsize = 0  # shadows dominate CPU rendering
    spec.visual.quality.offsamples = 0
    # Coarser capsule and cylinder tessellation: 28 slices cost 7 ms per 64x64 CPU frame, 8 slices 1.5 ms.
    spec.visual.quality.numslices = 8
    spec.visual.quality.numstacks = 4
    spec.visual.global_.offwidth = max(640, config.camera_hw[1])
    spec.visual.global_.offheight = max(480, config.camera_hw[0])

    if sides == ("",):
        base = spec.body("base")
        base.pos = list(config.base_pos_m)
        base.quat = _mat_quat(rpy_to_matrix(config.base_rpy))
    else:  # the URDF's placement, raised to the single arm's height
        for side in sides:
            base = spec.body(f"{side}base")
            base.pos = [base.pos[0], base.pos[1], base.pos[2] + config.base_pos_m[2]]
    arm_joints = {side + j for side in sides for j in ARM_JOINTS}
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0  # the servos hold positions; gravity acts on the objects only
    for name in names.joints:
        joint = spec.joint(name)
        arm = name in arm_joints
        joint.armature = config.armature_arm if arm else config.armature_finger
        act = spec.add_actuator()
        act.name = name
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        if arm:
            kp = config.kp_arm_prismatic if joint.type == mujoco.mjtJoint.mjJNT_SLIDE else config.kp_arm_revolute
            act.forcerange = [-500.0, 500.0]
        else:
            kp = config.kp_finger
            act.forcerange = [-5.0, 5.0]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.set_to_position(kp=kp, dampratio=1.0, inheritrange=True)
    # Fingertip pads: contact parameters and the tactile sensors.
    sensors = set(names.sensors)
    for geom in spec.geoms:
        parent = geom.parent.name if geom.parent is not None else ""
        if parent in sensors and geom.contype:
            set_pad_contact(geom)
    add_tactile_pads(spec, names.sensors, config.tactile)
    # The arm is a kinematic stand-in: its base and wrist shapes are markers, not obstacles.
    markers = {side + b for side in sides for b in ("base", "wrist", *(f"{j}_link" for j in ARM_JOINTS))}
    for geom in spec.geoms:
        if geom.parent is not None and geom.parent.name in markers:
            geom.contype = 0
            geom.conaffinity = 0
    for side in sides:
        # The proximal phalanges start inside the palm box at their joints: those contacts are not real.
        palm = side + HAND_BASE_LINK
        for f in FINGERS:
            first = "thumb_metacarpal" if f == "thumb" else f"{f}_proximal"
            spec.add_exclude(bodyname1=palm if f != "little" else f"{side}little_metacarpal", bodyname2=side + first)
        spec.add_exclude(bodyname1=palm, bodyname2=f"{side}little_proximal")
        spec.add_exclude(bodyname1=palm, bodyname2=f"{side}thumb_proximal")  # the thumb rests along the palm at zero

    world = spec.worldbody
    # (a plane's third size is its render grid spacing: 0.01 m made 40k quads and 10 ms per CPU frame)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.25], rgba=[0.8, 0.8, 0.8, 1])
    world.add_light(name="top", pos=[0, 0, 1.5], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    # The head camera looks at the workspace in front of the base; the wrist camera along the fingers.
    head = world.add_camera(name="head", pos=[-0.25, 0.0, 0.75])
    head.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
    head.targetbody = sides[-1] + HAND_BASE_LINK  # the right palm (a bimanual task aims its own head camera)
    head.fovy = 60.0
    for side in sides:
        # On the palmar side of the wrist, 6 cm out from the palm, looking along the fingers at the thumb-index
        # pinch and past it (where held objects meet their targets); the back of the hand is up in the image.
        wrist = spec.body(side + HAND_BASE_LINK).add_camera(name=f"{side}wrist", pos=[0.06, -0.02, 0.0])
        wrist.quat = _look_quat(forward=(-0.15, 0.1, 1.0), up=(-1.0, 0.0, 0.0))
        wrist.fovy = 90.0
    if add_task is not None:
        add_task(spec)
    return spec


def _look_quat(forward, up) -> list[float]:
    """Quaternion of a camera frame whose -z looks along ``forward`` with image-up ``up`` (in the parent)."""
    f = np.asarray(forward, float) / np.linalg.norm(forward)
    u = np.asarray(up, float) - np.dot(up, f) * f
    u /= np.linalg.norm(u)
    z = -f
    x = np.cross(u, z)
    return _mat_quat(np.stack([x, u, z], axis=1))


class SimRobot:
    """A compiled robot: ``reset(q)``, ``step(target_q)`` at the control rate, ``observation()``."""

    joint_names = ROBOT_JOINTS
    sensor_links = SENSOR_LINKS

    def __init__(self, config: SimConfig | None = None, add_task: Callable[[mujoco.MjSpec], None] | None = None):
        self.config = config or SimConfig()
        self.sides = robot_sides(self.config)
        names = robot_names(self.config.robot)
        self.joint_names, self.sensor_links = names.joints, names.sensors
        self.spec = build_robot_spec(self.config, add_task)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.jnt_qposadr[self.model.joint(n).id] for n in self.joint_names])
        self._vadr = np.array([self.model.jnt_dofadr[self.model.joint(n).id] for n in self.joint_names])
        self._act = np.array([self.model.actuator(n).id for n in self.joint_names])
        self.tactile = TactileReader(self.model, self.sensor_links, self.config.tactile)
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}  # (H, W) -> renderer

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def qvel(self) -> np.ndarray:
        """Joint velocities (rad/s, m/s) in ``joint_names`` order."""
        return self.data.qvel[self._vadr].copy()

    def reset(self, q: np.ndarray | None = None) -> None:
        mujoco.mj_resetData(self.model, self.data)
        q = np.zeros(len(self.joint_names)) if q is None else np.asarray(q, float)
        self.data.qpos[self._qadr] = q
        self.data.ctrl[self._act] = q
        mujoco.mj_forward(self.model, self.data)

    def step(self, target_q: np.ndarray) -> None:
        """Holds ``target_q`` (rad, m; ``joint_names`` order, clipped to the joint ranges) for one control step."""
        target_q = np.asarray(target_q, float)
        if target_q.shape != (len(self.joint_names),):
            raise ValueError(f"expected {len(self.joint_names)} joint targets in the order {list(self.joint_names)}, "
                             f"got shape {target_q.shape}")  # fmt: skip
        lo, hi = self.model.actuator_ctrlrange[self._act].T
        self.data.ctrl[self._act] = np.clip(target_q, lo, hi)
        # The tactile sensors cost about a quarter of a substep and are read once per control step.
        opt = self.model.opt
        opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
        try:
            mujoco.mj_step(self.model, self.data, nstep=self.config.substeps - 1)
        finally:
            opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        mujoco.mj_step(self.model, self.data)

    def observation(self, cameras: tuple[str, ...] = ("head", "wrist")) -> dict[str, np.ndarray]:
        """The contract's keys: state (J,), each camera (H, W, 3) uint8, each tactile image (rows, cols, 3) uint8
        (``TactileReader.encode``: depth, shear x, shear y) and each tactile depth image (rows, cols) float32 (m)."""
        obs = {"observation.state": self.q.astype(np.float32)}
        for cam in cameras:
            obs[f"observation.images.{cam}"] = self.render(cam)
        tactile = self.tactile.read(self.data)  # (S, 3, rows, cols): depth (m), shear x, y (Pa)
        images = self.tactile.encode(tactile)  # (S, rows, cols, 3) uint8
        for s, link in enumerate(self.sensor_links):
            finger = link.removesuffix("_tactile")
            obs[f"observation.images.tactile_{finger}"] = images[s]
            obs[f"observation.tactile_depth.{finger}"] = tactile[s, 0]
        return obs

    def render(self, camera: str, size_hw: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W, 3) uint8 image of ``camera``: at the policy's ``camera_hw``, or at ``size_hw`` (a separate
        renderer, for videos a person watches; the policy's images are unaffected).

        The URDF's visual shapes (geom group 1) duplicate its collision shapes, which carry the same colours,
        so only the collision shapes are drawn: 0.8 instead of 1.4 ms per 64 x 64 frame on one CPU core. Skybox,
        reflections and shadows are off."""
        size_hw = tuple(self.config.camera_hw) if size_hw is None else tuple(size_hw)
        renderer = self._renderers.get(size_hw)
        if renderer is None:
            renderer = self._renderers[size_hw] = mujoco.Renderer(self.model, *size_hw)
            for flag in (mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_REFLECTION,
                         mujoco.mjtRndFlag.mjRND_SHADOW):  # fmt: skip
                renderer.scene.flags[flag] = 0
            self._scene_option = mujoco.MjvOption()
            self._scene_option.geomgroup[1] = 0
        renderer.update_scene(self.data, camera, scene_option=self._scene_option)
        return renderer.render()

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
