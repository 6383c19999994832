"""Tactile fingertip pads in MuJoCo: MuJoCo's native tactile sensor on every sensor link, read out as images
in the URDF sensor frame (rows along sensor x, columns along sensor y).

Paper: "Hardware Platform" (a vision-based tactile sensor in every fingertip). The sensor frame convention is
the hand's (``docs/hand.md``): origin at the centre of the sensing surface, z the outward pad normal.

MuJoCo facts this relies on (measured; see ``../shared/notes/stack-facts.md``): the sensor needs a
``plate`` mesh on a non-colliding geom, its taxels lie on the plate's -z face, the sensor's object is the mesh
and its reference the geom, and its data starts with one penetration depth per taxel. The compiled mesh is
re-centred and re-oriented, so the taxel order is recovered here from the compiled vertex positions instead of
being assumed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from sata.robot.description import PadSpec


@dataclass(frozen=True)
class TactilePadConfig:
    """Taxel grid of every fingertip pad."""

    rows: int = 16  # taxels along the sensor's x (the finger's long axis)
    cols: int = 16  # taxels along the sensor's y
    # The taxel plane sits this far outside the sensing surface, so that an object resting on the pad shows
    # a crisp imprint instead of patchy sub-0.1 mm penetrations (stack facts: 0.3 mm works).
    reach_m: float = 0.0003

    def __post_init__(self):
        if self.rows < 2 or self.cols < 2:
            raise ValueError(f"a tactile pad needs at least 2 x 2 taxels, got {self.rows} x {self.cols}")


def add_tactile_pads(
    spec: mujoco.MjSpec, sensor_links: Sequence[str], config: TactilePadConfig | None = None, pad: PadSpec | None = None
) -> list[str]:
    """Adds a plate mesh, a non-colliding plate geom and a tactile sensor to each sensor link's body.

    Returns the sensor names (``<link>_touch``), in the order of ``sensor_links``.
    """
    config = config or TactilePadConfig()
    pad = pad or PadSpec()
    names = []
    for link in sensor_links:
        body = spec.body(link)
        if body is None:
            known = [b.name for b in spec.bodies]
            raise ValueError(f"no body {link!r} to put a tactile pad on; bodies: {', '.join(known)}")
        mesh = spec.add_mesh()
        mesh.name = f"{link}_plate"
        mesh.make_plate([config.rows, config.cols])
        # Half extents along x and y; along z the plate reaches from the pad's bottom to reach_m above its top.
        half_z = 0.5 * pad.thickness_m + config.reach_m / 2
        mesh.scale = [pad.length_m / 2, pad.width_m / 2, half_z]
        geom = body.add_geom()
        geom.name = f"{link}_plate"
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = mesh.name
        geom.contype = 0
        geom.conaffinity = 0
        geom.group = 3  # hidden in the default viewer
        # Centred under the surface, turned over (180 deg about x) so the taxel face (-z) looks out along +z.
        geom.pos = [0.0, 0.0, -0.5 * pad.thickness_m + config.reach_m / 2]
        geom.quat = [0.0, 1.0, 0.0, 0.0]
        sensor = spec.add_sensor()
        sensor.name = f"{link}_touch"
        sensor.type = mujoco.mjtSensor.mjSENS_TACTILE
        sensor.objtype = mujoco.mjtObj.mjOBJ_MESH
        sensor.objname = mesh.name
        sensor.reftype = mujoco.mjtObj.mjOBJ_GEOM
        sensor.refname = geom.name
        names.append(sensor.name)
    return names


class TactileReader:
    """Turns the tactile sensors' data into depth images, (S, rows, cols), in each sensor's frame.

    ``depth[s, r, c]`` is the penetration depth (m) at the taxel whose sensor-frame position is
    ``taxel_xy_m[s, r, c]``: r grows along sensor +x, c along sensor +y. The taxels tile the pad, so taxel
    (r, c) is centred at (-L/2 + (r + 1/2) L/rows, -W/2 + (c + 1/2) W/cols) for a pad of L x W.
    """

    def __init__(self, model: mujoco.MjModel, sensor_links: Sequence[str], config: TactilePadConfig | None = None):
        self.config = config or TactilePadConfig()
        self.sensor_links = tuple(sensor_links)
        R, C = self.config.rows, self.config.cols
        self._adr, self._order, taxels = [], [], []
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        for link in self.sensor_links:
            sensor = model.sensor(f"{link}_touch")
            if sensor.dim[0] < R * C:
                raise ValueError(f"sensor {sensor.name!r} has {sensor.dim[0]} values, fewer than {R} x {C} taxels")
            mesh = model.mesh(f"{link}_plate")
            verts = model.mesh_vert[mesh.vertadr[0] : mesh.vertadr[0] + mesh.vertnum[0]]  # (R*C, 3) in the geom
            if len(verts) != R * C:
                raise ValueError(f"plate {mesh.name!r} has {len(verts)} vertices; expected {R} x {C}")
            geom = model.geom(f"{link}_plate").id
            body = model.body(link).id
            # Vertex positions in the sensor (body) frame.
            world = data.geom_xpos[geom] + verts @ data.geom_xmat[geom].reshape(3, 3).T
            local = (world - data.xpos[body]) @ data.xmat[body].reshape(3, 3)  # (R*C, 3)
            # Sort into the image: rows by x, then columns by y within each row.
            by_x = np.argsort(local[:, 0], kind="stable").reshape(R, C)
            order = np.take_along_axis(by_x, np.argsort(local[by_x, 1], axis=1, kind="stable"), axis=1)
            self._adr.append(model.sensor_adr[sensor.id])
            self._order.append(order.reshape(-1))
            taxels.append(local[order.reshape(-1), :2].reshape(R, C, 2))
        self.taxel_xy_m = np.stack(taxels)  # (S, R, C, 2)

    def depth(self, data: mujoco.MjData) -> np.ndarray:
        """(S, rows, cols) float32 penetration depth in metres."""
        R, C = self.config.rows, self.config.cols
        out = np.empty((len(self._adr), R, C), dtype=np.float32)
        for s, (adr, order) in enumerate(zip(self._adr, self._order, strict=True)):
            out[s] = data.sensordata[adr : adr + R * C][order].reshape(R, C)
        return out
