"""SaTA: Spatially-anchored Tactile Awareness for dexterous manipulation (a reference implementation)."""

import os

# The simulator renders offscreen; EGL works on headless machines with no extra package. Set before mujoco
# is imported (an explicit MUJOCO_GL wins).
_GL_WAS_SET = "MUJOCO_GL" in os.environ
os.environ.setdefault("MUJOCO_GL", "egl")


def _late_egl() -> None:
    """mujoco imported before sata, with no MUJOCO_GL: mujoco has bound GLFW, which fails with no display
    (``mujoco.FatalError`` at the first render). Rebind its offscreen context class to EGL, as MUJOCO_GL=egl
    at import would have; an explicit MUJOCO_GL, or a display, is left alone."""
    import sys

    if _GL_WAS_SET or "mujoco" not in sys.modules or os.environ.get("DISPLAY") or sys.platform != "linux":
        return
    try:
        from mujoco.egl import GLContext
        from mujoco.rendering.classic import gl_context
    except (ImportError, OSError, AttributeError):  # no EGL here: leave mujoco's choice
        return
    gl_context.GLContext = GLContext
    sys.modules["mujoco"].GLContext = GLContext


_late_egl()


def _quiet_lerobot() -> None:
    from sata.utils import lerobot_logs

    lerobot_logs.install()


_quiet_lerobot()

__version__ = "0.1.0"
