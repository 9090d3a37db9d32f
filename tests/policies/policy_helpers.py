"""Shared helpers of the policy tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

import numpy as np


def quat_z(angle_rad: float) -> np.ndarray:
    """w-x-y-z quaternion of a rotation by ``angle_rad`` about world z."""
    return np.array([np.cos(angle_rad / 2), 0.0, 0.0, np.sin(angle_rad / 2)])
