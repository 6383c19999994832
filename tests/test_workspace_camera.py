"""usb_insert's and bulb_install's workspace head camera: the target (port, socket) and the held object (plug,
bulb) are in view, the target's pixels (MuJoCo's segmentation rendering) sit where a pinhole model of the camera
puts the target's true pose, and they move with the randomised target and base. The old "palm" view shows a few
pixels of either."""

import mujoco
import numpy as np
import pytest

from sata.envs import make
from sata_test_utils import project_to_camera

# task, target body, held body, the target's visible centre along its axis (m from the mouth: half the port's
# slot depth; about half the socket's bore)
CASES = [("usb_insert", "port", "plug", 0.004), ("bulb_install", "socket", "bulb", 0.007)]


def _body_pixels(env, renderer, body: str) -> np.ndarray:
    """(H, W) bool: the head camera's pixels showing a geom of ``body`` (segmentation: geom id, object type)."""
    renderer.update_scene(env.data, "head")
    seg = renderer.render()
    is_geom = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (seg[..., 0] >= 0)
    bodies = env.model.geom_bodyid[np.clip(seg[..., 0], 0, None)]
    return is_geom & (bodies == env.model.body(body).id)


@pytest.mark.parametrize(("task", "target", "held", "lead_m"), CASES)
def test_workspace_camera_sees_the_target_where_it_is(task, target, held, lead_m):
    env = make(task)
    H, W = env.config.sim.camera_hw
    renderer = mujoco.Renderer(env.model, H, W)
    renderer.enable_segmentation_rendering()
    centres = []
    for seed in range(4):
        env.reset(seed=seed)
        pix = _body_pixels(env, renderer, target)
        assert pix.sum() >= 40, f"{task} seed {seed}: only {pix.sum()} {target} pixels in the head image"
        assert _body_pixels(env, renderer, held).sum() >= 30, f"{task} seed {seed}: the {held} is not in view"
        T = env.body_pose(target)
        row, col = project_to_camera(env, T[:3, 3] + T[:3, 0] * lead_m)
        rows, cols = np.nonzero(pix)
        # About 2 mm a pixel: the visible part's centroid within 2.5 px (5 mm) of the projected centre.
        assert abs(rows.mean() - row) < 2.5 and abs(cols.mean() - col) < 2.5, (seed, rows.mean(), cols.mean(), row, col)
        centres.append((rows.mean(), cols.mean()))
    assert np.ptp(np.array(centres), axis=0).max() > 2  # the randomised target moves in the image
    renderer.close()


@pytest.mark.parametrize(("task", "target", "held", "lead_m"), CASES)
def test_palm_camera_is_the_old_view(task, target, held, lead_m):
    env = make(task, head_camera="palm")
    env.reset(seed=0)
    H, W = env.config.sim.camera_hw
    renderer = mujoco.Renderer(env.model, H, W)
    renderer.enable_segmentation_rendering()
    assert _body_pixels(env, renderer, target).sum() < 10
    renderer.close()
    with pytest.raises(ValueError, match="unknown head_camera 'top'; known: 'workspace', 'palm'"):
        make(task, head_camera="top")
