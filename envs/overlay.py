"""Drawing pose hypotheses on camera images (the paper's frustum/contour figures, as axes)."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from ambigrasp.envs.camera import CameraPose, project
from ambigrasp.perception.poseset import PoseSet
from ambigrasp.perception.rotations import quat_to_matrix

_AXIS_COLOURS = ((230, 40, 40), (40, 200, 40), (50, 90, 240))  # x, y, z as in every viewer


def draw_pose_set(
    image: np.ndarray,
    pose_set: PoseSet | None,
    K: np.ndarray,
    cam: CameraPose,
    axis_length_m: float = 0.04,
    scale: int = 4,
    truth: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Return ``image`` upscaled ``scale`` times with every hypothesis drawn as object axes.

    Hypotheses are thin lines, the robust pose thick; ``truth`` = (t_world, q_world) is drawn
    as a white outline triad. ``pose_set`` is in the world frame.
    """
    h, w = image.shape[:2]
    canvas = Image.fromarray(np.asarray(image, dtype=np.uint8)).resize(
        (w * scale, h * scale), Image.Resampling.NEAREST
    )
    draw = ImageDraw.Draw(canvas)

    def triad(t_world: np.ndarray, q_world: np.ndarray, width: int, colours=_AXIS_COLOURS) -> None:
        R = quat_to_matrix(np.asarray(q_world, dtype=np.float64))
        pts = np.vstack([t_world, t_world + axis_length_m * R.T]).astype(np.float64)
        p_cam = cam.world_to_cam(pts)
        if np.any(p_cam[:, 2] <= 1e-3):
            return
        uv = (project(K, p_cam) + 0.5) * scale
        for k in range(3):
            draw.line([tuple(uv[0]), tuple(uv[k + 1])], fill=colours[k], width=width)

    if truth is not None:
        triad(truth[0], truth[1], width=max(1, scale + 1), colours=((255, 255, 255),) * 3)
    if pose_set is not None:
        for t, q in zip(pose_set.translations_m, pose_set.hypotheses, strict=True):
            triad(np.asarray(t), np.asarray(q), width=1)
        triad(
            np.asarray(pose_set.translation_m),
            np.asarray(pose_set.rotation),
            width=max(2, scale - 1),
        )
    return np.asarray(canvas)
