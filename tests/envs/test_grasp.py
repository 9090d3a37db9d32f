"""Grasp-v0 behaviour: actions, rewards, success, bad kwargs and ground truth."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ambigrasp  # noqa: F401
from ambigrasp.envs.grasp import GraspEnv, action_from_grasp, grasp_from_action
from ambigrasp.envs.objects import OBJECT_NAMES
from ambigrasp.envs.planner import Grasp
from ambigrasp.policies.scripted import ScriptedGraspPolicy


@pytest.fixture(scope="module")
def box_env():
    env = GraspEnv(object="box")
    yield env
    env.close()


def test_action_mapping_round_trip():
    anchor = np.array([0.01, -0.02, 0.03])
    g = Grasp(np.array([0.02, -0.03, 0.05]), 0.4, 0.05)
    a = action_from_grasp(g, anchor)
    g2 = grasp_from_action(a, anchor)
    np.testing.assert_allclose(g2.position_m, g.position_m, atol=1e-6)
    assert g2.yaw_rad == pytest.approx(0.4, abs=1e-6)


def test_action_extremes_documented():
    g = grasp_from_action(np.array([1.0, -1.0, 1.0, -1.0]), np.zeros(3))
    np.testing.assert_allclose(g.position_m, [0.03, -0.03, 0.014], atol=1e-9)
    assert g.yaw_rad == pytest.approx(np.pi / 2)
    assert grasp_from_action(np.array([0, 0, 0, 1.0]), np.zeros(3)).position_m[2] == pytest.approx(
        0.10
    )


def test_scripted_grasp_lifts_box_and_wrong_yaw_fails(box_env):
    policy = ScriptedGraspPolicy(box_env.class_names)
    wins = wrong = 0
    for seed in range(6):
        obs, _ = box_env.reset(seed=seed)
        a = policy.predict(obs)
        _, r, term, trunc, info = box_env.step(a)
        wins += info["is_success"]
        assert term and not trunc
        assert r == float(info["is_success"])
        assert info["reward_success"] + info["reward_lift"] + info["reward_grasp"] == r
        obs, _ = box_env.reset(seed=seed)
        a = policy.predict(obs)
        a[2] = a[2] + 1.0 if a[2] < 0 else a[2] - 1.0  # turn the jaw by 90 degrees
        _, _, _, _, info = box_env.step(a)
        wrong += info["is_success"]
        if info["is_success"]:
            assert info["lift_height_m"] >= 0.10
    assert wins == 6
    assert wrong <= 1


def test_dense_reward_terms_sum():
    env = GraspEnv(object="cube", reward_type="dense")
    try:
        obs, _ = env.reset(seed=0)
        _, r, _, _, info = env.step(ScriptedGraspPolicy(env.class_names).predict(obs))
        terms = [v for k, v in info.items() if k.startswith("reward_")]
        assert sum(terms) == pytest.approx(r)
        assert r == pytest.approx(1.0 + 0.5 + 0.25)  # success, full lift, both pads
    finally:
        env.close()


def test_max_attempts_reperceives_after_a_miss():
    env = GraspEnv(object="box", max_attempts=2)
    try:
        env.reset(seed=5)
        _, _, term, _, info = env.step(np.array([1.0, 1.0, 0.0, 1.0], np.float32))  # far off
        assert not info["is_success"] and not term and info["attempt"] == 1
        _, _, term, _, info = env.step(np.array([1.0, 1.0, 0.0, 1.0], np.float32))
        assert term and info["attempt"] == 2
    finally:
        env.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"object": "banana"}, r"unknown object 'banana'.*cube"),
        (
            {"perception": "psychic"},
            r"perception must be one of \['oracle', 'single', 'multi'\], got 'psychic'",
        ),
        ({"image_size": 7}, r"image_size must be an int in \[64, 256\] px, got 7"),
        ({"action_frame": "moon"}, r"action_frame must be one of .*got 'moon'"),
        ({"reward_type": "lots"}, r"reward_type must be one of \['sparse', 'dense'\], got 'lots'"),
        ({"max_attempts": 0}, r"max_attempts must be an int >= 1, got 0"),
        ({"render_mode": "human"}, r"render_mode must be one of .*got 'human'"),
    ],
)
def test_bad_kwargs_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GraspEnv(**kwargs)


def test_bad_actions(box_env):
    box_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(4,\), got \(3,\)"):
        box_env.step(np.zeros(3))
    with pytest.raises(ValueError, match="action must be finite"):
        box_env.step(np.array([0.0, np.nan, 0.0, 0.0]))


def test_out_of_range_actions_are_clipped(box_env):
    box_env.reset(seed=1)
    _, _, _, _, info = box_env.step(np.array([5.0, -5.0, 0.0, 9.0]))
    anchor = box_env.perceived_position()
    np.testing.assert_allclose(info["grasp_position_m"][:2], anchor[:2] + [0.03, -0.03], atol=1e-9)
    assert info["grasp_position_m"][2] == pytest.approx(0.10)


def test_oracle_observation_is_the_true_pose(box_env):
    obs, info = box_env.reset(seed=2)
    np.testing.assert_allclose(obs["pose"][:3], info["object_position_m"], atol=1e-5)
    q = info["object_quat_wxyz"] * np.sign(info["object_quat_wxyz"][0])
    np.testing.assert_allclose(obs["pose"][3:], q, atol=1e-5)
    assert obs["hypothesis_mask"].sum() == 1
    assert obs["object_class"][OBJECT_NAMES.index("box")] == 1
    assert info["rot_err_deg"] == pytest.approx(0.0, abs=1e-3)


def test_rgb_array_render():
    env = GraspEnv(object="cup", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
        assert frame.std() > 5  # a real picture, not a blank buffer
    finally:
        env.close()


def test_gym_make_with_module_prefix():
    env = gym.make("ambigrasp:ambigrasp/Grasp-v0", object="cube")
    try:
        obs, _ = env.reset(seed=0)
        assert obs["pose"].shape == (7,)
    finally:
        env.close()
