"""Shared test configuration: headless rendering and one-thread numerics for stable timings;
the quaternion fixtures the rotation tests share (helpers: tests/quat_helpers.py)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

from ambigrasp.perception import rotations as R


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed generator, fresh for every test."""
    return np.random.default_rng(12345)


@pytest.fixture
def q0() -> np.ndarray:
    """A generic orientation (no axis aligned with the frame's)."""
    return R.axis_angle_to_quat(np.array([0.3, -0.5, 0.8]), 1.1)
