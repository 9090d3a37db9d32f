"""OpenGL backend selection and the one clear error for a machine that cannot render."""

from __future__ import annotations

import os

SETUP_HELP = (
    "MuJoCo could not start an OpenGL backend for offscreen rendering (MUJOCO_GL={backend!r}): "
    "{error}.\nOn a headless Linux machine set MUJOCO_GL=egl (needs libEGL: Debian/Ubuntu "
    "package 'libegl1', plus Mesa 'libgl1-mesa-dri' for software rendering) or "
    "MUJOCO_GL=osmesa (package 'libosmesa6'); on a desktop MUJOCO_GL=glfw works."
)


class RenderSetupError(RuntimeError):
    """No OpenGL backend could be started for offscreen rendering."""


def setup_error(exc: BaseException) -> RenderSetupError:
    """A :class:`RenderSetupError` explaining ``exc`` and what to set or install."""
    return RenderSetupError(
        SETUP_HELP.format(backend=os.environ.get("MUJOCO_GL", "<unset>"), error=exc)
    )
