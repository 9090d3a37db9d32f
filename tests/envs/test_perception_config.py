"""One perception setting object for every env: validation, JSON round trip, gym.make with a
dict, the flat shorthands, and the checks made at construction."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest

import ambigrasp  # noqa: F401
from ambigrasp.envs.perception_modes import PerceptionConfig


def test_config_validates_and_round_trips() -> None:
    cfg = PerceptionConfig(mode="multi", mode_check="photometric", refine_pose=True)
    assert PerceptionConfig.from_value(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert PerceptionConfig.from_value("single") == PerceptionConfig(mode="single")
    with pytest.raises(ValueError, match=r"perception must be one of .*got 'telepathy'"):
        PerceptionConfig(mode="telepathy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"mode_check must be one of .*got 'edges'"):
        PerceptionConfig(mode="multi", mode_check="edges")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown perception settings \['shiny'\]"):
        PerceptionConfig.from_value({"mode": "multi", "shiny": True})
    with pytest.raises(ValueError, match="refine_pose must be True or False"):
        PerceptionConfig(refine_pose="yes")  # type: ignore[arg-type]


def test_shorthands_fill_the_config_and_clashes_are_named() -> None:
    cfg = PerceptionConfig.from_value({"mode": "multi"}).with_shorthands(
        mode_check="contour", checkpoint=None, refine_pose=None, support_plane=False
    )
    assert cfg == PerceptionConfig(mode="multi", mode_check="contour", support_plane=False)
    with pytest.raises(ValueError, match=r"\['mode_check'\] given both"):
        PerceptionConfig(mode="multi", mode_check="contour").with_shorthands(
            mode_check="photometric"
        )
    # The same value both ways is no clash.
    same = PerceptionConfig(mode="multi", mode_check="contour").with_shorthands(
        mode_check="contour"
    )
    assert same.mode_check == "contour"


def test_gym_make_takes_a_dict_and_checks_the_image_size() -> None:
    env = gym.make(
        "ambigrasp/Grasp-v0",
        object="cube",
        perception={"mode": "multi", "mode_check": "photometric", "support_plane": False},
    )
    try:
        inner = env.unwrapped
        assert inner.perception == "multi" and inner.support_plane is False
        assert inner._perceiver.mode_check == "photometric"
        assert inner._perceiver.estimator.config.ambiguity_test == "render"
        obs, info = env.reset(seed=0)
        assert info["perception"] == "multi" and obs["hypothesis_mask"].sum() == 30
    finally:
        env.close()
    with pytest.raises(ValueError, match="image_size=96 differs from the estimator's input"):
        gym.make("ambigrasp/Grasp-v0", object="cube", perception="multi", image_size=96)
