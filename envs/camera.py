"""Camera conventions: the one place where MuJoCo's camera frame meets OpenCV's.

MuJoCo cameras look down their local -z axis with +y up; perception works in the OpenCV
camera frame (x right, y down, z forward). The two differ by a 180 degree turn about x:
``R_world_cv = R_world_mj @ diag(1, -1, -1)``.

Pixel convention (OpenCV): integer pixel coordinates address pixel centres, so the image
spans [-0.5, W - 0.5]; MuJoCo's symmetric frustum puts the optical axis at the image
centre, i.e. at ``((W - 1) / 2, (H - 1) / 2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Return the 3x3 OpenCV intrinsic matrix of a MuJoCo camera with vertical FOV ``fovy_deg``.

    MuJoCo renders square pixels, so fx = fy = (H / 2) / tan(fovy / 2).
    """
    if not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg!r}")
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array(
        [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


@dataclass(frozen=True)
class CameraPose:
    """Pose of an OpenCV camera in the world: ``x_world = R_world_cam @ x_cam + t_world_cam``."""

    R_world_cam: np.ndarray  # (3, 3)
    t_world_cam: np.ndarray  # (3,) metres

    @classmethod
    def from_mujoco(cls, cam_xmat: np.ndarray, cam_xpos: np.ndarray) -> CameraPose:
        """Build from ``data.cam_xmat`` (flattened 3x3) and ``data.cam_xpos`` of a MuJoCo camera."""
        R_mj = np.asarray(cam_xmat, dtype=np.float64).reshape(3, 3)
        return cls(R_mj @ _MJ_TO_CV, np.asarray(cam_xpos, dtype=np.float64).copy())

    @property
    def T_world_cam(self) -> np.ndarray:
        """4x4 homogeneous transform camera (OpenCV) -> world."""
        T = np.eye(4)
        T[:3, :3] = self.R_world_cam
        T[:3, 3] = self.t_world_cam
        return T

    @property
    def T_cam_world(self) -> np.ndarray:
        """4x4 homogeneous transform world -> camera (OpenCV)."""
        T = np.eye(4)
        T[:3, :3] = self.R_world_cam.T
        T[:3, 3] = -self.R_world_cam.T @ self.t_world_cam
        return T

    def world_to_cam(self, p_world: np.ndarray) -> np.ndarray:
        """Map points (..., 3) from the world to the camera frame."""
        return (np.asarray(p_world) - self.t_world_cam) @ self.R_world_cam


def project(K: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """Project camera-frame points (..., 3), z > 0, to pixels (..., 2)."""
    p = np.asarray(p_cam, dtype=np.float64)
    uvw = p @ np.asarray(K, dtype=np.float64).T
    return uvw[..., :2] / uvw[..., 2:3]
