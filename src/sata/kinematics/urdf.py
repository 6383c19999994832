"""Reading a URDF's tree of links and joints, with errors that name the file and the broken element.

pytorch-kinematics does the kinematics; this module only checks the structure first, so that a bad
file fails with a message a user can act on instead of a KeyError deep inside a parser.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path


class URDFError(ValueError):
    """A URDF that cannot be used: it does not parse, or its tree is broken."""


@dataclass(frozen=True)
class JointInfo:
    name: str
    kind: str  # revolute | continuous | prismatic | fixed
    parent: str
    child: str
    origin_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)  # child frame origin in the parent frame (m)
    origin_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # URDF roll-pitch-yaw: R = Rz Ry Rx (rad)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)  # in the child frame; URDF's default is x
    lower: float = -math.inf  # joint limits (rad or m); infinite for continuous joints
    upper: float = math.inf


@dataclass(frozen=True)
class URDFTree:
    """The link/joint tree of a URDF file."""

    path: str
    text: str
    links: tuple[str, ...]
    joints: tuple[JointInfo, ...]
    root: str

    @property
    def movable_joints(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints if j.kind != "fixed")

    def parent_joint(self, link: str) -> JointInfo | None:
        for j in self.joints:
            if j.child == link:
                return j
        return None

    def reaches_root(self, link: str) -> bool:
        """False when walking up from ``link`` loops (a cycle) instead of reaching the root."""
        seen = set()
        while link != self.root:
            j = self.parent_joint(link)
            if link in seen or j is None:
                return False
            seen.add(link)
            link = j.parent
        return True

    def ancestors(self, link: str) -> list[str]:
        """Links from ``link`` up to the root, ``link`` first."""
        chain = [link]
        while (j := self.parent_joint(chain[-1])) is not None:
            chain.append(j.parent)
        return chain

    def joints_between(self, base: str, link: str) -> list[JointInfo]:
        """Joints on the path from ``base`` down to ``link``; raises if ``link`` is not below ``base``."""
        chain = self.ancestors(link)
        if base not in chain:
            raise URDFError(
                f"{self.path}: no kinematic path from base link {base!r} down to {link!r}; "
                f"{link!r} hangs from {' <- '.join(chain[1:]) or 'nothing (it is the root)'}"
            )
        joints = []
        for child in chain[: chain.index(base)]:
            joints.append(self.parent_joint(child))
        return joints[::-1]


SUPPORTED_JOINTS = ("revolute", "continuous", "prismatic", "fixed")


def _floats(path: Path, joint: str, el: ET.Element | None, attr: str, default: str, n: int) -> tuple[float, ...]:
    text = default if el is None else el.get(attr, default)
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise URDFError(f"{path}: joint {joint!r} has {attr}={text!r}; expected {n} finite numbers")
    return values


def _joint_numbers(path: Path, name: str, kind: str, el: ET.Element) -> dict:
    origin = el.find("origin")
    out = {
        "origin_xyz": _floats(path, name, origin, "xyz", "0 0 0", 3),
        "origin_rpy": _floats(path, name, origin, "rpy", "0 0 0", 3),
    }
    if kind == "fixed":
        return out
    axis = _floats(path, name, el.find("axis"), "xyz", "1 0 0", 3)
    if math.hypot(*axis) < 1e-12:
        raise URDFError(f"{path}: joint {name!r} has a zero axis")
    out["axis"] = axis
    limit = el.find("limit")
    if kind != "continuous":
        if limit is None:
            raise URDFError(f"{path}: {kind} joint {name!r} has no <limit>; URDF requires one")
        out["lower"] = _floats(path, name, limit, "lower", "0", 1)[0]
        out["upper"] = _floats(path, name, limit, "upper", "0", 1)[0]
    return out


def read_urdf_tree(path: str | Path) -> URDFTree:
    """Parses ``path`` and checks that its links and joints form one tree."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"URDF file not found: {path}")
    text = path.read_text()
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as e:
        raise URDFError(f"{path}: not valid XML ({e})") from e
    if robot.tag != "robot":
        raise URDFError(f"{path}: the top element is <{robot.tag}>, expected <robot>")
    links = []
    for el in robot.findall("link"):
        name = el.get("name")
        if not name:
            raise URDFError(f"{path}: a <link> has no name attribute")
        if name in links:
            raise URDFError(f"{path}: link {name!r} is defined twice")
        links.append(name)
    joints = []
    children: dict[str, str] = {}
    for el in robot.findall("joint"):
        name, kind = el.get("name"), el.get("type")
        parent_el, child_el = el.find("parent"), el.find("child")
        if not name or parent_el is None or child_el is None:
            raise URDFError(f"{path}: joint {name!r} lacks a name, <parent> or <child>")
        if kind not in SUPPORTED_JOINTS:
            raise URDFError(f"{path}: joint {name!r} has type {kind!r}; supported: {', '.join(SUPPORTED_JOINTS)}")
        parent, child = parent_el.get("link"), child_el.get("link")
        for role, link in (("parent", parent), ("child", child)):
            if link not in links:
                raise URDFError(
                    f"{path}: joint {name!r} names {role} link {link!r}, which is not defined; "
                    f"links: {', '.join(links)}"
                )
        if child in children:
            raise URDFError(f"{path}: link {child!r} is the child of two joints: {children[child]!r} and {name!r}")
        children[child] = name
        joints.append(JointInfo(name, kind, parent, child, **_joint_numbers(path, name, kind, el)))
    if len({j.name for j in joints}) != len(joints):
        raise URDFError(f"{path}: two joints share a name")
    roots = [link for link in links if link not in children]
    if len(roots) != 1:
        raise URDFError(
            f"{path}: expected one root link, found {len(roots)}: {', '.join(roots) or 'none (a cycle)'}; "
            "every other link must be the child of a joint"
        )
    tree = URDFTree(str(path), text, tuple(links), tuple(joints), roots[0])
    for link in links:  # a cycle would make some link unreachable from the root
        if not tree.reaches_root(link):
            raise URDFError(f"{path}: link {link!r} is part of a cycle")
    return tree
