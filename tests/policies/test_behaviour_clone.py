"""Behaviour cloning onto actions that wrap (a grasp yaw, the orient turn)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from ambigrasp.envs.grasp import (
    grasp_from_action,
    grasp_from_object_action,
    periodic_action_dims,
)
from ambigrasp.envs.planner import wrap_half_turn
from ambigrasp.policies.train import (
    behaviour_clone,
    clone_periodic_dims,
    env_periodic_action_dims,
)


class _DictEnv(gym.Env):
    """One step, observation ``{"x": (1,)}``, action (2,); only its spaces are used."""

    observation_space = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)})
    action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    periodic_action_dims = (0,)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return {"x": np.zeros(1, np.float32)}, {}

    def step(self, action):
        return {"x": np.zeros(1, np.float32)}, 0.0, True, False, {}


def _demos(n: int = 256) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Entry 0 sits at the wrap: +-0.97 at random, the same yaw; entry 1 is x / 2."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32)
    a0 = rng.choice([-0.97, 0.97], n).astype(np.float32)
    return {"x": x}, np.stack([a0, x[:, 0] / 2.0], axis=1)


def _model() -> PPO:
    venv = DummyVecEnv([_DictEnv])
    return PPO("MultiInputPolicy", venv, n_steps=16, batch_size=16, seed=0, device="cpu")


def _wrapped(d: np.ndarray) -> np.ndarray:
    return (d + 1.0) % 2.0 - 1.0


@pytest.mark.parametrize("periodic", [(), (0,)])
def test_a_wrapping_entry_is_fitted_around_the_circle(periodic):
    obs, actions = _demos()
    model = _model()
    bc = behaviour_clone(model, obs, actions, 1, epochs=300, seed=0, periodic_dims=periodic)
    mean, _ = model.predict(obs, deterministic=True)  # clipped to the box, as the env clips
    err = np.abs(_wrapped(mean[:, 0] - actions[:, 0]))
    if periodic:
        # Every demonstration is the same yaw: the fit lands on it (either edge of the box).
        assert np.median(err) < 0.1
        assert bc["std"][0] < 0.2
    else:
        # Least squares learns the mean of +-0.97: a grasp a quarter turn off.
        assert np.median(err) > 0.7
    # The ordinary entry is fitted either way.
    assert np.median(np.abs(mean[:, 1] - actions[:, 1])) < 0.05


def test_bad_periodic_dims_are_named():
    obs, actions = _demos(8)
    with pytest.raises(ValueError, match=r"periodic_dims must lie in \[0, 2\), got \[5\]"):
        behaviour_clone(_model(), obs, actions, 1, epochs=1, periodic_dims=[5])


def test_env_periodic_action_dims_reads_the_env():
    venv = DummyVecEnv([_DictEnv])
    assert env_periodic_action_dims(venv) == (0,)
    # The clone fits them around the circle in the object frame only (its docstring says why).
    assert clone_periodic_dims(venv, "object") == (0,)
    assert clone_periodic_dims(venv, "world") == ()


def test_the_grasp_yaw_entry_wraps_in_both_frames():
    """a and a -+ 2 (clipped to the box's edge) are the same grasp: the entry really wraps."""
    assert periodic_action_dims("world") == (2,)
    assert periodic_action_dims("object") == (1,)
    with pytest.raises(ValueError, match="action_frame"):
        periodic_action_dims("camera")
    anchor = np.array([0.1, -0.05, 0.02])
    lo = grasp_from_action(np.array([0.2, -0.3, -0.999, 0.1]), anchor)
    hi = grasp_from_action(np.array([0.2, -0.3, 0.999, 0.1]), anchor)
    assert abs(float(wrap_half_turn(lo.yaw_rad - hi.yaw_rad))) < 0.01
    np.testing.assert_allclose(lo.position_m, hi.position_m)
    q = np.array([np.cos(0.35), 0.0, 0.0, np.sin(0.35)])  # turned 40 deg about z
    frames = np.concatenate([anchor, q])[None]
    lo = grasp_from_object_action(np.array([0.0, -0.999, 0.4, -0.2, 0.3]), frames)
    hi = grasp_from_object_action(np.array([0.0, 0.999, 0.4, -0.2, 0.3]), frames)
    assert abs(float(wrap_half_turn(lo.yaw_rad - hi.yaw_rad))) < 0.01
    np.testing.assert_allclose(lo.position_m, hi.position_m)
    # The entry next to it does not wrap: the offset moves the grasp.
    far = grasp_from_object_action(np.array([0.0, 0.999, -0.4, -0.2, 0.3]), frames)
    assert np.linalg.norm(far.position_m - hi.position_m) > 0.01


@pytest.mark.parametrize(("frame", "dims"), [("object", (3, 7)), ("world", (4, 6))])
def test_active_grasp_declares_its_yaw_and_turn(frame, dims):
    env = gym.make(
        "ambigrasp/ActiveGrasp-v0",
        object="asym_bracket",
        task="orient",
        perception="oracle",
        action_frame=frame,
    )
    try:
        assert env.unwrapped.periodic_action_dims == dims
        assert env.action_space.shape == (max(dims) + 1,)
    finally:
        env.close()
