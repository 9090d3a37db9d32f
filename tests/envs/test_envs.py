"""Registry-derived environment tests (Gymnasium style): every ``ambigrasp/*`` id."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ambigrasp

IDS = [i for i in gym.registry if i.startswith("ambigrasp/")]
# The feature tasks of ActiveGrasp-v0 take only objects with a feature; its "lift" takes all.
ANY_OBJECT = {"ambigrasp/ActiveGrasp-v0": {"task": "lift"}}


def _make(env_id: str, **kwargs):
    return gym.make(env_id, **{**ANY_OBJECT.get(env_id, {}), **kwargs})


def test_registry_holds_the_central_list():
    assert set(IDS) == set(ambigrasp.ENV_IDS)
    assert "ambigrasp/Grasp-v0" in IDS


@pytest.mark.parametrize("env_id", IDS)
def test_registered_kwargs_are_json_serialisable(env_id):
    spec = gym.spec(env_id)
    assert json.loads(json.dumps(spec.kwargs)) == spec.kwargs


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = _make(env_id, object="box")
    try:
        gym_check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id):
    env = _make(env_id, object="cube")
    try:
        sb3_check_env(env.unwrapped, warn=True)
    finally:
        env.close()


def _rollout(env: gym.Env, seed: int, steps: int) -> list:
    out = []
    obs, info = env.reset(seed=seed)
    out.append((obs, info))
    rng = np.random.default_rng(123)
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, size=env.action_space.shape))
        out.append((obs, r, info.get("lift_height_m")))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs, info))
    return out


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_rollout(env_id):
    e1, e2 = gym.make(env_id), gym.make(env_id)
    try:
        _assert_same(_rollout(e1, 7, 6), _rollout(e2, 7, 6))
    finally:
        e1.close()
        e2.close()


@pytest.mark.parametrize("env_id", IDS)
def test_different_seeds_differ(env_id):
    env = _make(env_id, object="box")
    try:
        a, _ = env.reset(seed=1)
        b, _ = env.reset(seed=2)
        flat = gym.spaces.flatten
        assert not np.allclose(flat(env.observation_space, a), flat(env.observation_space, b))
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip(env_id):
    env = _make(env_id, object="cylinder")
    try:
        env.reset(seed=3)
        clone = pickle.loads(pickle.dumps(env))
        o1, _ = env.reset(seed=4)
        o2, _ = clone.reset(seed=4)
        _assert_same(o1, o2)
        clone.close()
    finally:
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_observations_in_space_and_not_shared(env_id):
    env = _make(env_id, object="cup")
    try:
        o1, _ = env.reset(seed=0)
        assert env.observation_space.contains(o1)
        o2, _ = env.reset(seed=1)
        for k in o1:
            assert not np.shares_memory(o1[k], o2[k]), k
    finally:
        env.close()
