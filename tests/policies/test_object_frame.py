"""Grasp-v0's object-frame action: mapping, inverse, the trusted mode, physics."""

from __future__ import annotations

import numpy as np
import pytest
from quat_helpers import quat_z

from ambigrasp.envs.grasp import (
    GraspEnv,
    action_from_mode_slot,
    grasp_from_object_action,
    mode_slot_from_action,
    object_action_from_grasp,
    object_frames,
    reference_axis,
)
from ambigrasp.envs.planner import Grasp
from ambigrasp.perception.rotations import quat_to_matrix
from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy, ScriptedGraspPolicy


def _frames(*yaws_deg: float) -> np.ndarray:
    return np.array(
        [np.concatenate([[0.01, -0.02, 0.03], quat_z(np.deg2rad(y))]) for y in yaws_deg]
    )


@pytest.mark.parametrize("k", [1, 2, 3, 8])
def test_mode_slot_bins_round_trip(k):
    for slot in range(k):
        assert mode_slot_from_action(action_from_mode_slot(slot, k), k) == slot
    assert mode_slot_from_action(-1.0, k) == 0
    assert mode_slot_from_action(1.0, k) == k - 1
    with pytest.raises(ValueError, match="slot must be in"):
        action_from_mode_slot(k, k)


def test_reference_axis_is_horizontal_unit_and_follows_yaw():
    for yaw in np.deg2rad([0.0, 30.0, 95.0, -170.0]):
        u = reference_axis(quat_to_matrix(quat_z(yaw)))
        np.testing.assert_allclose(u, [np.cos(yaw), np.sin(yaw), 0.0], atol=1e-12)
    # Object x pointing up: the y axis is the reference.
    R = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(reference_axis(R), [0.0, 1.0, 0.0])


def test_object_action_round_trip():
    frames = _frames(0.0, 90.0, 200.0)
    g = Grasp(np.array([0.02, -0.01, 0.05]), 0.7, 0.04)
    for slot in range(3):
        a = object_action_from_grasp(g, frames, slot)
        assert a.shape == (5,)
        assert mode_slot_from_action(a[0], 3) == slot
        g2 = grasp_from_object_action(a, frames)
        np.testing.assert_allclose(g2.position_m, g.position_m, atol=1e-6)
        assert g2.yaw_rad == pytest.approx(0.7, abs=1e-6)


def test_same_object_action_turns_with_the_trusted_mode():
    frames = _frames(0.0, 90.0)
    a0 = np.array([action_from_mode_slot(0, 2), 0.0, 0.0, 0.0, 0.0])
    a1 = a0.copy()
    a1[0] = action_from_mode_slot(1, 2)
    g0, g1 = grasp_from_object_action(a0, frames), grasp_from_object_action(a1, frames)
    # a[1] = 0 closes along the reference axis: world x for the 0 deg mode, y for 90 deg.
    closing0 = np.array([-np.sin(g0.yaw_rad), np.cos(g0.yaw_rad)])
    closing1 = np.array([-np.sin(g1.yaw_rad), np.cos(g1.yaw_rad)])
    assert abs(closing0 @ [1.0, 0.0]) == pytest.approx(1.0, abs=1e-9)
    assert abs(closing1 @ [0.0, 1.0]) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(g0.position_m[:2], [0.01, -0.02])


def test_object_frames_fallback_without_modes():
    f = object_frames(np.zeros((8, 7)), np.zeros(8), np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(f, [[0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]])


def test_env_object_frame_space_and_mapping():
    env = GraspEnv(object="box", action_frame="object")
    try:
        assert env.action_space.shape == (5,)
        obs, _ = env.reset(seed=0)
        a = np.array([0.0, 0.3, 0.2, -0.1, 0.0], dtype=np.float32)
        frames = object_frames(obs["modes"], obs["mode_weights"], obs["pose"][:3])
        expected = grasp_from_object_action(a, frames)
        got = env.grasp_from_action(a)
        np.testing.assert_allclose(got.position_m, expected.position_m, atol=1e-9)
        assert got.yaw_rad == pytest.approx(expected.yaw_rad)
        back = env.action_from_grasp(got, slot=0)
        np.testing.assert_allclose(back, a, atol=1e-5)
    finally:
        env.close()


def test_bad_action_frame_names_the_allowed_ones():
    with pytest.raises(ValueError, match=r"action_frame must be one of \['world', 'object'\]"):
        GraspEnv(object="box", action_frame="camera")


@pytest.mark.parametrize("policy_cls", [ScriptedGraspPolicy, AmbiguityAwareGraspPolicy])
def test_scripted_policies_lift_the_box_in_the_object_frame(policy_cls):
    env = GraspEnv(object="box", action_frame="object")
    try:
        policy = policy_cls(env.class_names, action_frame="object")
        wins = 0
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            _, _, _, _, info = env.step(policy.predict(obs))
            wins += info["is_success"]
        assert wins == 3
        # Turning the object-frame yaw by 90 degrees crosses the box's 12 cm length: a miss.
        obs, _ = env.reset(seed=0)
        a = policy.predict(obs)
        a[1] = a[1] + 1.0 if a[1] < 0 else a[1] - 1.0
        _, _, _, _, info = env.step(a)
        assert not info["is_success"]
    finally:
        env.close()


def test_world_and_object_frames_command_the_same_scripted_grasp():
    world = GraspEnv(object="cube", action_frame="world")
    obj = GraspEnv(object="cube", action_frame="object")
    try:
        ow, _ = world.reset(seed=5)
        oo, _ = obj.reset(seed=5)
        gw = world.grasp_from_action(ScriptedGraspPolicy(world.class_names).predict(ow))
        go = obj.grasp_from_action(ScriptedGraspPolicy(obj.class_names, "object").predict(oo))
        np.testing.assert_allclose(gw.position_m, go.position_m, atol=2e-5)
        assert np.cos(2 * (gw.yaw_rad - go.yaw_rad)) == pytest.approx(1.0, abs=1e-6)
    finally:
        world.close()
        obj.close()
