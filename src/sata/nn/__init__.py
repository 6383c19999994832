"""Encode and fuse: the reusable layers of a spatially-anchored tactile token.

Paper: "Spatially-Anchored Tactile Representation" (Fourier pose encoding, FiLM fusion).
"""

from sata.nn.film import FiLM
from sata.nn.fourier import FourierPoseEncoding

__all__ = ["FiLM", "FourierPoseEncoding"]
