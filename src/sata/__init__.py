"""SaTA: Spatially-anchored Tactile Awareness for dexterous manipulation (a reference implementation)."""

__version__ = "0.1.0"
