"""ambigrasp/ActiveGrasp-v0: tasks that need the hidden state, looks, viewpoints, fusion."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ambigrasp  # noqa: F401  (registers the envs)
from ambigrasp.envs.active import ActiveGraspEnv, viewpoint_pose
from ambigrasp.envs.features import (
    angle_difference,
    feature_azimuth,
    feature_collision_parts,
    plan_handle_grasp,
    plan_pick_grasp,
    task_stable_poses,
)
from ambigrasp.envs.objects import load_object
from ambigrasp.perception.rotations import quat_to_matrix


def _act(env: ActiveGraspEnv, grasp, turn_rad: float = 0.0) -> np.ndarray:
    return np.concatenate([[-1.0, 0.0], env.action_from_grasp(grasp), [turn_rad / np.pi]]).astype(
        np.float32
    )


def _look(env: ActiveGraspEnv, view: int) -> np.ndarray:
    a = np.zeros(env.action_space.shape, np.float32)
    a[0] = 1.0
    a[1] = (2.0 * view + 1.0) / env.num_viewpoints - 1.0  # the centre of the view's bin
    return a


def _true_pose(env: ActiveGraspEnv) -> tuple[np.ndarray, np.ndarray]:
    t, q = env.scene.object_pose(env.object_name)
    return quat_to_matrix(q), t


@pytest.mark.parametrize("task", ["handle", "orient", "lift"])
def test_checkers_pass(task):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make("ambigrasp/ActiveGrasp-v0", task=task, object="cup", perception="oracle")
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check(env.unwrapped, warn=False)
    env.close()


def test_tasks_need_a_feature():
    with pytest.raises(ValueError, match=r"\['cube'\].*Allowed objects: \['cup'\]"):
        ActiveGraspEnv(task="handle", object="cube")
    with pytest.raises(ValueError, match="task must be one of"):
        ActiveGraspEnv(task="stack")
    with pytest.raises(ValueError, match="max_looks"):
        ActiveGraspEnv(task="lift", object="cube", max_looks=-1)
    env = ActiveGraspEnv(task="orient")
    assert env.object_names == ("cup", "marked_cylinder", "asym_bracket")
    env.close()


def test_task_rests():
    cup = load_object("cup")
    # The cup stands on its base or its rim for the handle task (stable poses 2 and 3).
    assert task_stable_poses(cup, "handle") == (2, 3)
    assert task_stable_poses(cup, "orient") == (2, 3)
    assert task_stable_poses(load_object("marked_cylinder"), "orient") == (0,)  # lying
    # The bracket's rest 1 tilts its arm 31 deg: too close to losing the azimuth.
    assert task_stable_poses(load_object("asym_bracket"), "orient") == (0, 2, 3)
    for k in task_stable_poses(cup, "orient"):
        R = np.asarray(cup.stable_poses[k])[:3, :3]
        assert np.isfinite(feature_azimuth("cup", R))
    # The handle's collision parts are the six outside the body's ring of 16 and its base.
    assert feature_collision_parts("cup") == (17, 18, 19, 20, 21, 22)


def test_viewpoints_ring_the_table():
    pos = np.array([0.0, -0.26, 0.37])
    quat = np.array([0.9, 0.43, 0.0, 0.0])
    quat /= np.linalg.norm(quat)
    for k in range(8):
        p, q = viewpoint_pose(pos, quat, k, 8)
        assert np.linalg.norm(p[:2]) == pytest.approx(0.26)
        assert p[2] == pytest.approx(0.37)
        azimuth = np.degrees(np.arctan2(p[1], p[0]))
        assert angle_difference(np.radians(azimuth), np.radians(-90.0 + 45.0 * k)) == (
            pytest.approx(0.0, abs=1e-9)
        )
        # The optical axis (MuJoCo's -z) turns with the camera: still towards the table centre.
        R = quat_to_matrix(q)
        ray = -R[:, 2]
        to_centre = -p / np.linalg.norm(p)
        R0 = quat_to_matrix(quat)
        assert ray @ to_centre == pytest.approx((-R0[:, 2]) @ (-pos / np.linalg.norm(pos)))


def test_looks_cost_and_are_limited():
    env = ActiveGraspEnv(task="handle", perception="oracle", max_looks=2, look_cost=0.1)
    obs, info = env.reset(seed=3)
    assert obs["views"].tolist() == [1, 0, 0, 0, 0, 0, 0, 0] and obs["looks_left"][0] == 1.0
    first_cam = env.scene.model.cam_pos[env.scene.camera_id].copy()
    obs, r, term, _, info = env.step(_look(env, 4))
    assert (r, term, info["reward_look"], info["looks"]) == (-0.1, False, -0.1, 1)
    assert obs["views"][[0, 4]].tolist() == [1, 1] and obs["view"][4] == 1.0
    cam = env.scene.model.cam_pos[env.scene.camera_id]
    np.testing.assert_allclose(cam[:2], -first_cam[:2], atol=1e-9)  # the opposite side
    obs, r, term, _, info = env.step(_look(env, 2))
    assert obs["looks_left"][0] == 0.0 and info["views_taken"].tolist() == [0, 4, 2]
    # No look left: a look request acts (and ends the episode).
    obs, r, term, _, info = env.step(_look(env, 6))
    assert term and info["acted"] and info["looks"] == 2
    env.close()


def test_oracle_handle_grasp_holds_by_the_handle():
    env = ActiveGraspEnv(task="handle", perception="oracle", ground_truth=False)
    wins = []
    for seed in range(4):
        env.reset(seed=seed)
        R, t = _true_pose(env)
        good = plan_handle_grasp(R, t)
        _, r, term, _, info = env.step(_act(env, good))
        wins.append(bool(info["held_on_handle"]) and r == 1.0 and term)
        # The same pinch planned with the handle turned 90 deg away misses it.
        env.reset(seed=seed)
        R, t = _true_pose(env)
        turn = quat_to_matrix(np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]))
        _, r, _, _, info = env.step(_act(env, plan_handle_grasp(turn @ R, t)))
        assert r == 0.0 and not info["held_on_handle"]
    assert wins == [True] * 4
    env.close()


def test_oracle_orient_places_the_feature():
    env = ActiveGraspEnv(task="orient", perception="oracle", ground_truth=False)
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        name = env.object_name
        R, t = _true_pose(env)
        target = float(np.arctan2(obs["target_direction"][1], obs["target_direction"][0]))
        assert target == pytest.approx(env.target_azimuth_rad, abs=1e-6)
        turn = float(angle_difference(target, feature_azimuth(name, R)))
        _, r, _, _, info = env.step(_act(env, plan_pick_grasp(load_object(name), R, t), turn))
        assert r == 1.0 and info["at_rest"] and info["feature_error_deg"] < 10.0, (seed, info)
        # Turning 90 deg too far puts the feature 90 deg off the target.
        env.reset(seed=seed)
        R, t = _true_pose(env)
        _, r, _, _, info = env.step(
            _act(env, plan_pick_grasp(load_object(name), R, t), angle_difference(turn, -np.pi / 2))
        )
        assert r == 0.0 and info["feature_error_deg"] == pytest.approx(90.0, abs=10.0)
    env.close()


def test_predicted_view_shows_where_the_handle_is():
    env = ActiveGraspEnv(task="handle", perception="oracle")
    env.reset(seed=1)
    t, q = env.scene.object_pose("cup")
    R = quat_to_matrix(q)
    # The handle on the other side of the cup: the same body, the handle elsewhere.
    axis_pt = R @ np.asarray(load_object("cup").shape_continuous_offsets[0]) + t
    flip = quat_to_matrix(np.array([0.0, 0.0, 0.0, 1.0]))  # 180 deg about world z
    R2 = flip @ R
    t2 = flip @ (t - axis_pt) + axis_pt
    from ambigrasp.perception.rotations import matrix_to_quat

    poses = np.stack([np.concatenate([t, q]), np.concatenate([t2, matrix_to_quat(R2)])])
    before = env.scene.data.qpos.copy()
    for view in (0, 2, 4, 6):
        sil, feat = env.predicted_view(view, "cup", poses)
        assert sil.shape == (2, 128, 128) and sil.any(axis=(1, 2)).all()
        # The body looks the same; the handle shows in at least one of the two poses' renders
        # from most sides, and never at the same pixels.
        assert not (feat[0] & feat[1]).any()
    np.testing.assert_array_equal(env.scene.data.qpos, before)
    env.close()


def test_same_seed_same_episode():
    a = ActiveGraspEnv(task="orient", perception="oracle")
    b = ActiveGraspEnv(task="orient", perception="oracle")
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])
    oa, ra, *_ = a.step(_look(a, 3))
    ob, rb, *_ = b.step(_look(b, 3))
    assert ra == rb
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])
    a.close()
    b.close()
