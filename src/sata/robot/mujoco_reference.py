"""Sensor poses as MuJoCo computes them: the independent reference for our kinematics.

MuJoCo loads the same URDF; ``mj_kinematics`` then gives every body's world pose (``xpos``, ``xmat``),
which we express relative to a base body. Used by the tests and by ``sata hand``.

A user's URDF is rarely written for MuJoCo, so ``load_mujoco_model`` adapts a copy of it (the file stays
as it is): it sets the compiler options the comparison needs (``fusestatic="false"``: without it MuJoCo
merges fixed links, typically the sensor frames, into their parents; small mass and inertia bounds for links
without an ``<inertial>``), resolves mesh files itself, and puts a 1 mm sphere in place of a mesh it cannot
find or MuJoCo cannot read. Body frames depend only on the joints' origins and axes, never on geometry, so the
comparison is unchanged by that; ``MujocoReference.substituted_meshes`` lists what was replaced.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

_COMPILER = {
    "fusestatic": "false",  # keep fixed links (sensor frames) as bodies of their own
    "discardvisual": "false",
    "balanceinertia": "true",
    "boundmass": "1e-6",  # links without <inertial> (sensor frames) would be massless moving bodies
    "boundinertia": "1e-12",
    "strippath": "false",  # mesh file names are made absolute here
}
_MESH_FORMATS = (".stl", ".obj", ".msh")  # what MuJoCo reads


@dataclass(frozen=True)
class MujocoReference:
    model: mujoco.MjModel
    substituted_meshes: tuple[str, ...]  # mesh file names replaced by a small sphere (missing or unreadable)


def _mesh_file(base: Path, meshdir: str | None, filename: str) -> Path | None:
    """Where MuJoCo should read ``filename`` (``package://pkg/...``, ``file://...``, relative or absolute), or
    None when it is found nowhere or is a format MuJoCo does not read."""
    if Path(filename).suffix.lower() not in _MESH_FORMATS:
        return None
    name = filename
    candidates = []
    if name.startswith("file://"):
        name = name.removeprefix("file://")
    elif name.startswith("package://"):
        rest = name.removeprefix("package://")
        candidates.append(base / rest.partition("/")[2])  # the package is usually the URDF's folder
        candidates.append(base.parent / rest)
        name = rest
    path = Path(name)
    if path.is_absolute():
        candidates.insert(0, path)
    else:
        candidates.append(base / path)
    if meshdir:
        candidates.append(base / meshdir / path.name)
    candidates += [base / path.name, base / "meshes" / path.name]
    return next((c.resolve() for c in candidates if c.is_file()), None)


def mujoco_urdf_text(urdf_path: str | Path) -> tuple[str, tuple[str, ...]]:
    """The URDF text MuJoCo compiles for the comparison, and the mesh files it replaced (see the module)."""
    path = Path(urdf_path)
    robot = ET.fromstring(path.read_text())
    mj = robot.find("mujoco")
    if mj is None:
        mj = ET.SubElement(robot, "mujoco")
    compiler = mj.find("compiler")
    if compiler is None:
        compiler = ET.SubElement(mj, "compiler")
    meshdir = compiler.attrib.pop("meshdir", None)
    compiler.attrib.update(_COMPILER)
    substituted = []
    for geometry in robot.iter("geometry"):
        mesh = geometry.find("mesh")
        if mesh is None:
            continue
        found = _mesh_file(path.parent, meshdir, mesh.get("filename", ""))
        if found is not None:
            mesh.set("filename", str(found))
        else:
            substituted.append(mesh.get("filename", ""))
            geometry.remove(mesh)
            ET.SubElement(geometry, "sphere", radius="0.001")
    return ET.tostring(robot, encoding="unicode"), tuple(dict.fromkeys(substituted))


def load_mujoco_reference(urdf_path: str | Path) -> MujocoReference:
    text, substituted = mujoco_urdf_text(urdf_path)
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as e:  # MuJoCo's compiler errors name no file
        raise ValueError(f"{urdf_path}: MuJoCo cannot compile it for the comparison: {e}") from None
    return MujocoReference(model, substituted)


def load_mujoco_model(urdf_path: str | Path) -> mujoco.MjModel:
    return load_mujoco_reference(urdf_path).model


def mujoco_sensor_poses(
    model: mujoco.MjModel,
    joint_names: Sequence[str],
    q: np.ndarray,
    base_links: Sequence[str],
    sensor_links: Sequence[str],
) -> tuple[np.ndarray, np.ndarray]:
    """q: (B, J) in ``joint_names`` order (other joints at 0). Returns (T_base_sensor, T_world_sensor),
    each (B, S, 4, 4) float64, from MuJoCo's ``xpos``/``xmat`` after ``mj_kinematics``.

    The URDF root link is MuJoCo's world body's child at the identity, so MuJoCo's world frame is the
    URDF root frame (or the root link is named ``world`` and is MuJoCo's world body itself).
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    data = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(n).id] for n in joint_names]
    bodies = {model.body(i).name for i in range(model.nbody)}
    for n in [*sensor_links, *base_links]:
        if n not in bodies:
            raise ValueError(f"link {n!r} is no body of the MuJoCo model; its bodies: {', '.join(sorted(bodies))}")
    sensor_ids = [model.body(n).id for n in sensor_links]
    base_ids = [model.body(n).id for n in base_links]
    T_world = np.zeros((q.shape[0], len(sensor_links), 4, 4))
    T_base = np.zeros_like(T_world)
    for b in range(q.shape[0]):
        data.qpos[:] = 0.0
        data.qpos[adr] = q[b]
        mujoco.mj_kinematics(model, data)
        for s, (sid, bid) in enumerate(zip(sensor_ids, base_ids, strict=True)):
            T_ws = _pose(data.xpos[sid], data.xmat[sid])
            T_wb = _pose(data.xpos[bid], data.xmat[bid])
            T_world[b, s] = T_ws
            T_base[b, s] = np.linalg.inv(T_wb) @ T_ws
    return T_base, T_world


def _pose(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = xmat.reshape(3, 3)
    T[:3, 3] = xpos
    return T


def rotation_error_rad(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (rad) of R_a^T R_b, from its antisymmetric part: |dR - dR^T|_F / (2 sqrt 2) = sin(angle).

    Precise for small angles, where arccos((trace - 1) / 2) cannot resolve below about 1e-8 rad.
    """
    dR = np.swapaxes(R_a, -1, -2) @ R_b
    skew = dR - np.swapaxes(dR, -1, -2)
    sin = np.linalg.norm(skew, axis=(-2, -1)) / (2 * np.sqrt(2))
    cos = (np.trace(dR, axis1=-2, axis2=-1) - 1) / 2
    return np.arctan2(sin, cos)
