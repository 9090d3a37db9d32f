"""Faults: physics divergence is caught, flagged and never yields non-finite observations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import ambigrasp  # noqa: F401


def _finite(obs) -> bool:
    if isinstance(obs, dict):
        return all(np.all(np.isfinite(v)) for v in obs.values())
    return bool(np.all(np.isfinite(obs)))


def _poison(env: gym.Env) -> None:
    """Make the next physics step diverge (NaN velocities, as an exploding contact would)."""
    env.unwrapped.scene.data.qvel[:] = np.nan


def test_grasp_divergence_truncates_with_flag():
    env = gym.make("ambigrasp/Grasp-v0", object="box")
    try:
        env.reset(seed=0)
        _poison(env)
        obs2, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        assert truncated and not terminated
        assert info["physics_diverged"] and not info["is_success"] and reward == 0.0
        assert _finite(obs2)
        # The next episode is healthy again.
        env.reset(seed=1)
        _, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        assert terminated and not truncated and not info["physics_diverged"]
    finally:
        env.close()


def test_lift_divergence_truncates_with_flag():
    env = gym.make("ambigrasp/Lift-v0", object="cube")
    try:
        env.reset(seed=0)
        _poison(env)
        obs, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert truncated and not terminated and info["physics_diverged"]
        assert _finite(obs)
    finally:
        env.close()
