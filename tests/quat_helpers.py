"""Quaternion helpers shared by the tests (w-x-y-z, unit norm; imported by name: pytest puts
the tests/ folder on sys.path for tests/conftest.py). The fixtures ``rng`` and ``q0`` are in
tests/conftest.py."""

from __future__ import annotations

import numpy as np

from ambigrasp.perception import rotations as R

__all__ = ["about_axis", "axis_quat", "noisy", "quat_z"]


def noisy(center: np.ndarray, n: int, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` quaternions ``(n, 4)`` scattered about ``center`` by left-multiplied small rotations."""
    return R.quat_multiply(R.quat_exp(rng.normal(scale=sigma_rad, size=(n, 3))), center)


def about_axis(axis: list[float], angles: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """``r(theta_i, axis) * q0`` for every angle: hypotheses differing about one axis."""
    return R.quat_multiply(R.axis_angle_to_quat(np.asarray(axis, float), np.asarray(angles)), q0)


def axis_quat(axis: np.ndarray | list[float], angle: float) -> np.ndarray:
    """``(4,)`` quaternion of a rotation by ``angle`` radians about ``axis`` (any non-zero
    length), written out here rather than taken from the library under test."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.concatenate(([np.cos(angle / 2)], np.sin(angle / 2) * axis))


def quat_z(angle_rad: float) -> np.ndarray:
    """``(4,)`` quaternion of a rotation by ``angle_rad`` about world z."""
    return np.array([np.cos(angle_rad / 2), 0.0, 0.0, np.sin(angle_rad / 2)])
