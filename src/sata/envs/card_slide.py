"""``card_slide``: the thumb drags the top card of a deck around its corner to fan it to a target angle.

Paper: "Task Design" (contact-rich, force-limited sliding). The thumb pad presses on the top card and drags it
by friction along an arc about the card's pivot corner; too hard a press bends the card, losing the card's
surface scatters the deck.

- Table: a static box, top at ``TABLE_TOP_M``. Deck: a 91 x 66 mm block on a tilted support (a mocap body
  ``deck``, visual support below it) whose frame has its origin at the centre of the deck's top surface, z its
  outward normal, x its long axis (away from the arm's base when the deck's yaw is zero).
- Top card: an 88 x 63 x 0.6 mm box, 2 g, on a hinge about the deck's normal at its corner (-44, 31.5) mm in
  the deck frame (the pivot; the body ``card`` has its origin there, on the card's top surface, x along the
  card, y across it, the card at y < 0). The fan angle is the hinge angle, positive clockwise seen from above
  (so that the pad's press, whose compliance pushes it slightly tangentially, nudges the card forward, not
  back). The hinge has Coulomb friction ``card_friction_nm`` and damping ``card_damping``: at the press point
  (80 mm from the pivot) the pad must pull about 0.25 N tangentially, which with the pad-card friction
  ``card_mu`` needs about that much normal force. The card's contact parameters take priority over the pad's:
  sliding friction only (condim 3; with the pad's condim 6 its tiny rolling friction shares the elliptic cone
  and the pad creeps across the card at a fraction of mu N). Card-deck contact is filtered (parent and child).
- Hand: ``CARD_POSE``, the thumb abducted with its pad facing away from the palm, the other fingers curled: every
  other hand geom is at least 19 mm behind the pad's plane, so only the thumb can touch the card. The pad's
  normal compliance is the thumb's servos' (kp 2 N m/rad, in series with the arm's 2000 N/m and the pad's soft
  contact: about 280 N/m measured), so the expert's press depth beyond the surface sets the normal force. The
  expert presses 3 mm (peak force about 1.1 N, 1.3 N at most); with the true deck pose it succeeds on 10/10
  seeds at press depths from 1 to 5 mm (peaks 0.6-1.8 N), and fails at 0.5 mm (the card is not dragged) and
  would bend the card beyond about 6 mm: a window a few millimetres wide, which the deck's tilt and height
  (unknown to the blind expert) exceed.
- Randomised per episode: the arm's base (TaskConfig); the deck's position on the table (``deck_offset_m``),
  yaw (``deck_yaw_rad``), height above the table (``deck_height_m`` +- ``deck_height_offset_m``, the pile's
  thickness) and tilt (a random axis in the table plane, angle uniform in [0, ``deck_tilt_rad``]); the target fan
  angle (``fan_deg`` +- ``fan_offset_deg``).
- Success: the card's fan angle (its hinge angle) within ``fan_tol_deg`` of the target while the thumb no longer
  touches the card (it has lifted off). Failures, checked every control step: ``bent`` (the thumb-card normal
  force, the sum over their contacts at the end of the control step, above ``bend_force_n``); ``scattered``
  (the thumb's pad centre outside the card's outline while the thumb touches the card, any hand geom touching
  the deck, the table or the floor, a hand geom other than the thumb's touching the card, or the card fanned
  more than ``overshoot_deg`` past the target: pushed off the deck). Contact (for first contact): a thumb geom
  touches the card. Progress: the arc length (m) of the card's far corner, fan angle x 108 mm. Graded
  progress (``info["progress"]``): the largest fan angle reached as a fraction of the target (1 at success;
  a card fanned to the target but not released, or pushed past it, also reaches 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from sata.envs.base import SataEnv, TaskConfig, TaskEvents
from sata.envs.experts import PoseServoExpert
from sata.envs.grasp import hand_q
from sata.robot import ARM_JOINTS, ROBOT_JOINTS
from sata.sim.robot import PAD_CONTACT, _look_quat

CARD_HALF_M = (0.044, 0.0315, 0.0003)
CARD_GAP_M = 0.0002  # between the deck's top and the card's bottom
DECK_HALF_M = (0.0455, 0.033)
DECK_PLATE_M = 0.006  # half thickness of the deck's collision block under the card
PIVOT_M = (-CARD_HALF_M[0], CARD_HALF_M[1])  # the card's pivot corner in the deck frame
PRESS_IN_CARD_M = (0.074, -0.0315)  # the nominal press point in the card frame (from the pivot)
CARD_RADIUS_M = 2 * math.hypot(CARD_HALF_M[0], CARD_HALF_M[1])  # pivot to the far corner
TABLE_TOP_M = 0.15
TARGET_MARKER_RADIUS_M = 0.008
DECK_NOMINAL_XY_M = (0.2, 0.0)  # the deck's nominal centre in the arm base's nominal frame (world)
# The pad's orientation in the card frame: z against the card's normal, x turned -30 deg about it, which puts
# the palm between the pad and the arm's base (arm yaw near 0 at a deck yaw of 0).
R_CARD_PAD = Rotation.from_euler("z", -30, degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])

# The hand: thumb abducted and flexed at the CMC with its pad facing away from the palm, the other fingers
# curled into a fist (a posture search over the thumb's joints; other geoms >= 19 mm behind the pad plane).
CARD_POSE: dict[str, float] = {
    "thumb_cmc_abd": 0.79, "thumb_cmc_flex": 1.10, "thumb_cmc_rot": -0.21, "thumb_mcp": -0.18, "thumb_ip": -0.20,
    **{f"{f}_{j}": v for f in ("index", "middle", "ring") for j, v in
       (("mcp_abd", 0.0), ("mcp_flex", 1.5), ("pip", 1.6), ("dip", 1.2))},
    "little_mcp_abd": 0.0, "little_mcp_flex": 1.5, "little_pip": 1.4, "little_dip": 1.0,
}  # fmt: skip


@dataclass(frozen=True)
class CardSlideConfig(TaskConfig):
    episode_s: float = 10.0
    # Deck: its centre at DECK_NOMINAL_XY_M plus a uniform offset (half-width, m), yaw, height and tilt.
    deck_offset_m: float = 0.03
    deck_yaw_rad: float = 0.4
    deck_height_m: float = 0.04  # of the deck's top above the table
    deck_height_offset_m: float = 0.006  # half-width
    deck_tilt_rad: float = 0.21  # the largest tilt (about 12 deg); the angle is uniform in [0, it]
    # The target fan angle (deg): nominal and half-width of the uniform offset; success tolerance.
    fan_deg: float = 30.0
    fan_offset_deg: float = 8.0
    fan_tol_deg: float = 2.5
    # Where the experts press on the card: press_point_m plus a uniform offset per episode of up to these
    # half-widths (m; x along the card from the pivot, y across it). 0: always the nominal point. A policy's
    # landings scatter 5-10 mm (docs/results.md), and with one press point in every demonstration the thumb's
    # place on the card stands in for the card's angle (session 14); varied, the card must be read.
    press_offset_m: tuple[float, float] = (0.0, 0.0)
    # The nominal press point itself (m, in the card frame: x along the card from the pivot, y across it, on the
    # card: 0 < x < 88 mm, -63 mm < y < 0); the robot starts with its pad 60 mm above it on the nominal deck. The
    # default, 14 mm from the card's far end, is where every dataset before session 29 pressed; a policy landing
    # anywhere from 57 to 105 mm along often touches down off the card from there (docs/results.md, session 29).
    press_point_m: tuple[float, float] = PRESS_IN_CARD_M
    overshoot_deg: float = 10.0  # fanned this far past the target: the card is off the deck (scattered)
    bend_force_n: float = 2.0  # thumb-card normal force above this bends the card
    card_friction_nm: float = 0.015  # Coulomb friction of the card's hinge (N m)
    card_damping: float = 0.02  # N m s / rad
    card_mass_kg: float = 0.002
    card_mu: float = 1.0  # pad-card sliding friction
    # The head camera. "across": fixed in the world across the table from the arm, looking down at the deck's
    # nominal centre from ``head_camera_distance_m`` at ``head_camera_elevation_deg`` with a ``head_camera_fovy_deg``
    # field of view (about 4 mm per pixel at 64 x 64), so the deck's position and yaw are in view before the hand
    # covers it. "palm": the robot's default camera behind the arm, tracking the palm; from there the arm's base
    # marker and the hand hide the deck (docs/envs.md), the camera of the datasets recorded before session 5.
    head_camera: str = "across"
    head_camera_distance_m: float = 0.45
    head_camera_elevation_deg: float = 50.0
    head_camera_fovy_deg: float = 30.0

    def __post_init__(self) -> None:
        super().__post_init__()
        x, y = self.press_point_m
        if not (0 < x < 2 * CARD_HALF_M[0] and -2 * CARD_HALF_M[1] < y < 0):
            raise ValueError(f"CardSlideConfig.press_point_m = {self.press_point_m}: expected a point on the card "
                             f"(m, 0 < x < {2 * CARD_HALF_M[0]:g} along it, {-2 * CARD_HALF_M[1]:g} < y < 0 across)")
        if any(o < 0 for o in self.press_offset_m):
            raise ValueError(f"CardSlideConfig.press_offset_m = {self.press_offset_m}: expected half-widths >= 0 (m)")


class CardSlideEnv(SataEnv):
    name = "card_slide"
    task_description = "Slide the top card of the deck with the thumb to fan it to the target angle, pressing lightly."
    config_class = CardSlideConfig
    scene_revision = 2  # 2: the target marker drawn where it belongs (1: inside the deck, invisible)

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        c = self.config  # set before the robot's spec is built
        if c.head_camera == "across":
            target = np.array([*DECK_NOMINAL_XY_M, TABLE_TOP_M + c.deck_height_m])
            el = math.radians(c.head_camera_elevation_deg)
            pos = target + c.head_camera_distance_m * np.array([math.cos(el), 0.0, math.sin(el)])  # +x: across
            head = spec.camera("head")
            head.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
            head.pos = pos.tolist()
            head.quat = _look_quat(forward=target - pos, up=(0.0, 0.0, 1.0))
            head.fovy = c.head_camera_fovy_deg
        elif c.head_camera != "palm":
            raise ValueError(f"card_slide: unknown head_camera {c.head_camera!r}; known: 'across', 'palm'")
        table = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.3, 0, TABLE_TOP_M / 2],
                                        size=[0.25, 0.3, TABLE_TOP_M / 2], rgba=[0.55, 0.4, 0.3, 1])  # fmt: skip
        table.friction = [0.5, 0.005, 0.0001]
        deck = spec.worldbody.add_body(name="deck", pos=[0.2, 0, TABLE_TOP_M + c.deck_height_m], mocap=True)
        deck.add_geom(name="deck_geom", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, -DECK_PLATE_M],
                      size=[*DECK_HALF_M, DECK_PLATE_M], rgba=[0.9, 0.9, 0.85, 1])  # fmt: skip
        # The tilted support (and the rest of the pile) reaching down into the table: visual only.
        support_half = [DECK_HALF_M[0] - 0.005, DECK_HALF_M[1] - 0.005, 0.04]
        s = deck.add_geom(name="deck_support", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, -2 * DECK_PLATE_M - 0.04],
                          size=support_half, rgba=[0.3, 0.3, 0.35, 1])  # fmt: skip
        s.contype = s.conaffinity = 0
        # The target: a green disc where the card's far corner should come to rest, drawn beside the deck (visual
        # only; placed per episode in reset_task). Without it the target angle would be hidden from the policy.
        m = deck.add_geom(name="target_marker", type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[0, 0, 0],
                          size=[TARGET_MARKER_RADIUS_M, 0.0005, 0], rgba=[0.1, 0.8, 0.2, 1])  # fmt: skip
        m.contype = m.conaffinity = 0
        card = deck.add_body(name="card", pos=[*PIVOT_M, CARD_GAP_M + 2 * CARD_HALF_M[2]])
        card.add_joint(name="card_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, -1], range=[-0.3, 1.4],
                       frictionloss=c.card_friction_nm, damping=c.card_damping, armature=1e-5)  # fmt: skip
        g = card.add_geom(name="card_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                          pos=[CARD_HALF_M[0], -CARD_HALF_M[1], -CARD_HALF_M[2]], size=list(CARD_HALF_M),
                          mass=c.card_mass_kg, rgba=[0.85, 0.1, 0.1, 1])  # fmt: skip
        # The card's contact parameters win over the pad's (priority): sliding friction only (condim 3), since
        # with condim 6 the pad's tiny rolling friction shares the elliptic cone and the pad creeps at a
        # tangential force far below mu N; the pad's softness (solref, solimp) is kept.
        g.priority, g.condim, g.friction = 1, 3, [c.card_mu, 0.005, 0.0001]
        g.solref, g.solimp = PAD_CONTACT["solref"], PAD_CONTACT["solimp"]

    def __init__(self, config: CardSlideConfig | None = None, **kw):
        super().__init__(config, **kw)
        m = self.model
        self._card_geoms = self.body_geoms("card")
        self._obstacles = self.body_geoms("deck") | {m.geom("table").id, m.geom("floor").id}
        robot = {g for g in range(m.ngeom) if m.geom_contype[g] and m.geom_bodyid[g] not in
                 (0, m.body("deck").id, m.body("card").id)}  # fmt: skip
        self._thumb_geoms = {g for g in robot if m.body(m.geom_bodyid[g]).name.startswith("thumb_")}
        self._robot_geoms = robot
        self._deck_mocap = m.body("deck").mocapid[0]
        self._hinge_q = m.jnt_qposadr[m.joint("card_hinge").id]
        self._hinge_v = m.jnt_dofadr[m.joint("card_hinge").id]
        self._marker = m.geom("target_marker").id
        # The marker is moved per episode (reset_task writes its geom_pos). MuJoCo's compiler flags a geom
        # created at its body's origin as "same frame" (geom_sameframe = mjSAMEFRAME_BODY) and its kinematics
        # then copies the body's pose, ignoring geom_pos: the marker stayed at the deck's centre, inside the
        # deck, invisible to every camera (every dataset recorded before session 11). Clear the flag.
        m.geom_sameframe[self._marker] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
        self.q_hand_closed = hand_q(CARD_POSE)
        # The pad in the palm with the thumb's servos at their targets (undeflected): the tool frame's belief.
        self.robot.reset(self.q_hand_closed)
        self.T_palm_pad_nominal = self.object_in_palm("thumb_tactile")
        self.normal_force_n = 0.0

    # ---- the deck ------------------------------------------------------------------------------------
    def nominal_deck(self, xy: np.ndarray | None = None, yaw: float = 0.0) -> np.ndarray:
        """(4, 4) deck pose with no tilt at the nominal height (at ``xy``, ``yaw``; default the nominal)."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
        T[:2, 3] = DECK_NOMINAL_XY_M if xy is None else xy
        T[2, 3] = TABLE_TOP_M + self.config.deck_height_m
        return T

    def card_frame(self, T_world_deck: np.ndarray, angle: float) -> np.ndarray:
        """(4, 4) pose of the card body (the pivot, on the card's top surface) fanned by ``angle`` rad."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", -angle).as_matrix()  # the fan turns clockwise seen from above
        T[:3, 3] = [*PIVOT_M, CARD_GAP_M + 2 * CARD_HALF_M[2]]
        return T_world_deck @ T

    def fan_angle(self) -> float:
        return float(self.data.qpos[self._hinge_q])

    def reset_task(self, rng: np.random.Generator) -> None:
        c = self.config
        xy = np.asarray(DECK_NOMINAL_XY_M) + rng.uniform(-1, 1, 2) * c.deck_offset_m
        yaw = rng.uniform(-1, 1) * c.deck_yaw_rad
        height = rng.uniform(-1, 1) * c.deck_height_offset_m
        axis_angle = rng.uniform(0, 2 * np.pi)
        tilt = rng.uniform(0, 1) * c.deck_tilt_rad
        self.fan_target_rad = math.radians(c.fan_deg + rng.uniform(-1, 1) * c.fan_offset_deg)
        self.press_in_card_m = np.asarray(c.press_point_m, dtype=float)
        if any(c.press_offset_m):  # drawn only when asked: the episodes of the default config stay as they were
            self.press_in_card_m = self.press_in_card_m + rng.uniform(-1, 1, 2) * np.asarray(c.press_offset_m)
        self.deck_params = {"xy": xy.tolist(), "yaw": yaw, "height_offset": height, "tilt_axis": axis_angle,
                            "tilt": tilt, "fan_target_rad": self.fan_target_rad,
                            "press_in_card_m": self.press_in_card_m.tolist()}  # fmt: skip
        T = self.nominal_deck(xy, yaw)
        T[2, 3] += height
        axis = np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
        T[:3, :3] = Rotation.from_rotvec(axis * tilt).as_matrix() @ T[:3, :3]
        self.T_world_deck = T
        self.T_world_deck_belief_blind = self.nominal_deck(xy, yaw)  # what vision gives: no tilt, no height
        self.data.mocap_pos[self._deck_mocap] = T[:3, 3]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, T[:3, :3].reshape(-1))
        self.data.mocap_quat[self._deck_mocap] = q
        self.data.qpos[self._hinge_q] = 0.0
        self.data.qvel[self._hinge_v] = 0.0
        # The target marker at the far corner of the card fanned to the target, just under the card's bottom.
        corner = self.card_frame(np.eye(4), self.fan_target_rad) @ np.array([2 * CARD_HALF_M[0], -2 * CARD_HALF_M[1],
                                                                          -2 * CARD_HALF_M[2], 1.0])  # fmt: skip
        self.model.geom_pos[self._marker] = corner[:3] - np.array([0, 0, 0.001])
        # The robot starts with the pad 60 mm above the nominal deck's nominal press point, the hand in CARD_POSE.
        T_pad = self.pad_on_card(self.nominal_deck(), 0.0, 0.06, c.press_point_m)
        q_arm = self.arm_q_for_palm(T_pad @ np.linalg.inv(self.T_palm_pad_nominal))
        q = self.q_hand_closed.copy()
        q[: len(ARM_JOINTS)] = q_arm
        self.set_robot_q(q)
        self.normal_force_n = 0.0
        self._touched = False
        self._first_touch_in_card_m: np.ndarray | None = None  # the pad centre in the card frame at first touch

    def pad_on_card(self, T_world_deck: np.ndarray, angle: float, height_m: float,
                    press_in_card_m: tuple[float, float] | np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """(4, 4) pad pose at the press point (default: this episode's, ``press_in_card_m``) of the card fanned by
        ``angle``, ``height_m`` above its surface."""
        press = self.press_in_card_m if press_in_card_m is None else press_in_card_m
        T = np.eye(4)
        T[:3, :3] = R_CARD_PAD
        T[:3, 3] = [press[0], press[1], height_m]
        return self.card_frame(T_world_deck, angle) @ T

    # ---- events --------------------------------------------------------------------------------------
    def _contacts(self) -> tuple[float, bool, bool, bool]:
        """(thumb-card normal force N, thumb touches card, other hand geom touches card, hand touches obstacle)."""
        m, d = self.model, self.data
        force, thumb, other, obstacle = 0.0, False, False, False
        f6 = np.zeros(6)
        for k in range(d.ncon):
            con = d.contact[k]
            g1, g2 = con.geom1, con.geom2
            for a, b in ((g1, g2), (g2, g1)):
                if a in self._robot_geoms and b in self._card_geoms:
                    if a in self._thumb_geoms:
                        thumb = True
                        mujoco.mj_contactForce(m, d, k, f6)
                        force += f6[0]
                    else:
                        other = True
                elif a in self._robot_geoms and b in self._obstacles:
                    obstacle = True
        return force, thumb, other, obstacle

    def pad_in_card(self) -> np.ndarray:
        """The pad centre in the card frame (m): inside the card for x in [0, 88 mm], y in [-63, 0] mm."""
        return np.linalg.solve(self.body_pose("card"), np.r_[self.body_pose("thumb_tactile")[:3, 3], 1.0])[:3]

    def evaluate(self) -> TaskEvents:
        c = self.config
        force, thumb, other, obstacle = self._contacts()
        self.normal_force_n = force
        self._touched |= thumb
        angle = self.fan_angle()
        p = self.pad_in_card()
        if thumb and self._first_touch_in_card_m is None:
            self._first_touch_in_card_m = p
        off_card = not (0 <= p[0] <= 2 * CARD_HALF_M[0] and -2 * CARD_HALF_M[1] <= p[1] <= 0)
        failure = None
        if force > c.bend_force_n:
            failure = "bent"
        elif (thumb and off_card) or other or obstacle or angle > self.fan_target_rad + math.radians(c.overshoot_deg):
            failure = "scattered"
        success = self._touched and not thumb and abs(angle - self.fan_target_rad) <= math.radians(c.fan_tol_deg)
        # Progress: how far the card has been fanned, as a fraction of the target angle (capped at 1 by the base).
        progress = max(angle, 0.0) / self.fan_target_rad
        return TaskEvents(success=bool(success and failure is None), failure=failure, contact=thumb,
                          progress_m=float(angle * CARD_RADIUS_M), progress=float(progress))  # fmt: skip

    def end_state(self) -> dict:
        """The card's fan angle against the target (deg; positive: past it), and whether the thumb still touches
        the card: a timeout at full progress is either held at the target (touching) or left out of tolerance;
        and where the pad is on the card and what else touches (what a ``scattered`` end was)."""
        _, thumb, other, obstacle = self._contacts()

        def mm(p: np.ndarray | None) -> list[float] | None:  # a pad position in the card frame, (x, y) in mm
            return None if p is None else [round(1000 * float(p[0]), 2), round(1000 * float(p[1]), 2)]

        return {"fan_error_deg": math.degrees(self.fan_angle() - self.fan_target_rad),
                "fan_tol_deg": self.config.fan_tol_deg, "thumb_on_card": bool(thumb),
                # What a `scattered` end was: the pad centre in the card frame (mm; on the card for x in [0, 88],
                # y in [-63, 0]), another finger on the card, a hand geom on the deck, table or floor.
                "pad_in_card_mm": mm(self.pad_in_card()),
                # Where the pad first touched the card (the approach's landing; the press point is (74, -31.5)).
                "first_touch_in_card_mm": mm(self._first_touch_in_card_m),
                "other_finger_on_card": bool(other), "hand_on_obstacle": bool(obstacle)}  # fmt: skip

    def task_state(self) -> dict:
        return {**self.deck_params, "T_world_deck": self.T_world_deck.tolist(),
                "T_world_base": self.T_world_base.tolist()}  # fmt: skip

    privileged_dim = 11

    def privileged_state(self) -> np.ndarray:
        """The deck's pose in the arm's base frame (``pose9``: its true height and tilt included), the target
        fan angle (rad) and the card's fan angle now (rad)."""
        return np.r_[self.in_base(self.T_world_deck), self.fan_target_rad, self.fan_angle()].astype(np.float32)

    expert_kinds = ("privileged", "blind", "observed")

    def make_expert(self, blind: bool = False, kind: str | None = None) -> PoseServoExpert:
        kind = self.expert_kind(blind, kind)
        if kind == "observed":
            return ObservedCardExpert(self)
        return CardExpert(self, blind=kind == "blind")


class CardExpert(PoseServoExpert):
    """Hovers the pad over the press point, descends along the card's normal to ``press_m`` beyond its surface
    (the thumb's compliance sets the force), drags the card around its pivot to the target angle (the command
    leads the card's angle by at most ``lead_rad``, so a slipping card is not left behind), and lifts off.

    Privileged: the true deck pose (tilt and height), re-read every step, and the card's fan angle. Blind: the
    deck at its nominal height with no tilt (its position and yaw true, as vision would give them): touch is
    what would tell the rest. Both use the undeflected pad-in-palm pose as the tool frame, so that the press
    depth, not the thumb's deflection, is servoed. Seeds 0-99: 100% success (first contact 100%, 4.2 s); blind
    26% (38 bent, 36 timeouts where the tilted card fell away from the pad)."""

    hover_m = 0.01
    press_m = 0.003
    descend_m_s = 0.015
    fan_rad_s = 0.25
    # The last few degrees are dragged slowly (as a person does near a mark), so the lift-off decision is taken
    # over several control steps rather than within one chunk of actions (at 0.25 rad/s one 10-step chunk
    # covers 4.8 deg against a +-2.5 deg tolerance).
    slow_within_rad = math.radians(6.0)
    slow_fan_rad_s = 0.08
    lead_rad = 0.05
    release_rad = math.radians(0.5)  # lifts this short of the target: the card creeps on as the thumb unloads
    settle_steps = 6

    def reset(self) -> None:
        super().reset()
        self.phase = "approach"
        self.height_m = self.hover_m
        self.angle_cmd = 0.0
        self.count = 0

    def tool_in_palm(self) -> np.ndarray:
        return self.env.T_palm_pad_nominal

    def hand_target(self) -> np.ndarray:
        return self.env.q_hand_closed[len(ARM_JOINTS) :]

    def deck_belief(self) -> np.ndarray:
        env = self.env
        return env.T_world_deck_belief_blind if self.blind else env.T_world_deck

    def target_tool(self) -> np.ndarray:
        env = self.env
        dt = env.dt_s
        target = env.fan_target_rad
        if self.phase == "approach":
            T = env.pad_on_card(self.deck_belief(), self.angle_cmd, self.height_m)
            if not self.reached(T, tol_m=0.001, tol_rad=0.03):
                return T
            self.phase = "descend"
        if self.phase in ("descend", "press"):
            self.find_surface(dt)  # ends in "drag"
        elif self.phase == "drag":
            self.hold_press(dt)
            angle = env.fan_angle()
            # The command leads the card (the pad's tangential compliance lags it), never by more than lead_rad.
            rate = self.slow_fan_rad_s if angle >= target - self.slow_within_rad else self.fan_rad_s
            self.angle_cmd = min(self.angle_cmd + rate * dt, angle + self.lead_rad, target + self.lead_rad)
            if angle >= target - self.release_rad:
                self.phase = "lift"
        elif self.phase == "lift":
            self.height_m = min(self.hover_m, self.height_m + self.descend_m_s * dt)
        return env.pad_on_card(self.deck_belief(), self.angle_cmd, self.height_m)

    def find_surface(self, dt: float) -> None:
        """Descend to ``press_m`` below the believed surface, settle, then drag."""
        self.height_m = max(-self.press_m, self.height_m - self.descend_m_s * dt)
        if self.height_m <= -self.press_m:
            self.count += 1
            if self.count >= self.settle_steps:
                self.phase, self.count = "drag", 0

    def hold_press(self, dt: float) -> None:
        """The press height while dragging: held where the descent left it."""


def pad_depth_mm(obs: dict, finger: str = "thumb") -> np.ndarray:
    """(rows, cols) depth (mm) of a tactile image of the observation (channel 0: code / 255 x 1 mm)."""
    return obs[f"observation.images.tactile_{finger}"][..., 0].astype(np.float64) / 255.0


class ObservedCardExpert(CardExpert):
    """The card expert restricted to what the policy observes: its actions are a function of the observations
    (and of its own past commands), so a policy can imitate them.

    It believes the deck at its nominal height with no tilt (its position and yaw as the cameras give them, as
    the blind expert does), reads the fan angle and the target (the card and the green marker beside the deck are
    in the head camera's view; the wrist camera sees the card, not the marker), and finds the card's true
    surface by touch: it hovers ``hover_m`` above the believed surface (more than the largest height error),
    descends until the thumb's pad reports contact (the largest depth of its tactile image above
    ``contact_mm``), then servoes its press height so that the normal force it feels stays at
    ``force_target_n`` (about what the privileged expert's 3 mm press gives). The force is read
    from proprioception: the thumb's CMC flexion deflects from its servo target under load
    (``observation.state``), ``force_per_rad`` N per rad (fitted on privileged episodes: 1 N at 0.025 rad;
    the tactile depth saturates near 0.9 mm and cannot tell 1 N from 2 N). The tilt is never estimated; the
    force servo follows the tilted surface along the arc."""

    hover_m = 0.025
    contact_mm = 0.15
    force_target_n = 0.9
    force_per_rad = 40.0
    force_gain_m_s = 0.01  # press-height rate per newton of force error (m/s per N)
    max_rate_m_s = 0.01
    settle_tol_n = 0.25

    def __init__(self, env, seed: int | None = None):
        super().__init__(env, blind=True, seed=seed)
        self._flex = ROBOT_JOINTS.index("thumb_cmc_flex")

    def reset(self) -> None:
        super().reset()
        self.touching = False
        self.force_n = 0.0

    def act(self, obs=None) -> np.ndarray:
        if obs is not None:
            self.touching = float(pad_depth_mm(obs).max()) > self.contact_mm
            deflection = float(obs["observation.state"][self._flex]) - float(self.env.q_hand_closed[self._flex])
            self.force_n = max(0.0, -self.force_per_rad * deflection) if self.touching else 0.0
        return super().act(obs)

    def _servo_force(self, dt: float) -> None:
        err = self.force_target_n - self.force_n  # > 0: too light
        rate = self.force_gain_m_s * err if self.touching else self.max_rate_m_s
        self.height_m -= float(np.clip(rate, -self.max_rate_m_s, self.max_rate_m_s)) * dt

    def find_surface(self, dt: float) -> None:
        """Descend until the pad touches, then servo the force until it has held ``settle_steps`` steps."""
        if self.phase == "descend":
            if self.touching:
                self.phase, self.count = "press", 0
            else:
                self.height_m -= self.descend_m_s * dt
        if self.phase == "press":
            self._servo_force(dt)
            close = abs(self.force_n - self.force_target_n) < self.settle_tol_n
            self.count = self.count + 1 if close else 0
            if self.count >= self.settle_steps:
                self.phase = "drag"

    def hold_press(self, dt: float) -> None:
        self._servo_force(dt)
