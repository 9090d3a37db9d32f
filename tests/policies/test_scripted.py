"""The ambiguity-aware planner against the naive one on constructed observations."""

from __future__ import annotations

import numpy as np
import pytest
from quat_helpers import quat_z

from ambigrasp.envs.grasp import action_from_grasp, object_frames
from ambigrasp.envs.objects import load_object
from ambigrasp.envs.planner import (
    Grasp,
    grasp_is_valid,
    grasp_width_under_pose,
    plan_top_down_grasp,
    wrap_half_turn,
)
from ambigrasp.envs.scene import sample_resting_pose
from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix
from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy, ScriptedGraspPolicy


def _upright(name: str, seed: int = 0):
    """A resting pose of ``name`` (position, quaternion) from the library's stable poses."""
    obj = load_object(name)
    pos, R = sample_resting_pose(obj, np.random.default_rng(seed), 0.0)
    return obj, pos, R


def _turned(R: np.ndarray, yaw_deg: float) -> np.ndarray:
    return quat_to_matrix(quat_z(np.deg2rad(yaw_deg))) @ R


def test_planned_grasp_is_valid_under_its_pose_and_not_turned():
    obj, pos, R = _upright("box")
    g = plan_top_down_grasp(obj, R, pos)
    assert grasp_is_valid(obj, R, pos, g)
    assert grasp_width_under_pose(obj, R, pos, g) <= 0.075
    turned = Grasp(g.position_m, float(wrap_half_turn(g.yaw_rad + np.pi / 2)), g.width_m)
    assert not grasp_is_valid(obj, R, pos, turned)
    assert grasp_width_under_pose(obj, R, pos, turned) > 0.075
    shifted = Grasp(
        g.position_m + [0.02 * -np.sin(g.yaw_rad), 0.02 * np.cos(g.yaw_rad), 0], g.yaw_rad, 0
    )
    assert not grasp_is_valid(obj, R, pos, shifted)
    high = Grasp(g.position_m + [0.0, 0.0, 0.5], g.yaw_rad, 0)
    assert not grasp_is_valid(obj, R, pos, high)


@pytest.mark.parametrize("name", ["box", "cube", "cylinder", "part_two_sym", "asym_bracket"])
def test_planner_grasps_are_self_valid(name):
    for seed in range(3):
        obj, pos, R = _upright(name, seed)
        g = plan_top_down_grasp(obj, R, pos)
        if np.isfinite(g.width_m):
            assert grasp_is_valid(obj, R, pos, g), (name, seed)


def _yaw_diff(a: float, b: float) -> float:
    return abs(float(wrap_half_turn(a - b)))


def test_aware_overrules_a_light_robust_mode_on_the_box(make_obs):
    """Box modes at 0 deg (weight 0.6) and 90 deg (0.4), the 90 deg one chosen as robust:
    each plan is valid under its own mode only, so the aware planner takes the heavier one."""
    obj, pos, R = _upright("box")
    q0, q90 = matrix_to_quat(R), matrix_to_quat(_turned(R, 90.0))
    obs = make_obs("box", [(pos, q0, 0.6), (pos, q90, 0.4)], robust=1)
    naive = ScriptedGraspPolicy().predict(obs)
    choice = AmbiguityAwareGraspPolicy().choose(obs)
    plan0 = plan_top_down_grasp(obj, R, pos)
    plan90 = plan_top_down_grasp(obj, _turned(R, 90.0), pos)
    assert _yaw_diff(choice.grasp.yaw_rad, plan0.yaw_rad) < 1e-6
    assert choice.support == pytest.approx(0.6)
    assert choice.slot == 0
    np.testing.assert_allclose(naive, action_from_grasp(plan90, pos), atol=1e-6)
    aware = AmbiguityAwareGraspPolicy().predict(obs)
    assert abs(abs(aware[2] - naive[2]) - 1.0) < 1e-3  # 90 degrees apart in the world action


def test_aware_in_the_object_frame_trusts_the_heavier_slot(make_obs):
    _obj, pos, R = _upright("box")
    q0, q90 = matrix_to_quat(R), matrix_to_quat(_turned(R, 90.0))
    obs = make_obs("box", [(pos, q0, 0.6), (pos, q90, 0.4)], robust=1)
    naive = ScriptedGraspPolicy(action_frame="object").predict(obs)
    aware = AmbiguityAwareGraspPolicy(action_frame="object").predict(obs)
    assert naive[0] > 0 > aware[0]  # slot 1 (the robust, lighter mode) vs slot 0
    np.testing.assert_allclose(naive[1:], aware[1:], atol=1e-5)  # same grasp in each frame


def test_aware_agrees_with_naive_when_every_plan_is_valid_everywhere(make_obs):
    """Cube modes 90 deg apart (and box modes 180 deg apart) are the same grasp problem."""
    for name, turn in (("cube", 90.0), ("box", 180.0)):
        _, pos, R = _upright(name)
        modes = [(pos, matrix_to_quat(R), 0.3), (pos, matrix_to_quat(_turned(R, turn)), 0.7)]
        obs = make_obs(name, modes, robust=0)
        choice = AmbiguityAwareGraspPolicy().choose(obs)
        assert choice.support == pytest.approx(1.0)
        np.testing.assert_allclose(
            AmbiguityAwareGraspPolicy().predict(obs), ScriptedGraspPolicy().predict(obs), atol=1e-6
        )


def test_aware_sweeps_for_a_grasp_valid_under_both_modes(make_obs):
    """Box modes 0 and 90 deg with equal weight: no per-mode plan holds under both, and no
    yaw can (each closing direction crosses the 12 cm length in one of them): support 0.5."""
    _, pos, R = _upright("box")
    modes = [(pos, matrix_to_quat(R), 0.5), (pos, matrix_to_quat(_turned(R, 90.0)), 0.5)]
    choice = AmbiguityAwareGraspPolicy().choose(make_obs("box", modes, robust=0))
    assert choice.support == pytest.approx(0.5)
    assert len(choice.candidate_support) > 2  # the sweep ran
    assert choice.candidate_support.max() == pytest.approx(0.5)


def test_hypothesis_support_counts_hypotheses(make_obs):
    obj, pos, R = _upright("box")
    q0, q90 = matrix_to_quat(R), matrix_to_quat(_turned(R, 90.0))
    hyps = [(pos, q0)] * 2 + [(pos, q90)] * 8
    obs = make_obs("box", [(pos, q0, 0.6), (pos, q90, 0.4)], robust=0, hypotheses=hyps)
    choice = AmbiguityAwareGraspPolicy(support="hypotheses").choose(obs)
    assert choice.support == pytest.approx(0.8)
    plan90 = plan_top_down_grasp(obj, _turned(R, 90.0), pos)
    assert _yaw_diff(choice.grasp.yaw_rad, plan90.yaw_rad) < 1e-6


def test_policies_validate_their_arguments():
    with pytest.raises(ValueError, match="action_frame must be one of"):
        ScriptedGraspPolicy(action_frame="camera")
    with pytest.raises(ValueError, match="support must be one of"):
        AmbiguityAwareGraspPolicy(support="votes")


def test_nothing_detected_gives_the_null_action(make_obs):
    from ambigrasp.envs.observation import empty_observation

    obs = empty_observation(8)
    assert AmbiguityAwareGraspPolicy().predict(obs).shape == (4,)
    assert not AmbiguityAwareGraspPolicy(action_frame="object").predict(obs).any()


def _tilted(R: np.ndarray, deg: float) -> np.ndarray:
    """``R`` tipped by ``deg`` about the world x axis."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ R


@pytest.mark.parametrize("name", ["asym_bracket", "box", "cylinder", "cup"])
def test_rest_tilt_is_zero_at_rest_and_the_tilt_otherwise(name):
    from ambigrasp.envs.planner import rest_tilt_rad

    obj = load_object(name)
    rng = np.random.default_rng(3)
    rests = [sample_resting_pose(obj, rng, 0.1)[1] for _ in range(20)]  # rolls and yaws too
    # 0.07 deg at most: the library stores stable poses and roll axes rounded.
    np.testing.assert_allclose(rest_tilt_rad(obj, np.stack(rests)), 0.0, atol=2e-3)
    # A small tip moves away from the nearest stable pose by exactly the tip while no other
    # stable up-direction (nor, for rolling poses, the circle of them) is closer.
    tipped = rest_tilt_rad(obj, _tilted(rests[0], 4.0))
    assert np.deg2rad(0.5) < tipped <= np.deg2rad(4.0) + 2e-3


def test_rest_prior_ignores_a_mode_that_cannot_rest(make_obs):
    """Bracket: the robust mode at rest, and a heavier mode tipped 40 deg (no stable pose is
    that close) whose plan would otherwise compete: with the rest prior only the resting
    mode supports and plans, so the grasp is the robust plan; without it the support halves."""
    from ambigrasp.envs.planner import rest_tilt_rad

    obj, pos, R = _upright("asym_bracket", seed=1)
    bad = _tilted(R, 40.0)
    assert rest_tilt_rad(obj, bad) > np.deg2rad(15.0)
    obs = make_obs(
        "asym_bracket", [(pos, matrix_to_quat(R), 0.4), (pos, matrix_to_quat(bad), 0.6)], robust=0
    )
    with_prior = AmbiguityAwareGraspPolicy().choose(obs)
    plan = plan_top_down_grasp(obj, R, pos)
    assert with_prior.support == pytest.approx(1.0)
    np.testing.assert_allclose(with_prior.grasp.position_m, plan.position_m, atol=1e-9)
    assert _yaw_diff(with_prior.grasp.yaw_rad, plan.yaw_rad) < 1e-6
    frames = object_frames(obs["modes"], obs["mode_weights"], obs["pose"][:3])
    _, w_prior = AmbiguityAwareGraspPolicy()._support_poses(obs, frames, obj)
    _, w_plain = AmbiguityAwareGraspPolicy(rest_prior=False)._support_poses(obs, frames, obj)
    np.testing.assert_allclose(w_prior, [0.0, 1.0])  # slots by weight: the tipped mode first
    np.testing.assert_allclose(w_plain, [0.6, 0.4])
    with pytest.raises(ValueError, match="rest_prior must be True or False, got 1"):
        AmbiguityAwareGraspPolicy(rest_prior=1)  # type: ignore[arg-type]
