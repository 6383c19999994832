"""FourierPoseEncoding against hand-computed values; FiLM starts as the identity and learns."""

from __future__ import annotations

import math

import pytest
import torch

from sata.nn import FiLM, FourierPoseEncoding


def test_fourier_hand_computed_values():
    enc = FourierPoseEncoding(num_bands=2, length_scale_m=0.1, rotation="rotvec", include_input=True).double()
    # Scaled input x~ = [0.05/0.1, 0, -0.1/0.1, (pi/2)/pi, 0, -pi/pi] = [0.5, 0, -1, 0.5, 0, -1].
    pose = torch.tensor([[0.05, 0.0, -0.1, math.pi / 2, 0.0, -math.pi]], dtype=torch.float64)
    x = [0.5, 0.0, -1.0, 0.5, 0.0, -1.0]
    s = math.sin
    c = math.cos
    pi = math.pi
    expected = (
        x
        + [s(pi * v) for v in x]
        + [c(pi * v) for v in x]  # band 0: sin(pi x~), cos(pi x~)
        + [s(2 * pi * v) for v in x]
        + [c(2 * pi * v) for v in x]  # band 1: sin(2 pi x~), cos(2 pi x~)
    )
    # By hand: band 0 sines are (1, 0, 0, 1, 0, 0) (up to rounding), cosines (0, 1, -1, 0, 1, -1).
    torch.testing.assert_close(
        enc(pose)[0, 6:12], torch.tensor([1.0, 0, 0, 1, 0, 0], dtype=torch.float64), rtol=0, atol=1e-15
    )
    torch.testing.assert_close(
        enc(pose)[0, 12:18], torch.tensor([0.0, 1, -1, 0, 1, -1], dtype=torch.float64), rtol=0, atol=1e-15
    )
    torch.testing.assert_close(enc(pose)[0], torch.tensor(expected, dtype=torch.float64), rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    ("num_bands", "rotation", "include_input", "width"),
    [(10, "rotvec", True, 6 * 21), (10, "rotvec", False, 6 * 20), (4, "rot6d", True, 9 * 9), (0, "rotvec", True, 6)],
)
def test_fourier_output_width_formula(num_bands, rotation, include_input, width):
    enc = FourierPoseEncoding(num_bands=num_bands, rotation=rotation, include_input=include_input)
    assert enc.out_dim == width == enc.in_dim * (2 * num_bands + int(include_input))
    pose = torch.rand(2, 3, enc.in_dim)
    assert enc(pose).shape == (2, 3, width)


def test_fourier_without_bands_is_the_scaled_raw_pose():
    enc = FourierPoseEncoding(num_bands=0, length_scale_m=0.05, rotation="rot6d")
    pose = torch.rand(4, 9)
    expected = torch.cat([pose[:, :3] / 0.05, pose[:, 3:]], dim=-1)  # rot6d entries are not rescaled
    torch.testing.assert_close(enc(pose), expected)


def test_fourier_bad_input_is_named():
    with pytest.raises(ValueError, match="width 6"):
        FourierPoseEncoding()(torch.rand(3, 9))
    with pytest.raises(ValueError, match="known"):
        FourierPoseEncoding(rotation="euler")


def test_film_is_the_identity_at_initialisation():
    torch.manual_seed(0)
    film = FiLM(num_channels=8, cond_dim=30, hidden_dim=16)
    x = torch.randn(5, 8, 4, 3)
    cond = torch.randn(5, 30)
    assert torch.equal(film(x, cond), x)
    tokens = torch.randn(5, 8)
    assert torch.equal(film(tokens, cond), tokens)


def test_film_modulates_per_channel_as_the_formula_says():
    torch.manual_seed(1)
    film = FiLM(num_channels=3, cond_dim=2, hidden_dim=0)  # a single linear map: easy to set by hand
    last = film.mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.5, -1.0, 0.0, 0.1, 0.2, -0.3]))  # dgamma = (.5, -1, 0), dbeta = (.1, .2, -.3)
    x = torch.ones(2, 3, 2, 2)
    y = film(x, torch.zeros(2, 2))
    expected = torch.tensor([1.5 * 1 + 0.1, 0.0 * 1 + 0.2, 1.0 * 1 - 0.3]).view(1, 3, 1, 1).expand(2, 3, 2, 2)
    torch.testing.assert_close(y, expected)


def test_film_learns_from_the_first_step():
    torch.manual_seed(2)
    film = FiLM(num_channels=4, cond_dim=6, hidden_dim=8)
    x, cond = torch.randn(3, 4, 5), torch.randn(3, 6)
    (film(x, cond) * torch.randn(3, 4, 5)).sum().backward()
    last = film.mlp[-1]
    assert last.weight.grad.abs().sum() > 0 and last.bias.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"\(3, 6\)"):
        film(x, torch.randn(3, 5))
    with pytest.raises(ValueError, match=r"\(N, 4, \.\.\.\)"):
        film(torch.randn(3, 5), cond)
