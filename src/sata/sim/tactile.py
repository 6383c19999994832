"""Tactile fingertip pads in MuJoCo: MuJoCo's native tactile sensor on every sensor link, read out as images
in the URDF sensor frame (rows along sensor x, columns along sensor y).

A tactile image has three channels: penetration depth (m, from the sensor) and the shear traction on the pad
along sensor +x and +y (Pa, from the pad's contact forces, see ``TactileReader.read``). ``encode`` maps them to
uint8 (rows, cols, 3) images with fixed scales (``TactileImageConfig``); ``tactile_rgb`` shades a depth map
like a vision-based sensor (GelSight, DIGIT).

Paper: "Hardware Platform" (a vision-based tactile sensor in every fingertip). The sensor frame convention is
the hand's (``docs/hand.md``): origin at the centre of the sensing surface, z the outward pad normal.

MuJoCo facts this relies on (measured; see ``../shared/notes/stack-facts.md``): the sensor needs a
``plate`` mesh on a non-colliding geom, its taxels lie on the plate's -z face, the sensor's object is the mesh
and its reference the geom, and its data starts with one penetration depth per taxel. The compiled mesh is
re-centred and re-oriented, so the taxel order is recovered here from the compiled vertex positions instead of
being assumed.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sata.robot.description import PadSpec


@dataclass(frozen=True)
class TactileImageConfig:
    """Fixed scales of the uint8 tactile image (datasets, policies): channel 0 depth, channels 1-2 shear x, y.

    Depth 0..depth_max_m maps to 0..255. Shear -shear_max_pa..+shear_max_pa maps to 1..255, zero to 128, so
    ``value = (code - 128) / 127 * shear_max_pa``. Values beyond the scales saturate.
    """

    depth_max_m: float = 0.001  # a 1 mm imprint is full scale (a resting object reads about 0.4 to 0.7 mm)
    # Shear traction (force on the pad per taxel area) at full scale: 1 N over 20 mm^2. Measured: a 10 g box
    # resting on a pad tilted 20 deg peaks at 1.0 to 1.2 kPa; PINCH_POSE's edge-on pad contacts (2 to 3 taxels,
    # about 1 N) reach 400 to 770 kPa and saturate.
    shear_max_pa: float = 50_000.0

    def __post_init__(self):
        if self.depth_max_m <= 0 or self.shear_max_pa <= 0:
            raise ValueError(f"tactile image scales must be positive, got {self}")


@dataclass(frozen=True)
class TactilePadConfig:
    """Taxel grid of every fingertip pad, and the scales of its uint8 image."""

    rows: int = 16  # taxels along the sensor's x (the finger's long axis)
    cols: int = 16  # taxels along the sensor's y
    # The taxel plane sits this far outside the sensing surface, so that an object resting on the pad shows
    # a crisp imprint instead of patchy sub-0.1 mm penetrations (stack facts: 0.3 mm works).
    reach_m: float = 0.0003
    image: TactileImageConfig = field(default_factory=TactileImageConfig)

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
    """Turns the tactile sensors' data and the pads' contacts into images, (S, ..., rows, cols), in each sensor's
    frame.

    ``depth[s, r, c]`` is the penetration depth (m) at the taxel whose sensor-frame position is
    ``taxel_xy_m[s, r, c]``: r grows along sensor +x, c along sensor +y. The taxels tile the pad, so taxel
    (r, c) is centred at (-L/2 + (r + 1/2) L/rows, -W/2 + (c + 1/2) W/cols) for a pad of L x W.

    Shear (``read``) is the tangential contact force ON the pad, in the sensor frame, per taxel area (Pa): an
    object dragged along sensor +x, or an object whose weight pulls it along +x, pushes the pad along +x and
    reads positive. It comes from MuJoCo's contact forces between the pad's collision geoms and anything else,
    so a static grasp shows it (MuJoCo's own slip channels are velocities, and report one axis only).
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
        # Taxel pitch along sensor x and y (m) of each pad, and its area (m^2).
        xy = self.taxel_xy_m
        self.pitch_m = np.stack([xy[:, 1, 0, 0] - xy[:, 0, 0, 0], xy[:, 0, 1, 1] - xy[:, 0, 0, 1]], axis=1)  # (S, 2)
        self.taxel_area_m2 = self.pitch_m.prod(axis=1)
        # Which pad each geom belongs to (-1: none): the colliding geoms of the sensor links' bodies.
        self._body = [model.body(link).id for link in self.sensor_links]
        self._pad_of_geom = np.full(model.ngeom, -1, dtype=np.intp)
        for s, body in enumerate(self._body):
            pad = (model.geom_bodyid == body) & ((model.geom_contype != 0) | (model.geom_conaffinity != 0))
            if not pad.any():
                raise ValueError(f"sensor link {self.sensor_links[s]!r} has no colliding geom: it can feel nothing")
            self._pad_of_geom[pad] = s
        self._model = model
        self._xy_t = np.ascontiguousarray(self.taxel_xy_m.reshape(len(self.sensor_links), -1, 2).transpose(0, 2, 1))
        self._force6 = np.zeros(6)

    def depth(self, data: mujoco.MjData) -> np.ndarray:
        """(S, rows, cols) float32 penetration depth in metres."""
        R, C = self.config.rows, self.config.cols
        out = np.empty((len(self._adr), R, C), dtype=np.float32)
        for s, (adr, order) in enumerate(zip(self._adr, self._order, strict=True)):
            out[s] = data.sensordata[adr : adr + R * C][order].reshape(R, C)
        return out

    def read(self, data: mujoco.MjData) -> np.ndarray:
        """(S, 3, rows, cols) float32: depth (m), shear traction along sensor +x and +y (Pa, force on the pad).

        The shear comes from the contacts between a pad's collision geoms and other geoms: each contact's force
        (``mj_contactForce``) in the sensor frame, its tangential part (x, y) summed per touching geom. A touching
        geom's sum is spread over its imprint in proportion to the depth, the imprint being the taxels closer to
        this geom's contacts than to other geoms' (one object: the whole depth image). A geom with no depth in
        its imprint spreads over the whole imprint, or, where there is none, lands on the taxel nearest to its
        first contact. So the shear image sums to the total tangential force,
        ``shear.sum((-2, -1)) * taxel_area_m2`` (N). Torsion inside one contact patch is not resolved.
        """
        R, C = self.config.rows, self.config.cols
        out = np.zeros((len(self._adr), 3, R, C), dtype=np.float32)
        sensordata = data.sensordata
        for s, (adr, order) in enumerate(zip(self._adr, self._order, strict=True)):
            out[s, 0] = sensordata[adr : adr + R * C][order].reshape(R, C)
        for s, contacts in self._pad_contacts(data).items():
            self._spread(s, out[s], contacts)
        return out

    def contact_force(self, data: mujoco.MjData) -> np.ndarray:
        """(S, 3) total contact force ON each pad (N) in its sensor frame (z the outward normal: pressing is -z)."""
        total = np.zeros((len(self._adr), 3))
        for s, contacts in self._pad_contacts(data).items():
            total[s] = np.array([c[3:] for c in contacts]).sum(axis=0)
        return total

    def _pad_contacts(self, data: mujoco.MjData) -> dict[int, list[tuple[int, float, float, float, float, float]]]:
        """Per touched pad: (other geom, contact point x, y (m), force on the pad x, y, z (N)), sensor frame.

        Plain Python floats: a pad has a handful of contacts, and numpy's per-call cost would dominate.
        """
        out: dict[int, list] = {}
        if data.ncon == 0:
            return out
        contact = data.contact
        pads = self._pad_of_geom[contact.geom].tolist()  # (ncon, 2)
        frames = poses = geoms = None
        frames_of_pads: dict[int, tuple[list[float], list[float]]] = {}
        force = self._force6
        for i, (p1, p2) in enumerate(pads):
            if p1 < 0 and p2 < 0:
                continue
            if frames is None:
                frames, poses, geoms = contact.frame, contact.pos, contact.geom
            mujoco.mj_contactForce(self._model, data, i, force)  # zero for an excluded contact
            f0, f1, f2 = force[:3].tolist()
            n = frames[i].tolist()  # rows: the normal (geom1 -> geom2), tangent 1, tangent 2
            # The contact-frame force is what geom1 exerts on geom2 (MuJoCo's convention, checked in the tests).
            w0, w1, w2 = (f0 * n[k] + f1 * n[3 + k] + f2 * n[6 + k] for k in range(3))
            px, py, pz = poses[i].tolist()
            g1, g2 = geoms[i].tolist()
            for pad, sign, other in ((p1, -1.0, g2), (p2, 1.0, g1)):  # a pad-on-pad contact counts for both
                if pad < 0:
                    continue
                if pad not in frames_of_pads:
                    body = self._body[pad]
                    frames_of_pads[pad] = data.xmat[body].tolist(), data.xpos[body].tolist()
                r, o = frames_of_pads[pad]  # sensor -> world rotation (row-major), origin
                dx, dy, dz = px - o[0], py - o[1], pz - o[2]
                out.setdefault(pad, []).append(
                    (
                        other,
                        r[0] * dx + r[3] * dy + r[6] * dz,
                        r[1] * dx + r[4] * dy + r[7] * dz,
                        sign * (r[0] * w0 + r[3] * w1 + r[6] * w2),
                        sign * (r[1] * w0 + r[4] * w1 + r[7] * w2),
                        sign * (r[2] * w0 + r[5] * w1 + r[8] * w2),
                    )
                )
        return out

    def _spread(self, s: int, image: np.ndarray, contacts: list[tuple[int, float, float, float, float, float]]) -> None:
        """Writes the shear traction (Pa) of one pad's contacts into ``image[1:]``, from its depth ``image[0]``."""
        depth = image[0]
        total = float(depth.sum())
        area = float(self.taxel_area_m2[s])
        objects = {c[0] for c in contacts}
        if len(objects) == 1 or total == 0.0:  # one imprint, one tangential force
            fx = sum(c[3] for c in contacts)
            fy = sum(c[4] for c in contacts)
            if total > 0.0:
                np.multiply(depth, fx / (total * area), out=image[1])
                np.multiply(depth, fy / (total * area), out=image[2])
            else:  # touching, yet no taxel reads depth (an edge contact): the taxel nearest to the first contact
                r, c = np.unravel_index(np.argmin(((self.taxel_xy_m[s] - contacts[0][1:3]) ** 2).sum(-1)), depth.shape)
                image[1:, r, c] = fx / area, fy / area
            return
        # Several objects: each taxel belongs to the object of its nearest contact.
        group = {g: j for j, g in enumerate(sorted(objects))}
        owner = np.array([group[c[0]] for c in contacts])
        points = np.array([c[1:3] for c in contacts])
        tangential = np.zeros((len(objects), 2))
        np.add.at(tangential, owner, np.array([c[3:5] for c in contacts]))
        score = (points**2).sum(axis=1)[:, None] - 2.0 * points @ self._xy_t[s]  # |p - xy|^2 - |xy|^2, (k, R C)
        nearest = owner[score.argmin(axis=0)]
        cells = (nearest == np.arange(len(objects))[:, None]) * depth.reshape(-1)  # (objects, R C)
        cell = cells.sum(axis=1)
        held = cell > 0
        shear = (tangential[held] / cell[held, None]).T @ cells[held]  # (2, R C)
        shear += tangential[~held].sum(axis=0)[:, None] * (depth.reshape(-1) / total)  # no own imprint
        image[1:] = (shear / area).reshape(2, *depth.shape)

    def encode(self, physical: np.ndarray, image: TactileImageConfig | None = None) -> np.ndarray:
        """(..., 3, rows, cols) float physical readings -> (..., rows, cols, 3) uint8 (HWC) at fixed scales."""
        return encode_tactile(physical, image or self.config.image)

    def decode(self, encoded: np.ndarray, image: TactileImageConfig | None = None) -> np.ndarray:
        """The inverse of ``encode``, within half a step: (..., rows, cols, 3) -> (..., 3, rows, cols)."""
        return decode_tactile(encoded, image or self.config.image)

    def images(self, data: mujoco.MjData) -> np.ndarray:
        """(S, rows, cols, 3) uint8: ``encode(read(data))``."""
        return self.encode(self.read(data))

    def rgb(self, depth: np.ndarray, **shading) -> np.ndarray:
        """(S, rows, cols, 3) uint8 GelSight-like shading (``tactile_rgb``) of depth images (S, rows, cols)."""
        return np.stack([tactile_rgb(d, pitch_m=tuple(p), **shading) for d, p in zip(depth, self.pitch_m, strict=True)])


@functools.lru_cache(maxsize=16)
def _scales(image: TactileImageConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per channel, (3, 1, 1): code = value * gain + offset (depth 0..max -> 0..255, shear -max..max -> 1..255)."""
    gain = np.array([255.0 / image.depth_max_m, 127.0 / image.shear_max_pa, 127.0 / image.shear_max_pa], np.float32)
    offset = np.array([0.0, 128.0, 128.0], np.float32)
    for a in (gain, offset):
        a.shape = (3, 1, 1)
        a.setflags(write=False)
    return gain, offset


_LOWEST = np.array([0.0, 1.0, 1.0], np.float32).reshape(3, 1, 1)  # lowest codes: depth 0, shear 1 (-max)
_HIGHEST, _HALF = np.float32(255.0), np.float32(0.5)
_DEFAULT_IMAGE = TactileImageConfig()


def encode_tactile(physical: np.ndarray, image: TactileImageConfig | None = None) -> np.ndarray:
    """(..., 3, rows, cols) [depth m, shear x Pa, shear y Pa] -> (..., rows, cols, 3) uint8 (see TactileImageConfig)."""
    gain, offset = _scales(image or _DEFAULT_IMAGE)
    code = np.asarray(physical, dtype=np.float32) * gain
    code += offset + _HALF  # the truncation below then rounds half up
    np.maximum(code, _LOWEST, out=code)
    np.minimum(code, _HIGHEST, out=code)
    out = np.empty((*code.shape[:-3], *code.shape[-2:], 3), dtype=np.uint8)
    n = code.ndim
    out.transpose(*range(n - 3), n - 1, n - 3, n - 2)[...] = code  # one strided, truncating copy into HWC
    return out


def decode_tactile(encoded: np.ndarray, image: TactileImageConfig | None = None) -> np.ndarray:
    """(..., rows, cols, 3) uint8 -> (..., 3, rows, cols) float32 [depth m, shear x Pa, shear y Pa]."""
    gain, offset = _scales(image or _DEFAULT_IMAGE)
    code = np.moveaxis(np.asarray(encoded), -1, -3).astype(np.float32)
    code -= offset
    code /= gain
    return code


def tactile_rgb(
    depth: np.ndarray,
    pitch_m: tuple[float, float] = (0.001, 0.001),
    elevation_deg: float = 45.0,
    gain: float = 255.0,
    base: tuple[float, float, float] = (128.0, 128.0, 128.0),
) -> np.ndarray:
    """(rows, cols, 3) uint8 shading of a depth map (rows, cols; m) like a vision-based tactile sensor.

    The gel surface is at height -depth; its normals come from the depth gradient (``np.gradient`` with the taxel
    pitch along rows = sensor x and columns = sensor y). Three coloured lights (red, green, blue) shine from
    azimuths 0, 120 and 240 deg about the sensor's z (0 deg = sensor +x) at ``elevation_deg``, as in a GelSight.
    Channel k is ``base[k] + gain * (n . l_k - n_flat . l_k)``: a flat surface, at any depth, is uniform ``base``.
    """
    depth = np.asarray(depth, dtype=np.float64)
    gx, gy = np.gradient(-depth, pitch_m[0], pitch_m[1])
    inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
    az = np.deg2rad([0.0, 120.0, 240.0])
    el = np.deg2rad(elevation_deg)
    lights = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full(3, np.sin(el))], axis=1)  # (3, 3)
    lit = (-gx[..., None] * lights[:, 0] - gy[..., None] * lights[:, 1] + lights[:, 2]) * inv[..., None]
    return np.clip(np.rint(np.asarray(base) + gain * (lit - lights[:, 2])), 0, 255).astype(np.uint8)
