"""The ambiguity-aware planner against the naive one on constructed observations."""

from __future__ import annotations

import numpy as np
import pytest
from policy_helpers import quat_z

from ambigrasp.envs.grasp import action_from_grasp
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
