"""Tactile pads: a point pressed at known sensor-frame coordinates lights the taxel the grid geometry predicts;
an object whose weight (or a push) has a known sensor-frame tangential part shows that shear, sign and size; the
uint8 encoding round-trips; the RGB shading responds to slopes only.

The expectations are computed by hand from the pad's size and taxel count (PadSpec, TactilePadConfig), the
press position from MuJoCo's body pose of the sensor link, and the shear from the object's mass, the gravity
vector and the friction coefficient; nothing is taken from the reader's own mapping.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sata.robot import SENSOR_LINKS, hand_urdf_path
from sata.robot.description import PadSpec
from sata.sim.tactile import (
    TactileImageConfig,
    TactilePadConfig,
    TactileReader,
    add_tactile_pads,
    decode_tactile,
    encode_tactile,
    tactile_rgb,
)

RADIUS_M = 0.0015


def build(config: TactilePadConfig):
    spec = mujoco.MjSpec.from_file(str(hand_urdf_path()))
    add_tactile_pads(spec, SENSOR_LINKS, config)
    presser = spec.worldbody.add_body(name="presser", mocap=True)
    presser.add_geom(name="presser_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[RADIUS_M, 0, 0])
    model = spec.compile()
    return model, mujoco.MjData(model), TactileReader(model, SENSOR_LINKS, config)


def press(model, data, link: str, xyz_sensor_m) -> None:
    mujoco.mj_kinematics(model, data)
    body = data.body(link)
    data.mocap_pos[0] = body.xpos + body.xmat.reshape(3, 3) @ np.asarray(xyz_sensor_m)
    mujoco.mj_forward(model, data)


def expected_taxel(x_m: float, y_m: float, config: TactilePadConfig, pad: PadSpec) -> tuple[int, int]:
    # The taxels tile the pad: taxel (r, c) covers x in [-L/2 + r L/R, -L/2 + (r+1) L/R), likewise in y.
    r = int((x_m + pad.length_m / 2) // (pad.length_m / config.rows))
    c = int((y_m + pad.width_m / 2) // (pad.width_m / config.cols))
    return min(max(r, 0), config.rows - 1), min(max(c, 0), config.cols - 1)


@pytest.mark.parametrize(("rows", "cols"), [(16, 16), (24, 12)])
@pytest.mark.parametrize("link", ["index_tactile", "thumb_tactile"])
@pytest.mark.parametrize("xy_mm", [(5.0, -2.0), (-4.0, 4.5), (0.0, 0.0), (-6.9, -5.9)])
def test_a_press_lights_the_taxel_under_it(rows, cols, link, xy_mm):
    config, pad = TactilePadConfig(rows=rows, cols=cols), PadSpec()
    model, data, reader = build(config)
    depth_in = 0.0005  # the sphere reaches 0.5 mm below the taxel plane
    x, y = xy_mm[0] * 1e-3, xy_mm[1] * 1e-3
    press(model, data, link, (x, y, config.reach_m + RADIUS_M - depth_in))
    depth = reader.depth(data)  # (S, rows, cols)
    s = SENSOR_LINKS.index(link)
    assert depth.shape == (5, rows, cols)
    r, c = np.unravel_index(np.argmax(depth[s]), depth[s].shape)
    er, ec = expected_taxel(x, y, config, pad)
    assert abs(r - er) <= 1 and abs(c - ec) <= 1, f"peak at {(r, c)}, expected {(er, ec)}"
    assert 0.5 * depth_in < depth[s].max() <= depth_in + 1e-6
    # The imprint's depth-weighted centroid sits under the sphere to within half a taxel.
    w = depth[s] / depth[s].sum()
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    pitch_x, pitch_y = pad.length_m / rows, pad.width_m / cols
    cx = -pad.length_m / 2 + ((w * rr).sum() + 0.5) * pitch_x
    cy = -pad.width_m / 2 + ((w * cc).sum() + 0.5) * pitch_y
    if abs(xy_mm[0]) < 6 and abs(xy_mm[1]) < 5:  # away from the edges, where the imprint is cut off
        assert abs(cx - x) < pitch_x / 2 and abs(cy - y) < pitch_y / 2
    # The other pads feel nothing.
    assert np.count_nonzero(np.delete(depth, s, axis=0)) == 0


def test_nothing_touching_reads_zero_and_taxels_cover_the_pad():
    config, pad = TactilePadConfig(), PadSpec()
    model, data, reader = build(config)
    press(model, data, "index_tactile", (0.0, 0.0, 0.05))  # 5 cm away
    assert np.count_nonzero(reader.depth(data)) == 0
    physical = reader.read(data)
    assert physical.shape == (5, 3, config.rows, config.cols) and physical.dtype == np.float32
    assert np.count_nonzero(physical) == 0
    image = reader.encode(physical)
    assert image.shape == (5, config.rows, config.cols, 3) and image.dtype == np.uint8
    assert np.all(image[..., 0] == 0) and np.all(image[..., 1:] == 128)
    xy = reader.taxel_xy_m  # (S, R, C, 2): taxel centres, half a pitch in from the pad's edges
    half_pitch = np.array([pad.length_m / config.rows, pad.width_m / config.cols]) / 2
    corner = np.array([pad.length_m / 2, pad.width_m / 2])
    np.testing.assert_allclose(xy[:, 0, 0], np.broadcast_to(-corner + half_pitch, (5, 2)), atol=1e-9)
    np.testing.assert_allclose(xy[:, -1, -1], np.broadcast_to(corner - half_pitch, (5, 2)), atol=1e-9)
    assert np.all(np.diff(xy[..., 0], axis=1) > 0) and np.all(np.diff(xy[..., 1], axis=2) > 0)


def test_unknown_link_lists_the_bodies():
    spec = mujoco.MjSpec.from_file(str(hand_urdf_path()))
    with pytest.raises(ValueError, match=r"no body 'pinky_tactile' .* bodies: world, base"):
        add_tactile_pads(spec, ["pinky_tactile"])


# --- Shear: a box whose weight has a known tangential part in the sensor frame ---------------------------------

BOX_HALF_M = (0.004, 0.003, 0.002)
BOX_KG = 0.01
G = 9.81


def build_rigid(config: TactilePadConfig, box_friction: float | None = None, shape: str = "box"):
    """The hand frozen at its zero pose (no joints: the pads are fixed in the world) and a free box (8 x 6 x 4 mm)
    or cylinder (6 mm across, 4 mm high).

    MuJoCo orders a contact's geoms by type: the pad's box is geom1 against a box, geom2 against a cylinder."""
    spec = mujoco.MjSpec.from_file(str(hand_urdf_path()))
    for joint in list(spec.joints):
        spec.delete(joint)
    # A generic orientation of the whole hand, so that no sensor frame is a symmetric axis permutation.
    spec.body("base").quat = list(np.array([0.9, 0.2, -0.3, 0.25]) / np.linalg.norm([0.9, 0.2, -0.3, 0.25]))
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC  # as in SimRobot: no creep under static friction
    spec.option.impratio = 10.0
    add_tactile_pads(spec, SENSOR_LINKS, config)
    box = spec.worldbody.add_body(name="box")
    box.add_freejoint()
    if shape == "box":
        geom = box.add_geom(name="box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(BOX_HALF_M), mass=BOX_KG)
    else:  # the same height
        size = [0.003, BOX_HALF_M[2], 0.0]
        geom = box.add_geom(name="box_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=size, mass=BOX_KG)
    if box_friction is not None:  # the box's friction wins over the pad's
        geom.priority = 1
        geom.friction = [box_friction, 0.005, 0.0001]
    model = spec.compile()
    return model, mujoco.MjData(model), TactileReader(model, SENSOR_LINKS, config)


def rest_box_on(model, data, link: str, gravity_sensor) -> np.ndarray:
    """Sets gravity to ``gravity_sensor`` (m/s^2, in the link's frame) and lays the box flat on the pad.

    Returns the link's rotation (sensor -> world)."""
    mujoco.mj_resetData(model, data)
    mujoco.mj_kinematics(model, data)
    body = data.body(link)
    R = body.xmat.reshape(3, 3).copy()
    model.opt.gravity[:] = R @ np.asarray(gravity_sensor, float)
    data.qpos[:3] = body.xpos + R @ np.array([0.0, 0.0, BOX_HALF_M[2] + 0.0001])
    mujoco.mju_mat2Quat(data.qpos[3:7], R.reshape(-1))
    return R


def taxel_area(config: TactilePadConfig, pad: PadSpec) -> float:
    return (pad.length_m / config.rows) * (pad.width_m / config.cols)


@pytest.mark.parametrize(("rows", "cols"), [(16, 16), (24, 24)])
@pytest.mark.parametrize("link", ["index_tactile", "thumb_tactile"])
@pytest.mark.parametrize("toward_deg", [0.0, 90.0, 180.0, 270.0])  # the downhill direction: +x, +y, -x, -y
@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_a_resting_box_shows_the_downhill_part_of_its_weight(rows, cols, link, toward_deg, shape):
    """The pad is tilted 20 deg (gravity turned, in the sensor frame): the box rests, so the pad carries its
    weight, and the tangential part, m g sin 20 deg = 33.6 mN, pushes the pad downhill."""
    config, pad = TactilePadConfig(rows=rows, cols=cols), PadSpec()
    model, data, reader = build_rigid(config, shape=shape)
    tilt, toward = np.deg2rad(20.0), np.deg2rad(toward_deg)
    downhill = np.array([np.cos(toward), np.sin(toward)])
    rest_box_on(
        model, data, link, G * np.array([np.sin(tilt) * downhill[0], np.sin(tilt) * downhill[1], -np.cos(tilt)])
    )
    for _ in range(150):  # 0.3 s
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel[:3]).max() < 1e-3, "the box should rest"
    s = SENSOR_LINKS.index(link)
    image = reader.read(data)
    depth, shear = image[s, 0], image[s, 1:]  # shear (2, rows, cols) in Pa
    total = shear.sum(axis=(1, 2)) * taxel_area(config, pad)  # N
    expected = BOX_KG * G * np.sin(tilt)  # 0.0336 N
    assert total @ downhill == pytest.approx(expected, rel=0.03)
    assert abs(total @ np.array([-downhill[1], downhill[0]])) < 0.03 * expected
    # Shear lies where the box presses and points downhill there; nothing elsewhere, nothing on other pads.
    assert np.count_nonzero(depth) > 10
    assert np.all(shear[:, depth == 0] == 0)
    along = np.einsum("k,kij->ij", downhill, shear)
    assert np.all(along[depth > 0] > 0)
    assert np.count_nonzero(np.delete(image, s, axis=0)) == 0
    # The encoded image says the same: shear codes above 128 downhill (below for the negative directions).
    code = reader.encode(image)[s]
    axis = int(np.argmax(np.abs(downhill)))
    visible = along > config.image.shear_max_pa / 127 / 2  # over half a code step (the rim's thin taxels are not)
    assert np.count_nonzero(visible) > 10
    assert np.all(np.sign(code[..., 1 + axis][visible].astype(int) - 128) == np.sign(downhill[axis]))


@pytest.mark.parametrize("link", ["index_tactile", "middle_tactile"])
def test_a_box_dragged_along_x_then_y_pulls_the_pad_along(link):
    """Pressed onto the pad by gravity along sensor -z and pushed along sensor +x, then +y, by twice its
    friction, the box slides: the pad feels friction, mu = 0.3 times the normal force, along the push. By the
    box's momentum balance, the force on the pad is push + m g - m a (a: the box's acceleration, from MuJoCo's
    qacc), and the shear image must sum to its tangential part."""
    mu = 0.3
    config, pad = TactilePadConfig(), PadSpec()
    model, data, reader = build_rigid(config, box_friction=mu)
    s = SENSOR_LINKS.index(link)
    for direction in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        R = rest_box_on(model, data, link, (0.0, 0.0, -G))
        for _ in range(50):  # settle
            mujoco.mj_step(model, data)
        push = R @ (2 * mu * BOX_KG * G * direction)
        data.xfrc_applied[model.body("box").id, :3] = push
        for _ in range(4):  # 8 ms (soft contacts lift a sliding box off within about 20 ms)
            mujoco.mj_step(model, data)
        assert (R.T @ data.qvel[:3]) @ direction > 0.01  # sliding, m/s
        # qacc and the contact forces come from the same forward pass of the last step.
        on_pad = R.T @ (push + BOX_KG * model.opt.gravity - BOX_KG * data.qacc[:3])
        total = reader.read(data)[s, 1:].sum(axis=(1, 2)) * taxel_area(config, pad)
        np.testing.assert_allclose(total, on_pad[:2], rtol=0, atol=0.01 * mu * BOX_KG * G)
        assert total @ direction[:2] == pytest.approx(mu * -on_pad[2], rel=0.02)  # kinetic friction, along the push
        assert total @ direction[:2] == pytest.approx(mu * BOX_KG * G, rel=0.15)
        data.xfrc_applied[:] = 0.0


# --- Encoding and shading ----------------------------------------------------------------------------------


def test_encoding_has_fixed_scales_and_round_trips():
    image = TactileImageConfig(depth_max_m=0.002, shear_max_pa=5000.0)
    physical = np.zeros((2, 3, 4, 5), np.float32)
    physical[0, :, 0, 0] = (0.001, 5000.0, -5000.0)  # half depth, full +shear, full -shear
    physical[0, :, 0, 1] = (0.004, 1e6, -1e6)  # saturates
    physical[0, :, 0, 2] = (-0.001, 2500.0, 0.0)  # negative depth clips to 0; half shear
    code = encode_tactile(physical, image)
    assert code.shape == (2, 4, 5, 3) and code.dtype == np.uint8
    assert code[0, 0, 0].tolist() == [128, 255, 1]  # 127.5 rounds up
    assert code[0, 0, 1].tolist() == [255, 255, 1]
    assert code[0, 0, 2].tolist() == [0, 192, 128]  # 128 + 63.5
    assert np.all(code[1] == [0, 128, 128])
    rng = np.random.default_rng(0)
    x = np.stack([rng.uniform(0, 0.002, (6, 7)), rng.uniform(-5000, 5000, (6, 7)), rng.uniform(-5000, 5000, (6, 7))])
    back = decode_tactile(encode_tactile(x, image), image)
    assert back.shape == x.shape and back.dtype == np.float32
    step = np.array([0.002 / 255, 5000 / 127, 5000 / 127])[:, None, None]
    assert np.all(np.abs(back - x) <= step / 2 + 1e-9)
    # TactileReader uses its pad config's scales.
    assert TactilePadConfig().image == TactileImageConfig(depth_max_m=0.001, shear_max_pa=50_000.0)


@pytest.mark.parametrize("shape", [(16, 16), (24, 12)])
def test_rgb_shading_is_uniform_on_flat_gel_and_lights_the_slopes_of_a_dent(shape):
    for flat in (np.zeros(shape), np.full(shape, 0.0004)):
        rgb = tactile_rgb(flat)
        assert rgb.shape == (*shape, 3) and rgb.dtype == np.uint8
        assert np.all(rgb == 128)
    rows, cols = shape
    x, y = np.meshgrid(np.arange(rows) - (rows - 1) / 2, np.arange(cols) - (cols - 1) / 2, indexing="ij")  # mm
    dent = 0.0005 * np.exp(-(x**2 + y**2) / (2 * 2.5**2))  # a 0.5 mm deep dent, 1 mm taxels
    rgb = tactile_rgb(dent).astype(int)
    assert rgb.std() > 5
    # The red light shines from sensor +x: the dent's wall on the -x side faces it (brighter), the +x wall
    # faces away (darker). Likewise green, from azimuth 120 deg (toward +y).
    r0, c0 = rows // 2, cols // 2
    assert rgb[r0 - 3, c0, 0] > 128 + 10 and rgb[r0 + 3, c0, 0] < 128 - 10
    assert rgb[r0, c0 - 3, 1] > rgb[r0, c0 + 3, 1]


def test_robot_observation_carries_tactile_images():
    from sata.sim.robot import SimConfig, SimRobot

    robot = SimRobot(SimConfig(tactile=TactilePadConfig(rows=24, cols=24)))
    robot.reset()
    obs = robot.observation(cameras=())
    for finger in ("thumb", "index", "middle", "ring", "little"):
        image = obs[f"observation.images.tactile_{finger}"]
        assert image.shape == (24, 24, 3) and image.dtype == np.uint8
        assert np.all(image[..., 0] == 0) and np.all(image[..., 1:] == 128)  # nothing touches in free space
        depth = obs[f"observation.tactile_depth.{finger}"]
        assert depth.shape == (24, 24) and depth.dtype == np.float32 and np.count_nonzero(depth) == 0


@pytest.mark.parametrize("link", ["index_tactile", "thumb_tactile"])
def test_two_objects_on_one_pad_keep_their_own_shear(link):
    """A 10 g block on the pad's -x half and a 30 g block on its +x half, the pad tilted 20 deg toward +y: each
    block's imprint carries its own weight's downhill part (33.6 and 100.7 mN along +y)."""
    config, pad = TactilePadConfig(), PadSpec()
    spec = mujoco.MjSpec.from_file(str(hand_urdf_path()))
    for joint in list(spec.joints):
        spec.delete(joint)
    spec.body("base").quat = list(np.array([0.9, 0.2, -0.3, 0.25]) / np.linalg.norm([0.9, 0.2, -0.3, 0.25]))
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    add_tactile_pads(spec, SENSOR_LINKS, config)
    half = (0.0025, 0.004, 0.002)
    masses = {"light": 0.01, "heavy": 0.03}
    for name, kg in masses.items():
        body = spec.worldbody.add_body(name=name)
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), mass=kg)
    model = spec.compile()
    data = mujoco.MjData(model)
    reader = TactileReader(model, SENSOR_LINKS, config)
    mujoco.mj_kinematics(model, data)
    R, origin = data.body(link).xmat.reshape(3, 3), data.body(link).xpos
    tilt = np.deg2rad(20.0)
    model.opt.gravity[:] = R @ (G * np.array([0.0, np.sin(tilt), -np.cos(tilt)]))
    for name, x in (("light", -0.004), ("heavy", 0.004)):
        adr = model.jnt_qposadr[model.body(name).jntadr[0]]
        data.qpos[adr : adr + 3] = origin + R @ np.array([x, 0.0, half[2] + 0.0001])
        mujoco.mju_mat2Quat(data.qpos[adr + 3 : adr + 7], R.reshape(-1))
    for _ in range(150):
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel).max() < 1e-3
    s = SENSOR_LINKS.index(link)
    shear = reader.read(data)[s, 1:]
    # Taxel rows by hand: row r is centred at x = -L/2 + (r + 1/2) L / rows.
    x = -pad.length_m / 2 + (np.arange(config.rows) + 0.5) * pad.length_m / config.rows
    area = taxel_area(config, pad)
    for name, rows in (("light", x < 0), ("heavy", x > 0)):
        part = shear[:, rows].sum(axis=(1, 2)) * area
        assert part[1] == pytest.approx(masses[name] * G * np.sin(tilt), rel=0.05), name
        assert abs(part[0]) < 0.05 * masses[name] * G * np.sin(tilt)
