"""Tactile pads: a point pressed at known sensor-frame coordinates lights the taxel the grid geometry predicts.

The expectation is computed by hand from the pad's size and taxel count (PadSpec, TactilePadConfig), and the
press position from MuJoCo's body pose of the sensor link; nothing is taken from the reader's own mapping.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sata.robot import SENSOR_LINKS, hand_urdf_path
from sata.robot.description import PadSpec
from sata.sim.tactile import TactilePadConfig, TactileReader, add_tactile_pads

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
