"""Constructor kwargs along the env class chain: a subclass declares only its own and forwards
the rest, the accepted set is checked before any constructor runs, and pickling re-runs the
constructor with every kwarg (defaults filled in)."""

from __future__ import annotations

import inspect
import pickle
from typing import Any

import gymnasium as gym
import pytest

from ambigrasp import ENV_IDS
from ambigrasp.envs.active import ActiveGraspEnv
from ambigrasp.envs.base import PerceivedObjectEnv
from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.lift import LiftEnv

_BASE = set(inspect.signature(PerceivedObjectEnv.__init__).parameters) - {"self"}


def test_every_env_accepts_the_base_kwargs_without_redeclaring_them() -> None:
    assert {"object", "perception", "image_size", "refine_pose"} <= _BASE
    for cls in (GraspEnv, LiftEnv, ActiveGraspEnv):
        own = set(inspect.signature(cls.__init__).parameters) - {"self", "kwargs"}
        # ActiveGraspEnv re-declares ``object`` only to change its default (the task's objects).
        assert own & _BASE <= {"object"}, cls.__name__
        assert _BASE <= set(cls.init_kwarg_defaults()), cls.__name__
    assert GraspEnv.init_kwarg_defaults()["object"] == "random"
    assert ActiveGraspEnv.init_kwarg_defaults()["object"] is None
    assert "max_attempts" not in ActiveGraspEnv.init_kwarg_defaults()
    assert LiftEnv.init_kwarg_defaults()["perception_interval"] == 0


def test_a_new_subclass_gets_the_base_kwargs_by_forwarding() -> None:
    class Patient(GraspEnv):
        def __init__(self, *, patience: int = 3, **kwargs: Any):
            super().__init__(**kwargs)
            self.patience = patience

    env = Patient(object="cube", patience=5, image_size=64)
    try:
        assert env.patience == 5 and env.image_size == 64 and env.max_attempts == 1
        state = env.__getstate__()["kwargs"]
        assert state["patience"] == 5 and state["object"] == "cube"
        assert state["action_frame"] == "world" and state["reward_type"] == "sparse"
    finally:
        env.close()


@pytest.mark.parametrize(
    ("cls", "kwargs", "bad"),
    [
        (GraspEnv, {"bogus": 1}, "bogus"),
        (LiftEnv, {"action_frame": "world"}, "action_frame"),
        (ActiveGraspEnv, {"max_attempts": 2}, "max_attempts"),
    ],
)
def test_unknown_kwargs_are_named_with_the_allowed_ones(cls: type, kwargs: dict, bad: str) -> None:
    with pytest.raises(
        TypeError, match=rf"{cls.__name__}\(\) got an unexpected keyword argument '{bad}'; "
    ) as err:
        cls(**kwargs)
    assert "allowed: [" in str(err.value) and "'image_size'" in str(err.value)


def test_positional_arguments_are_refused() -> None:
    with pytest.raises(TypeError, match=r"GraspEnv\(\) takes keyword arguments only"):
        GraspEnv("cube")  # type: ignore[misc]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gym_make_kwargs_reach_the_env_and_survive_pickling(env_id: str) -> None:
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        gym.make(env_id, bogus=1)
    env = gym.make(env_id, image_size=96, reward_type="dense")
    try:
        u = env.unwrapped
        assert isinstance(u, PerceivedObjectEnv)
        state = u.__getstate__()["kwargs"]
        assert set(state) == set(type(u).init_kwarg_defaults())
        assert state["image_size"] == 96 and state["reward_type"] == "dense"
        clone = pickle.loads(pickle.dumps(u))
        try:
            assert clone.image_size == 96 and clone.reward_type == "dense"
            assert clone.__getstate__()["kwargs"] == state
        finally:
            clone.close()
    finally:
        env.close()


def test_the_class_signature_lists_the_whole_chain() -> None:
    """What callers that inspect the constructor see (policies.train.env_kwargs drops the
    fields an env does not take): every accepted kwarg, keyword-only, and no ``**kwargs``."""
    for cls in (PerceivedObjectEnv, GraspEnv, LiftEnv, ActiveGraspEnv):
        params = inspect.signature(cls).parameters
        assert set(params) == set(cls.init_kwarg_defaults()), cls.__name__
        assert all(p.kind is p.KEYWORD_ONLY for p in params.values()), cls.__name__
        assert {k: p.default for k, p in params.items()} == cls.init_kwarg_defaults()
    lift = inspect.signature(LiftEnv).parameters
    assert "action_frame" not in lift and lift["perception_interval"].default == 0
    assert "max_attempts" not in inspect.signature(ActiveGraspEnv).parameters
