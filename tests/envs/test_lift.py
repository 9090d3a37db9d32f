"""Lift-v0 behaviour: spaces, action mapping, goal rewards, success, bad kwargs, perception."""

from __future__ import annotations

import dataclasses
import re

import gymnasium as gym
import numpy as np
import pytest

import ambigrasp  # noqa: F401
from ambigrasp.envs import lift
from ambigrasp.envs.lift import (
    AXES_KEY,
    DISTANCE_THRESHOLD_M,
    GOAL_HEIGHT_M,
    OBSERVATION_DIM,
    OBSERVATION_LAYOUT,
    LiftEnv,
    hand_frame_axes_features,
    split_observation,
)
from ambigrasp.envs.objects import OBJECT_NAMES
from ambigrasp.policies.scripted import scripted_lift_action


@pytest.fixture(scope="module")
def box_env():
    env = LiftEnv(object="box")
    yield env
    env.close()


def _episode(env: gym.Env, seed: int, policy) -> tuple[dict, list[bool], list[bool]]:
    obs, _ = env.reset(seed=seed)
    terms, truncs = [], []
    while True:
        obs, _, term, trunc, info = env.step(policy(obs))
        terms.append(term)
        truncs.append(trunc)
        if term or trunc:
            return info, terms, truncs


@pytest.mark.parametrize("obj", ["cube", "box"])
def test_scripted_controller_lifts_and_episode_truncates(obj):
    env = gym.make("ambigrasp/Lift-v0", object=obj)
    try:
        wins = 0
        for seed in range(5):
            info, terms, truncs = _episode(env, seed, scripted_lift_action)
            assert len(truncs) == lift.EPISODE_STEPS and truncs[-1] and not any(terms)
            wins += info["is_success"]
            if info["is_success"]:
                assert info["lift_height_m"] >= 0.10
                assert info["both_pads_contact"]
                assert info["distance_m"] < DISTANCE_THRESHOLD_M
        assert wins >= 4
    finally:
        env.close()


def test_old_controller_spelling_still_works_and_warns():
    with pytest.warns(
        DeprecationWarning, match=r"use ambigrasp\.policies\.scripted\.scripted_lift_action"
    ):
        old = lift.scripted_lift_action
    assert old is scripted_lift_action
    with pytest.warns(DeprecationWarning, match="scripted_lift_action is deprecated"):
        from ambigrasp.envs.lift import scripted_lift_action as imported
    assert imported is scripted_lift_action
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = lift.nope


def test_random_actions_rarely_succeed():
    env = gym.make("ambigrasp/Lift-v0", object="box")
    rng = np.random.default_rng(0)
    try:
        wins = sum(
            _episode(env, seed, lambda _: rng.uniform(-1, 1, 5).astype(np.float32))[0]["is_success"]
            for seed in range(6)
        )
        assert wins <= 1
    finally:
        env.close()


def test_spaces_and_layout_match_the_docstring(box_env):
    space = box_env.observation_space
    assert set(space.spaces) == {"observation", "achieved_goal", "desired_goal", AXES_KEY}
    assert space["observation"].shape == (OBSERVATION_DIM,) == (72,)
    assert space[AXES_KEY].shape == (6,) and f"``{AXES_KEY}`` (6,)" in lift.__doc__
    assert space["achieved_goal"].shape == space["desired_goal"].shape == (3,)
    assert box_env.action_space.shape == (5,)
    doc = lift.__doc__
    assert f"``observation`` ({OBSERVATION_DIM},)" in doc
    for name, size in OBSERVATION_LAYOUT:
        assert re.search(rf"{name} \({size}\)", doc), name
    assert sum(v.shape[-1] for v in split_observation(np.zeros(72)).values()) == 72


def test_oracle_observation_goals_and_start(box_env):
    obs, info = box_env.reset(seed=2)
    o = split_observation(obs["observation"])
    true_t = info["object_position_m"]
    np.testing.assert_allclose(obs["achieved_goal"], true_t, atol=1e-6)
    np.testing.assert_allclose(o["pose"][:3], true_t, atol=1e-5)
    np.testing.assert_allclose(
        obs["desired_goal"], [true_t[0], true_t[1], GOAL_HEIGHT_M], atol=1e-6
    )
    assert o["object_class"][OBJECT_NAMES.index("box")] == 1
    assert o["tcp_position_m"][2] == pytest.approx(lift.START_TCP_HEIGHT_M, abs=1e-6)
    assert o["finger_opening_m"][0] == pytest.approx(0.08, abs=1e-6)
    np.testing.assert_allclose(
        o["object_rel_tcp_m"], o["pose"][:3] - o["tcp_position_m"], atol=1e-6
    )
    assert not info["is_success"] and info["distance_m"] > 0.1


def test_goal_curriculum_draws_goals_and_leaves_the_registered_task_alone(box_env):
    # The defaults draw nothing: same seed, same episode as before the curriculum existed.
    env = LiftEnv(object="box", goal_height_m=(0.04, 0.12), goal_xy_range_m=0.05)
    fixed = LiftEnv(object="box", goal_height_m=GOAL_HEIGHT_M, goal_xy_range_m=0.0)
    try:
        heights, offsets = [], []
        for seed in range(40):
            obs, info = env.reset(seed=seed)
            ref, _ = box_env.reset(seed=seed)
            same, _ = fixed.reset(seed=seed)
            np.testing.assert_array_equal(same["desired_goal"], ref["desired_goal"])
            np.testing.assert_array_equal(same["observation"], ref["observation"])
            # The object is placed as in the registered task; only the goal moves.
            np.testing.assert_allclose(obs["achieved_goal"], ref["achieved_goal"], atol=1e-7)
            heights.append(obs["desired_goal"][2])
            offsets.append(obs["desired_goal"][:2] - info["object_position_m"][:2])
        heights, offsets = np.array(heights), np.array(offsets)
        assert heights.min() >= 0.04 - 1e-6 and heights.max() <= 0.12 + 1e-6
        assert heights.std() > 0.015  # drawn, not fixed (uniform on 8 cm: std 2.3 cm)
        assert np.abs(offsets).max() <= 0.05 + 1e-5 and np.abs(offsets).std() > 0.01
        # The reward and success follow the drawn goal.
        obs, _ = env.reset(seed=3)
        d = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        assert env.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}) == -(d >= 0.02)
    finally:
        env.close()
        fixed.close()


@pytest.mark.parametrize("obj", ["box", "cup"])
def test_in_hand_start_holds_the_object_and_a_lift_reaches_the_goal(obj, box_env):
    env = LiftEnv(object=obj, in_hand_start_prob=1.0)
    try:
        obs, info = env.reset(seed=5)
        assert info["start"] == "in_hand"
        assert info["both_pads_contact"]
        o = split_observation(obs["observation"])
        assert o["finger_opening_m"][0] < 0.075  # closed on the object, not fully open
        # Still on the table: the start is not a success.
        assert info["lift_height_m"] == pytest.approx(0.0, abs=0.01) and not info["is_success"]
        # Carrying it straight up (closed jaw) reaches the 18 cm goal.
        for _ in range(30):
            obs, _, _, _, info = env.step(np.array([0, 0, 0.5, 0, 1], dtype=np.float32))
            if info["is_success"]:
                break
        assert info["is_success"] and info["lift_height_m"] > 0.1
    finally:
        env.close()
    # The default draws nothing: the hover start of the registered task.
    _, info = box_env.reset(seed=5)
    assert info["start"] == "hover" and not info["both_pads_contact"]


def test_pregrasp_start_puts_the_open_hand_over_the_grasp():
    env = LiftEnv(object="box", in_hand_start_prob=0.3, pregrasp_start_prob=0.5)
    try:
        starts, heights = [], []
        for seed in range(40):
            obs, info = env.reset(seed=seed)
            starts.append(info["start"])
            o = split_observation(obs["observation"])
            if info["start"] == "pregrasp":
                assert o["finger_opening_m"][0] == pytest.approx(0.08, abs=1e-6)
                heights.append(o["tcp_position_m"][2] - info["object_position_m"][2])
        counts = {k: starts.count(k) for k in ("hover", "pregrasp", "in_hand")}
        assert all(3 <= counts[k] for k in counts), counts  # drawn 20% / 50% / 30% of 40
        assert max(heights) < 0.12 and min(heights) > -0.05  # around the box, not hovering 16 cm
    finally:
        env.close()


def test_a_turned_pregrasp_start_asks_for_the_turn_to_the_grasp():
    kwargs = {"object": "box", "pregrasp_start_prob": 1.0}
    aligned, turned = LiftEnv(**kwargs), LiftEnv(**kwargs, pregrasp_yaw_offset_rad=0.6)
    try:
        offsets = []
        for seed in range(12):
            obs_a, info_a = aligned.reset(seed=seed)
            obs_t, info_t = turned.reset(seed=seed)
            assert info_a["start"] == info_t["start"] == "pregrasp"
            o_a, o_t = (
                split_observation(obs_a["observation"]),
                split_observation(obs_t["observation"]),
            )
            # The same scene and hand position; only the yaw differs, by at most 0.6 rad.
            np.testing.assert_allclose(info_a["object_position_m"], info_t["object_position_m"])
            np.testing.assert_allclose(o_a["tcp_position_m"], o_t["tcp_position_m"], atol=2e-3)
            d = np.arctan2(*o_t["yaw_sin_cos"]) - np.arctan2(*o_a["yaw_sin_cos"])
            offsets.append(float((d + np.pi / 2) % np.pi - np.pi / 2))
        assert max(abs(o) for o in offsets) <= 0.6 + 0.02
        assert np.std(offsets) > 0.15  # drawn, not a constant turn
    finally:
        aligned.close()
        turned.close()
    for bad in (-0.1, 2.0, True, "0.3"):
        with pytest.raises(
            ValueError, match=r"pregrasp_yaw_offset_rad must be a number in \[0, pi/2\]"
        ):
            LiftEnv(object="box", pregrasp_yaw_offset_rad=bad)


def test_action_mapping(box_env):
    box_env.reset(seed=0)
    o0 = split_observation(box_env._observation()["observation"])
    yaw0 = np.arctan2(*o0["yaw_sin_cos"])
    for _ in range(3):
        obs, *_ = box_env.step(np.array([1.0, 0.0, 0.0, 1.0, 1.0]))
    o = split_observation(obs["observation"])
    # 3 steps of +2 cm in x and +0.2 rad of yaw (the hand lags its last target a little), closing.
    assert o["tcp_position_m"][0] - o0["tcp_position_m"][0] == pytest.approx(0.06, abs=0.006)
    assert abs(o["tcp_position_m"][1] - o0["tcp_position_m"][1]) < 0.002
    assert np.arctan2(*o["yaw_sin_cos"]) - yaw0 == pytest.approx(0.6, abs=0.08)
    assert o["finger_opening_m"][0] < 0.02
    for _ in range(20):
        obs, *_ = box_env.step(np.array([0.0, 0.0, 0.0, 1.0, -1.0]))
    o = split_observation(obs["observation"])
    assert np.arctan2(*o["yaw_sin_cos"]) == pytest.approx(np.pi / 2, abs=0.01)  # yaw limit
    assert o["finger_opening_m"][0] == pytest.approx(0.08, abs=0.002)
    for _ in range(12):
        obs, *_ = box_env.step(np.array([0.0, 0.0, -1.0, 0.0, -1.0]))
    # The target never goes below the planner's lowest tool-centre height.
    assert split_observation(obs["observation"])["tcp_position_m"][2] > 0.010


def test_out_of_range_actions_are_clipped():
    e1, e2 = LiftEnv(object="cube"), LiftEnv(object="cube")
    try:
        e1.reset(seed=4)
        e2.reset(seed=4)
        a = np.array([0.3, -0.7, 0.5, -0.2, 0.1])
        big = np.array([5.0, -5.0, 0.5, -9.0, 3.0])
        for _ in range(3):
            o1, *_ = e1.step(np.clip(big, -1, 1))
            o2, *_ = e2.step(big)
        np.testing.assert_array_equal(o1["observation"], o2["observation"])
        o3, *_ = e1.step(a)
        o4, *_ = e2.step(a)
        np.testing.assert_array_equal(o3["observation"], o4["observation"])
    finally:
        e1.close()
        e2.close()


def test_bad_actions(box_env):
    box_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(5,\), got \(4,\)"):
        box_env.step(np.zeros(4))
    with pytest.raises(ValueError, match="action must be finite"):
        box_env.step(np.array([0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="action must be finite"):
        box_env.step(np.array([0.0, 0.0, np.inf, 0.0, 0.0]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"object": "banana"}, r"unknown object 'banana'.*cube"),
        ({"perception": "psychic"}, r"perception must be one of \['oracle', 'single', 'multi'\]"),
        ({"image_size": 7}, r"image_size must be an int in \[64, 256\] px, got 7"),
        ({"reward_type": "lots"}, r"reward_type must be one of \['sparse', 'dense'\], got 'lots'"),
        ({"perception_interval": -1}, r"perception_interval must be an int >= 0.*got -1"),
        ({"perception_interval": 1.5}, r"perception_interval must be an int >= 0.*got 1.5"),
        ({"render_mode": "human"}, r"render_mode must be one of .*got 'human'"),
        ({"goal_height_m": (0.2, 0.1)}, r"goal_height_m must be .*low <= high.*got \(0.2, 0.1\)"),
        ({"goal_height_m": -0.1}, r"goal_height_m must be .*got -0.1"),
        ({"goal_height_m": "high"}, r"goal_height_m must be .*got 'high'"),
        ({"goal_xy_range_m": 0.5}, r"goal_xy_range_m must be a number in \[0, 0.2\] m, got 0.5"),
        (
            {"in_hand_start_prob": 1.5},
            r"in_hand_start_prob must be a probability in \[0, 1\], got 1.5",
        ),
        ({"hand_frame_axes": 1}, r"hand_frame_axes must be True or False, got 1"),
    ],
)
def test_bad_kwargs_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LiftEnv(**kwargs)


@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_compute_reward_vectorised_and_terms_sum(reward_type):
    env = LiftEnv(object="cube", reward_type=reward_type)
    try:
        obs, _ = env.reset(seed=0)
        infos = []
        for _ in range(lift.EPISODE_STEPS):
            obs, r, _, _, info = env.step(scripted_lift_action(obs))
            assert r == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            assert info["reward_success"] + info["reward_distance"] == r
            infos.append(info)
        assert info["is_success"]
        if reward_type == "sparse":
            assert r == 0.0 and infos[0]["reward_success"] == -1.0
        else:
            assert r == pytest.approx(-info["distance_m"]) and r > -DISTANCE_THRESHOLD_M
        goal = obs["desired_goal"]
        achieved = goal + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.019], [0.03, 0.0, 0.0]])
        desired = np.tile(goal, (3, 1))
        rewards = env.compute_reward(achieved, desired, infos[:3])
        assert rewards.shape == (3,)
        if reward_type == "sparse":
            np.testing.assert_allclose(rewards, [0.0, 0.0, -1.0])
        else:
            np.testing.assert_allclose(rewards, [0.0, -0.019, -0.03], atol=1e-6)
        batch = env.compute_reward(achieved[None].repeat(2, 0), desired[None].repeat(2, 0), None)
        assert batch.shape == (2, 3)
    finally:
        env.close()


def test_perception_interval_refreshes_the_perceived_pose():
    for interval, follows in ((0, False), (5, True)):
        env = LiftEnv(object="cube", perception_interval=interval, ground_truth=False)
        try:
            obs, _ = env.reset(seed=1)
            rest_z = split_observation(obs["observation"])["pose"][2]
            for _ in range(lift.EPISODE_STEPS):
                obs, _, _, _, info = env.step(scripted_lift_action(obs))
            assert info["is_success"]
            seen_z = split_observation(obs["observation"])["pose"][2]
            if follows:
                assert seen_z == pytest.approx(obs["achieved_goal"][2], abs=1e-5)
            else:
                assert seen_z == rest_z and obs["achieved_goal"][2] - rest_z > 0.1
        finally:
            env.close()


class _ShiftedPerceiver:
    """A stand-in estimator: the true pose shifted by 3 cm in x (no checkpoint needed)."""

    def __init__(self, env: LiftEnv):
        self.env = env
        self.shift = np.array([0.03, 0.0, 0.0])

    def perceive(self, image, K, cam, name, support_z=None):
        from ambigrasp.envs.perception_modes import oracle_pose_set

        t, q = self.env.scene.object_pose(name)
        ps = oracle_pose_set(self.env.class_names.index(name), t, q, cam, K, None)
        return dataclasses.replace(
            ps,
            translation_m=ps.translation_m + self.shift,
            translations_m=ps.translations_m + self.shift,
            mode_translations_m=ps.mode_translations_m + self.shift,
        )

    def close(self) -> None:
        pass


def test_observation_holds_the_perceived_pose_and_achieved_goal_the_truth():
    env = LiftEnv(object="box")
    env._perceiver = _ShiftedPerceiver(env)
    try:
        obs, info = env.reset(seed=3)
        o = split_observation(obs["observation"])
        truth = info["object_position_m"]
        np.testing.assert_allclose(o["pose"][:3], truth + [0.03, 0, 0], atol=1e-5)
        np.testing.assert_allclose(obs["achieved_goal"], truth, atol=1e-6)
        np.testing.assert_allclose(obs["desired_goal"][:2], truth[:2] + [0.03, 0], atol=1e-5)
        assert info["trans_err_m"] == pytest.approx(0.03, abs=1e-5)
        obs, _, _, _, info = env.step(np.zeros(5, np.float32))
        np.testing.assert_allclose(
            split_observation(obs["observation"])["pose"][:3], o["pose"][:3], atol=0
        )
    finally:
        env.close()


def test_her_trains_a_few_steps():
    from stable_baselines3 import SAC, HerReplayBuffer

    env = gym.make("ambigrasp/Lift-v0", object="cube", ground_truth=False, image_size=64)
    try:
        model = SAC(
            "MultiInputPolicy",
            env,
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={"n_sampled_goal": 2, "goal_selection_strategy": "future"},
            learning_starts=55,
            batch_size=16,
            policy_kwargs={"net_arch": [16]},
            seed=0,
            device="cpu",
        )
        model.learn(total_timesteps=64)
        assert model.replay_buffer.size() > 0
    finally:
        env.close()


def _axes_xy(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rows x, y of the rotation matrix of a w-x-y-z quaternion, by hand."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=np.float64) / np.linalg.norm(quat_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        ]
    )


def test_hand_frame_axes_features_are_the_doubled_relative_yaws():
    # An object turned 30 deg about z, the hand at 10 deg: its x axis is 20 deg off the hand,
    # its y axis 110 deg, its z axis vertical (no horizontal part).
    half = np.radians(30) / 2
    q = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
    f = hand_frame_axes_features(_axes_xy(q), np.radians(10))
    expected = [np.cos(np.radians(40)), np.sin(np.radians(40))]
    expected += [np.cos(np.radians(220)), np.sin(np.radians(220)), 0.0, 0.0]
    np.testing.assert_allclose(f, expected, atol=1e-6)
    # q and -q, and a hand a half turn on, give the same entries; a lying axis of length h
    # scales its pair by h^2.
    np.testing.assert_allclose(
        hand_frame_axes_features(_axes_xy(-q), np.radians(190)), f, atol=1e-6
    )
    tilt = np.array([np.cos(np.pi / 8), np.sin(np.pi / 8), 0.0, 0.0])  # 45 deg about x
    g = hand_frame_axes_features(_axes_xy(tilt), 0.0)
    np.testing.assert_allclose(g, [1.0, 0.0, -0.5, 0.0, -0.5, 0.0], atol=1e-6)


def test_hand_frame_axes_key_follows_the_perceived_pose_and_the_hand(box_env):
    assert box_env.observation_space[AXES_KEY].shape == (6,)  # on by default
    plain = LiftEnv(object="box", hand_frame_axes=False)
    try:  # off: the observation of the policies trained before the key
        assert set(plain.observation_space.spaces) == {
            "observation",
            "achieved_goal",
            "desired_goal",
        }
        assert AXES_KEY not in plain.reset(seed=3)[0]
    finally:
        plain.close()
    env = LiftEnv(object="box", hand_frame_axes=True)
    try:
        assert env.observation_space[AXES_KEY].shape == (6,)
        obs, _ = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        parts = split_observation(obs["observation"])
        yaw = np.arctan2(*parts["yaw_sin_cos"])
        want = hand_frame_axes_features(_axes_xy(parts["pose"][3:]), yaw)
        np.testing.assert_allclose(obs[AXES_KEY], want, atol=1e-5)
        for _ in range(3):  # turn the hand: the entries follow the measured yaw
            obs, *_ = env.step(np.array([0, 0, 0, 1, -1], dtype=np.float32))
        parts = split_observation(obs["observation"])
        turned = np.arctan2(*parts["yaw_sin_cos"])
        assert abs(turned - yaw) > 0.3
        want = hand_frame_axes_features(_axes_xy(parts["pose"][3:]), turned)
        np.testing.assert_allclose(obs[AXES_KEY], want, atol=1e-5)
    finally:
        env.close()
