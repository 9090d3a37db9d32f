"""MuJoCo scenes, offscreen rendering, dataset rendering and the Gymnasium environments."""

import os
import sys

from ambigrasp.envs._gl import RenderSetupError, setup_error

# MuJoCo picks its OpenGL backend when it is first imported; default to EGL on Linux (headless
# software or GPU rendering) while honouring a user's MUJOCO_GL.
if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Mesa's software rasteriser (llvmpipe) reads LP_NUM_THREADS when its first GL context is
    # made: by default it starts one worker thread per core and hands every draw to them. Our
    # renders are small (<= 256 px, a 512 shadow map) and the hand-over costs more than the
    # workers save: drawing in the calling thread (0) gives the same pixels, a perception frame
    # ~0.85x as long and ~20% more `multi` env steps per second (README, *Benchmarks (CPU)*).
    # A user's own setting wins; GPU drivers ignore the variable.
    os.environ.setdefault("LP_NUM_THREADS", "0")

try:
    import mujoco  # noqa: F401
except (RuntimeError, ImportError, AttributeError) as _exc:
    # A MUJOCO_GL naming a missing or unknown backend fails inside MuJoCo's import.
    raise setup_error(_exc) from _exc

__all__ = ["RenderSetupError"]
