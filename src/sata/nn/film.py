"""Feature-wise linear modulation (Perez et al., AAAI 2018) of tactile features by their pose.

Paper: "Spatially-Aware Feature Fusion": the pose encoding modulates the tactile feature map instead
of being concatenated to it, so that "the same tactile pattern" can mean different things at
different places in the hand.
"""

from __future__ import annotations

from torch import Tensor, nn


class FiLM(nn.Module):
    """y = (1 + dgamma(c)) * x + dbeta(c), per channel, with (dgamma, dbeta) from a small MLP of c.

    The MLP's last layer starts at zero, so at initialisation dgamma = dbeta = 0 and FiLM is exactly
    the identity: the pose starts by changing nothing and learns how much to modulate.

    Args:
        num_channels: C, the channels of the modulated features.
        cond_dim: width of the conditioning vector (e.g. ``FourierPoseEncoding.out_dim``).
        hidden_dim: width of the MLP's hidden layers; 0 for a single linear map.
        num_hidden_layers: hidden layers of the MLP (ignored when hidden_dim is 0).
    """

    def __init__(self, num_channels: int, cond_dim: int, hidden_dim: int = 128, num_hidden_layers: int = 1):
        super().__init__()
        self.num_channels = num_channels
        self.cond_dim = cond_dim
        layers: list[nn.Module] = []
        width = cond_dim
        if hidden_dim > 0:
            for _ in range(num_hidden_layers):
                layers += [nn.Linear(width, hidden_dim), nn.SiLU()]
                width = hidden_dim
        last = nn.Linear(width, 2 * num_channels)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.mlp = nn.Sequential(*layers, last)

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        """x: (N, C, *spatial) features; cond: (N, cond_dim). Returns the modulated x, same shape."""
        if x.ndim < 2 or x.shape[1] != self.num_channels:
            raise ValueError(f"FiLM expects features (N, {self.num_channels}, ...), got shape {tuple(x.shape)}")
        if cond.shape != (x.shape[0], self.cond_dim):
            raise ValueError(
                f"FiLM expects a condition of shape ({x.shape[0]}, {self.cond_dim}) for features {tuple(x.shape)}, "
                f"got {tuple(cond.shape)}"
            )
        dgamma, dbeta = self.mlp(cond).chunk(2, dim=-1)  # (N, C) each
        shape = (x.shape[0], self.num_channels) + (1,) * (x.ndim - 2)  # broadcast over spatial dims
        return (1.0 + dgamma.view(shape)) * x + dbeta.view(shape)

    def extra_repr(self) -> str:
        return f"num_channels={self.num_channels}, cond_dim={self.cond_dim}"
