"""Generator of the SaTA hand's URDF: one arm (a 6-DoF stand-in) carrying a five-finger tactile hand.

The URDF files in ``sata/robot/assets`` are the single source of truth for the simulator and for the
kinematics; this module is how they are written (``sata urdf write-assets`` regenerates them, and a
test checks that the committed files equal the generator's output). Paper: "Hardware Platform" (a
22-DoF Sharpa Wave hand with a tactile sensor in every fingertip on a 7-DoF arm).

Frames (all right-handed; see ``docs/hand.md`` for pictures in words):

* ``palm`` (the hand / wrist frame that SaTA anchors to): origin at the wrist centre, z from the
  wrist toward the fingers, x out of the palm (the palmar normal, the side the fingers curl toward),
  y = z cross x, which points toward the thumb on the right hand. The left hand is the mirror image of
  the right in the palm's x-z plane, so on the left hand y points toward the little finger.
* ``<finger>_tactile``: the sensor frame of the fingertip pad. Origin at the centre of the pad's
  sensing surface, z the outward normal of the pad, x along the finger toward the tip (the taxel
  rows), y = z cross x (the taxel columns).

All lengths are metres, all angles radians.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

# Mirror in the palm's x-z plane: the right hand maps to the left hand.
_MIRROR = np.diag([1.0, -1.0, 1.0])


@dataclass(frozen=True)
class FingerSpec:
    """One finger (or the thumb) of the hand, in the palm frame of the right hand."""

    name: str
    # Position of the first joint of the finger in the palm frame (m).
    base_pos_m: tuple[float, float, float]
    # Orientation of the finger's base frame relative to the palm, as URDF roll-pitch-yaw (rad).
    base_rpy: tuple[float, float, float]
    # Lengths of the phalanges from the base outward (m); the last one is the distal phalanx.
    phalanx_lengths_m: tuple[float, ...]
    # Capsule radius of the phalanges (m).
    radius_m: float
    # Joints from the base outward: (suffix, axis in the link frame, lower, upper). The first
    # ``len(joints) - len(phalanx_lengths_m)`` joints sit at the base with no link length between them.
    joints: tuple[tuple[str, tuple[float, float, float], float, float], ...]


@dataclass(frozen=True)
class PadSpec:
    """The tactile pad on the palmar side of each distal phalanx."""

    length_m: float = 0.016  # along the finger: sensor x, the taxel rows
    width_m: float = 0.014  # across the finger: sensor y, the taxel columns
    thickness_m: float = 0.003  # along the pad normal, below the sensing surface
    # How far the sensing surface stands proud of the phalanx capsule, so that the pad makes the contact.
    proud_m: float = 0.001
    # Where the pad centre sits along the distal phalanx, as a fraction of its length.
    along_fraction: float = 0.55


FLEX_AXIS = (0.0, 1.0, 0.0)  # positive flexes toward the palmar side (+x of the link)
ABD_AXIS = (1.0, 0.0, 0.0)  # positive tilts the finger toward -y (the little-finger side, right hand)
ROT_AXIS = (0.0, 0.0, 1.0)  # about the phalanx's own long axis


def _finger(name, y, z, lengths, radius=0.0085):
    return FingerSpec(
        name=name,
        base_pos_m=(0.0, y, z),
        base_rpy=(0.0, 0.0, 0.0),
        phalanx_lengths_m=lengths,
        radius_m=radius,
        joints=(
            ("mcp_abd", ABD_AXIS, -0.35, 0.35),
            ("mcp_flex", FLEX_AXIS, -0.26, 1.57),
            ("pip", FLEX_AXIS, 0.0, 1.75),
            ("dip", FLEX_AXIS, 0.0, 1.40),
        ),
    )


# Human-sized proportions (the Sharpa Wave is a 1:1 human-scale hand): a palm about 95 mm long and
# 85 mm wide, fingers 70 to 100 mm long. 22 DoF: thumb 5, index/middle/ring 4 each, little 5
# (an extra carpometacarpal joint that cups the palm).
THUMB = FingerSpec(
    name="thumb",
    base_pos_m=(0.020, 0.024, 0.025),
    # The thumb's base frame leans 0.5 rad from the palm's z toward +y (toward the thumb side).
    base_rpy=(-0.5, 0.0, 0.0),
    phalanx_lengths_m=(0.040, 0.032, 0.027),
    radius_m=0.0095,
    joints=(
        ("cmc_abd", ABD_AXIS, -0.5, 1.0),
        ("cmc_flex", FLEX_AXIS, -0.35, 1.4),
        ("cmc_rot", ROT_AXIS, -1.75, 0.35),
        ("mcp", FLEX_AXIS, -0.35, 1.1),
        ("ip", FLEX_AXIS, -0.35, 1.4),
    ),
)
INDEX = _finger("index", 0.0285, 0.094, (0.043, 0.025, 0.023))
MIDDLE = _finger("middle", 0.0095, 0.098, (0.047, 0.029, 0.024))
RING = _finger("ring", -0.0095, 0.094, (0.044, 0.027, 0.023))
# The little finger hangs from a metacarpal that rotates about the palm's z axis (cupping the palm).
LITTLE_CMC_POS_M = (0.0, -0.021, 0.030)
LITTLE_CMC_RANGE = (0.0, 0.35)
LITTLE = _finger("little", -0.0285, 0.086, (0.034, 0.020, 0.021), radius=0.0075)


@dataclass(frozen=True)
class HandSpec:
    """The whole hand; the defaults are the SaTA hand."""

    fingers: tuple[FingerSpec, ...] = (THUMB, INDEX, MIDDLE, RING, LITTLE)
    pad: PadSpec = field(default_factory=PadSpec)
    # Palm box: thickness (x), width (y), length (z) in metres; it spans z in [0, length].
    palm_size_m: tuple[float, float, float] = (0.028, 0.084, 0.090)
    palm_mass_kg: float = 0.35


@dataclass(frozen=True)
class ArmSpec:
    """A 6-DoF chain of prismatic and revolute joints standing in for an arm.

    base -> x, y, z translations -> yaw (z), pitch (y), roll (x) about the wrist centre -> palm.
    At zero the palm faces down (palmar normal -z of the base) and the fingers point along +x.
    """

    xyz_range_m: tuple[tuple[float, float], ...] = ((-0.5, 0.5), (-0.5, 0.5), (-0.3, 0.5))
    yaw_range: tuple[float, float] = (-math.pi, math.pi)
    pitch_range: tuple[float, float] = (-math.pi / 2, math.pi / 2)
    roll_range: tuple[float, float] = (-math.pi, math.pi)
    link_mass_kg: float = 1.0


# --------------------------------------------------------------------------------------------------
# Small helpers (numpy, float64)


def _fmt(v: float) -> str:
    """Text that reads back as the same float64 (so pi/2 stays pi/2), tidied where that costs under
    1e-15 (0.010499999999999999 is written 0.0105)."""
    v = float(v)
    r = round(v, 12)
    s = repr(r if abs(r - v) < 1e-15 else v)
    s = s[:-2] if s.endswith(".0") else s
    return "0" if s == "-0" else s


def _vec(v) -> str:
    return " ".join(_fmt(float(x)) for x in v)


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> 3x3 rotation: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_euler("xyz", rpy).as_matrix()


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of ``rpy_to_matrix``; at pitch = +-pi/2 (gimbal lock) yaw is set to 0 and roll absorbs it."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy warns at gimbal lock; the result is still exact
        rpy = Rotation.from_matrix(R).as_euler("xyz")
    if not np.allclose(rpy_to_matrix(rpy), R, atol=1e-12):
        raise AssertionError(f"roll-pitch-yaw round trip failed for {R}")
    return rpy


@dataclass
class _Origin:
    """A rigid transform as position + rotation matrix, mirrored on demand."""

    pos: np.ndarray
    rot: np.ndarray

    @classmethod
    def make(cls, pos=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> _Origin:
        return cls(np.asarray(pos, dtype=float), rpy_to_matrix(rpy))

    def mirrored(self, mirror: bool) -> _Origin:
        if not mirror:
            return self
        # Conjugation by the reflection keeps the frame right-handed.
        return _Origin(_MIRROR @ self.pos, _MIRROR @ self.rot @ _MIRROR)

    def element(self, parent: ET.Element) -> ET.Element:
        return ET.SubElement(parent, "origin", xyz=_vec(self.pos), rpy=_vec(matrix_to_rpy(self.rot)))


def _mirror_axis(axis, mirror: bool, revolute: bool = True) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    if not mirror:
        return a
    # A rotation axis is a pseudovector: under a reflection it maps to -M a; a translation axis to M a.
    return -(_MIRROR @ a) if revolute else _MIRROR @ a


class _UrdfWriter:
    """Accumulates links and joints of one robot element, with a name prefix and optional mirroring."""

    def __init__(self, robot: ET.Element, prefix: str = "", mirror: bool = False):
        self.robot = robot
        self.prefix = prefix
        self.mirror = mirror

    def name(self, n: str) -> str:
        return self.prefix + n

    def link(
        self,
        name: str,
        mass_kg: float,
        inertia_diag: tuple[float, float, float],
        geoms: list[tuple[str, dict, _Origin, str]] = (),
        com: _Origin | None = None,
    ) -> None:
        """geoms: (kind in box|cylinder|capsule, size attributes, origin, material name)."""
        link = ET.SubElement(self.robot, "link", name=self.name(name))
        inertial = ET.SubElement(link, "inertial")
        (com or _Origin.make()).mirrored(self.mirror).element(inertial)
        ET.SubElement(inertial, "mass", value=_fmt(mass_kg))
        ixx, iyy, izz = inertia_diag
        ET.SubElement(inertial, "inertia", ixx=_fmt(ixx), iyy=_fmt(iyy), izz=_fmt(izz), ixy="0", ixz="0", iyz="0")
        for tag in ("visual", "collision"):
            for kind, size, origin, material in geoms:
                g = ET.SubElement(link, tag)
                origin.mirrored(self.mirror).element(g)
                geometry = ET.SubElement(g, "geometry")
                ET.SubElement(geometry, kind, **{k: _fmt(v) if not isinstance(v, str) else v for k, v in size.items()})
                if tag == "visual":
                    ET.SubElement(g, "material", name=material)

    def joint(
        self,
        name: str,
        kind: str,
        parent: str,
        child: str,
        origin: _Origin,
        axis=None,
        limits: tuple[float, float] | None = None,
        effort: float = 10.0,
        velocity: float = 3.0,
    ) -> None:
        j = ET.SubElement(self.robot, "joint", name=self.name(name), type=kind)
        ET.SubElement(j, "parent", link=self.name(parent))
        ET.SubElement(j, "child", link=self.name(child))
        origin.mirrored(self.mirror).element(j)
        if axis is not None:
            a = _mirror_axis(axis, self.mirror, revolute=(kind != "prismatic"))
            ET.SubElement(j, "axis", xyz=_vec(a))
        if limits is not None:
            ET.SubElement(
                j, "limit", lower=_fmt(limits[0]), upper=_fmt(limits[1]), effort=_fmt(effort), velocity=_fmt(velocity)
            )


def _cylinder_inertia(mass, radius, length):
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    return (ixx, ixx, 0.5 * mass * radius**2)


def _box_inertia(mass, sx, sy, sz):
    return (mass * (sy**2 + sz**2) / 12.0, mass * (sx**2 + sz**2) / 12.0, mass * (sx**2 + sy**2) / 12.0)


# --------------------------------------------------------------------------------------------------
# The hand


SENSOR_FRAME_IN_DISTAL = np.array(
    # Columns are the sensor axes in the distal link frame: x_s = z_l (toward the tip),
    # y_s = -y_l, z_s = x_l (the palmar normal, outward from the pad).
    [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]
)


def _write_finger(w: _UrdfWriter, f: FingerSpec, pad: PadSpec, parent: str, base: _Origin) -> None:
    n_base_joints = len(f.joints) - len(f.phalanx_lengths_m)
    r = f.radius_m
    prev = parent
    origin = base
    segment_names = (
        ["proximal", "middle", "distal"]
        if len(f.phalanx_lengths_m) == 3
        else [f"phalanx{i}" for i in range(len(f.phalanx_lengths_m))]
    )
    if f.name == "thumb":
        segment_names = ["metacarpal", "proximal", "distal"]
    for i, (suffix, axis, lo, hi) in enumerate(f.joints):
        k = i - n_base_joints  # index of the phalanx this joint drives (< 0: a base joint)
        if k < 0:
            child = f"{f.name}_{suffix}_link"
            w.link(child, 0.005, (2e-7, 2e-7, 2e-7))
        else:
            child = f"{f.name}_{segment_names[k]}"
            length = f.phalanx_lengths_m[k]
            is_distal = k == len(f.phalanx_lengths_m) - 1
            cyl = length - r if is_distal else length  # the distal cap ends at the fingertip
            mass = 0.012 * length / 0.03
            w.link(
                child,
                mass,
                _cylinder_inertia(mass, r, length),
                geoms=[("capsule", {"radius": r, "length": cyl}, _Origin.make((0, 0, cyl / 2)), "sata_finger")],
                com=_Origin.make((0, 0, length / 2)),
            )
        w.joint(f"{f.name}_{suffix}", "revolute", prev, child, origin, axis=axis, limits=(lo, hi))
        prev = child
        # The next joint sits at the end of this phalanx (base joints share one point).
        origin = _Origin.make((0.0, 0.0, f.phalanx_lengths_m[k])) if k >= 0 else _Origin.make()
    # The tactile pad: a fixed link whose frame is the sensor frame.
    length = f.phalanx_lengths_m[-1]
    surface = np.array([r + pad.proud_m, 0.0, pad.along_fraction * length])
    w.link(
        f"{f.name}_tactile",
        0.002,
        _box_inertia(0.002, pad.length_m, pad.width_m, pad.thickness_m),
        # The pad box lies just below the sensing surface (z <= 0 in the sensor frame).
        geoms=[
            (
                "box",
                {"size": _vec((pad.length_m, pad.width_m, pad.thickness_m))},
                _Origin.make((0.0, 0.0, -pad.thickness_m / 2)),
                "sata_pad",
            )
        ],
        com=_Origin.make((0.0, 0.0, -pad.thickness_m / 2)),
    )
    w.joint(f"{f.name}_tactile_mount", "fixed", prev, f"{f.name}_tactile", _Origin(surface, SENSOR_FRAME_IN_DISTAL))


def _write_hand(w: _UrdfWriter, spec: HandSpec, parent: str) -> None:
    """Writes ``palm`` and the fingers below ``parent`` (the palm link itself is written here)."""
    sx, sy, sz = spec.palm_size_m
    w.link(
        "palm",
        spec.palm_mass_kg,
        _box_inertia(spec.palm_mass_kg, sx, sy, sz),
        geoms=[("box", {"size": _vec((sx, sy, sz))}, _Origin.make((0, 0, sz / 2)), "sata_palm")],
        com=_Origin.make((0, 0, sz / 2)),
    )
    for f in spec.fingers:
        if f.name == "little":
            w.link("little_metacarpal", 0.02, (4e-6, 4e-6, 1e-6))
            w.joint(
                "little_cmc",
                "revolute",
                "palm",
                "little_metacarpal",
                _Origin.make(LITTLE_CMC_POS_M),
                axis=(0.0, 0.0, 1.0),
                limits=LITTLE_CMC_RANGE,
            )
            rel = np.asarray(f.base_pos_m) - np.asarray(LITTLE_CMC_POS_M)
            _write_finger(w, f, spec.pad, "little_metacarpal", _Origin.make(rel, f.base_rpy))
        else:
            _write_finger(w, f, spec.pad, "palm", _Origin.make(f.base_pos_m, f.base_rpy))


def _write_arm(w: _UrdfWriter, arm: ArmSpec) -> None:
    """base -> arm joints -> wrist; then the fixed wrist -> palm mount."""
    m = arm.link_mass_kg
    w.link(
        "base",
        5.0,
        (0.05, 0.05, 0.05),
        geoms=[("cylinder", {"radius": 0.06, "length": 0.04}, _Origin.make(), "sata_arm")],
    )
    names = ["arm_x", "arm_y", "arm_z"]
    prev = "base"
    for i, (n, rng) in enumerate(zip(names, arm.xyz_range_m, strict=True)):
        axis = [0.0, 0.0, 0.0]
        axis[i] = 1.0
        w.link(f"{n}_link", m, (0.01, 0.01, 0.01))
        w.joint(n, "prismatic", prev, f"{n}_link", _Origin.make(), axis=axis, limits=rng, effort=200.0, velocity=1.0)
        prev = f"{n}_link"
    for n, axis, rng in (
        ("arm_yaw", (0, 0, 1), arm.yaw_range),
        ("arm_pitch", (0, 1, 0), arm.pitch_range),
        ("arm_roll", (1, 0, 0), arm.roll_range),
    ):
        child = "wrist" if n == "arm_roll" else f"{n}_link"
        geoms = (
            [
                (
                    "cylinder",
                    {"radius": 0.03, "length": 0.05},
                    _Origin.make((-0.03, 0, 0), (0, math.pi / 2, 0)),
                    "sata_arm",
                )
            ]
            if child == "wrist"
            else []
        )
        w.link(child, m * 0.3, (0.002, 0.002, 0.002), geoms=geoms)
        w.joint(n, "revolute", prev, child, _Origin.make(), axis=axis, limits=rng, effort=50.0, velocity=2.0)
        prev = child
    # Palm down, fingers along +x of the base at zero: the palm frame is the wrist frame pitched by +90 deg.
    w.joint("wrist_to_palm", "fixed", "wrist", "palm", _Origin.make(rpy=(0.0, math.pi / 2, 0.0)))


_MATERIALS = {
    "sata_arm": "0.55 0.57 0.6 1",
    "sata_palm": "0.2 0.22 0.25 1",
    "sata_finger": "0.3 0.32 0.36 1",
    "sata_pad": "0.9 0.55 0.1 1",
}

MUJOCO_COMPILER = {"discardvisual": "false", "fusestatic": "false", "balanceinertia": "true"}


def _robot_element(name: str) -> ET.Element:
    robot = ET.Element("robot", name=name)
    # MuJoCo reads this tag when it loads the URDF directly; without it fixed links (the sensor frames)
    # are fused away. pytorch-kinematics ignores it.
    mj = ET.SubElement(robot, "mujoco")
    ET.SubElement(mj, "compiler", **MUJOCO_COMPILER)
    for mat, rgba in _MATERIALS.items():
        ET.SubElement(ET.SubElement(robot, "material", name=mat), "color", rgba=rgba)
    return robot


def _write_arm_and_hand(robot: ET.Element, side: str, prefix: str, hand: HandSpec, arm: ArmSpec) -> None:
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    # The arm is not mirrored (it is symmetric); the hand below the palm is.
    _write_arm(_UrdfWriter(robot, prefix, mirror=False), arm)
    _write_hand(_UrdfWriter(robot, prefix, mirror=(side == "left")), hand, "wrist")


def _to_text(robot: ET.Element, header: str) -> str:
    ET.indent(robot, space="  ")
    body = ET.tostring(robot, encoding="unicode")
    return f'<?xml version="1.0"?>\n<!-- {header} -->\n{body}\n'


_HEADER = "Generated by sata.robot.description; do not edit. Regenerate with: sata urdf write-assets"


def build_hand_urdf(
    side: str = "right", prefix: str = "", hand: HandSpec | None = None, arm: ArmSpec | None = None
) -> str:
    """URDF text of one arm + hand. Root link ``<prefix>base``; hand frame ``<prefix>palm``."""
    robot = _robot_element(f"sata_hand_{side}")
    _write_arm_and_hand(robot, side, prefix, hand or HandSpec(), arm or ArmSpec())
    return _to_text(robot, _HEADER)


# Default placement of the two arm bases in the bimanual world: facing each other across a table,
# 0.6 m apart. (position in m, roll-pitch-yaw in rad)
DEFAULT_BIMANUAL_BASES = {
    "left": ((0.0, 0.3, 0.0), (0.0, 0.0, -math.pi / 2)),
    "right": ((0.0, -0.3, 0.0), (0.0, 0.0, math.pi / 2)),
}


def build_bimanual_urdf(
    bases: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] | None = None,
    hand: HandSpec | None = None,
    arm: ArmSpec | None = None,
) -> str:
    """URDF text of two arms + hands (ten tactile sensors) under one ``world`` link.

    Every link and joint of a side carries the prefix ``left_`` or ``right_``; ``bases`` maps each side
    to its base placement (xyz in m, rpy in rad) in ``world``.
    """
    bases = bases or DEFAULT_BIMANUAL_BASES
    robot = _robot_element("sata_bimanual")
    ET.SubElement(robot, "link", name="world")
    for side in ("left", "right"):
        prefix = f"{side}_"
        _write_arm_and_hand(robot, side, prefix, hand or HandSpec(), arm or ArmSpec())
        pos, rpy = bases[side]
        _UrdfWriter(robot).joint(f"{prefix}base_mount", "fixed", "world", f"{prefix}base", _Origin.make(pos, rpy))
    return _to_text(robot, _HEADER)
