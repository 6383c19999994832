"""SaTA: Spatially-anchored Tactile Awareness for dexterous manipulation (a reference implementation)."""

import os

# The simulator renders offscreen; EGL works on headless machines with no extra package. Set before mujoco
# is imported (an explicit MUJOCO_GL wins).
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
