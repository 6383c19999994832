"""card_slide's head camera shows the deck: the card's pixels sit where a pinhole model of the camera puts the
deck's true centre (MuJoCo's body and camera poses), and they move with the randomised deck."""

import numpy as np
import pytest

from sata.envs import make
from sata_test_utils import project_to_camera as _project


def _red(img: np.ndarray) -> np.ndarray:
    """The card's pixels (rgba 0.85, 0.1, 0.1 lit): red well above green and blue."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 120) & (r > 2 * g + 30) & (r > 2 * b + 30)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_across_camera_sees_the_deck_where_it_is(seed):
    env = make("card_slide")
    obs, _ = env.reset(seed=seed)
    img = obs["observation.images.head"]
    red = _red(img)
    assert red.sum() >= 80, f"only {red.sum()} card pixels in the head image"
    # The card covers the deck's top at fan angle 0; its visible part's centroid is near the deck's centre
    # (the thumb above it hides a little of the card, so 3 px, about 12 mm, is the tolerance).
    rows, cols = np.nonzero(red)
    row, col = _project(env, env.T_world_deck[:3, 3])
    assert abs(rows.mean() - row) < 3 and abs(cols.mean() - col) < 3, (rows.mean(), cols.mean(), row, col)


def test_palm_camera_is_the_old_view_and_hides_the_deck():
    env = make("card_slide", head_camera="palm")
    obs, _ = env.reset(seed=0)
    assert _red(obs["observation.images.head"]).sum() < 20
    with pytest.raises(ValueError, match="unknown head_camera 'top'; known: 'across', 'palm'"):
        make("card_slide", head_camera="top")
