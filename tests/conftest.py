"""Shared test configuration: headless rendering and one-thread numerics for stable timings."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
