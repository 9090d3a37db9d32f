"""MuJoCo scenes, offscreen rendering, dataset rendering and the Gymnasium environments."""

import os
import sys

from ambigrasp.envs._gl import RenderSetupError, setup_error

# MuJoCo picks its OpenGL backend when it is first imported; default to EGL on Linux (headless
# software or GPU rendering) while honouring a user's MUJOCO_GL.
if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")

try:
    import mujoco  # noqa: F401
except (RuntimeError, ImportError, AttributeError) as _exc:
    # A MUJOCO_GL naming a missing or unknown backend fails inside MuJoCo's import.
    raise setup_error(_exc) from _exc

__all__ = ["RenderSetupError"]
