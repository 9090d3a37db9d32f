"""MuJoCo scenes, offscreen rendering, dataset rendering and the Gymnasium environments."""

import os
import sys

# MuJoCo picks its OpenGL backend when it is first imported; default to EGL on Linux (headless
# software or GPU rendering) while honouring a user's MUJOCO_GL.
if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")
