"""Scripted active-perception policies, multi-view fusion on renders, and ablate-active."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ambigrasp.envs.active import ActiveGraspEnv
from ambigrasp.envs.features import angle_difference, feature_azimuth
from ambigrasp.perception.rotations import geodesic_distance, quat_to_matrix
from ambigrasp.policies.active import ActivePolicy, feature_disagreement, run_episode
from ambigrasp.policies.active_ablation import (
    ActiveAblationConfig,
    markdown_table,
    run_active_ablation,
)


def _feature_error_deg(env: ActiveGraspEnv, ps) -> float:
    name = env.object_name
    true = feature_azimuth(name, quat_to_matrix(env.scene.object_pose(name)[1]))
    est = feature_azimuth(name, quat_to_matrix(ps.rotation))
    return float(np.degrees(abs(angle_difference(est, true))))


def test_policy_names_are_checked():
    with pytest.raises(ValueError, match="policy must be one of"):
        ActivePolicy("peek")


def test_oracle_never_needs_to_look():
    env = ActiveGraspEnv(task="handle", perception="oracle")
    pol = ActivePolicy("nbv")
    rows = [run_episode(env, pol, s) for s in range(3)]
    assert [r["looks"] for r in rows] == [0, 0, 0]
    assert all(r["success"] for r in rows)
    env.close()


def test_random_look_looks_at_new_views():
    env = ActiveGraspEnv(task="handle", perception="oracle")
    pol = ActivePolicy("random-look", looks=2, seed=5)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    seen = []
    for _ in range(2):
        view = pol.next_view(obs, env)
        assert view is not None and view not in env.views_taken
        seen.append(view)
        obs, *_ = env.step(pol.look_action(env, view))
    assert pol.next_view(obs, env) is None
    assert list(env.views_taken) == [0, *seen]
    env.close()


@pytest.fixture(scope="module")
def multi_cup():
    env = ActiveGraspEnv(task="handle", perception="multi")
    yield env
    env.close()


def test_multi_nbv_looks_when_the_handle_hides_and_fusion_helps(multi_cup):
    """The first views that hide the handle spread the hypotheses' handle directions; nbv
    looks there, and the fused set puts the handle closer than the first view did."""
    env = multi_cup
    pol = ActivePolicy("nbv")
    before, after, looked_hidden, looked_shown = [], [], [], []
    for seed in range(1000, 1040):
        obs, info = env.reset(seed=seed)
        if env.pose_set is None:
            continue
        wants = pol.wants_to_look(obs, env)
        (looked_hidden if info["first_view_hides_task"] else looked_shown).append(wants)
        if not info["first_view_hides_task"]:
            continue
        before.append(_feature_error_deg(env, env.pose_set))
        view = pol.next_view(obs, env)
        assert view is not None
        env.step(pol.look_action(env, view))
        after.append(_feature_error_deg(env, env.pose_set))
    assert len(before) >= 4
    assert np.mean(looked_hidden) >= 0.75  # it looks on most hidden-handle first views
    assert np.mean(looked_shown) < np.mean(looked_hidden)
    assert np.median(after) < np.median(before)
    assert np.median(after) < 12.0


def test_a_second_view_of_the_cube_stays_ambiguous():
    env = ActiveGraspEnv(task="lift", object="cube", perception="multi")
    kept = []
    for seed in range(3):
        env.reset(seed=seed)
        first = env.pose_set
        env.look(4)
        fused = env.pose_set
        assert first is not None and fused is not None
        kept.append(fused.ambiguous and fused.num_modes > 1)
        # Every fused mode stays within 15 deg of one of the cube's 24 equivalent poses.
        truth = env._view_truths[0].equivalent_quats
        d = np.degrees(geodesic_distance(fused.modes[:, None], truth[None]).min(axis=1))
        assert np.median(d) < 15.0
    assert sum(kept) >= 2
    env.close()


def test_feature_disagreement_is_zero_for_one_hypothesis():
    obs = {
        "hypothesis_mask": np.array([1.0] + [0.0] * 29, np.float32),
        "pose_hypotheses": np.zeros((30, 7), np.float32),
        "pose": np.array([0, 0, 0, 1, 0, 0, 0], np.float32),
    }
    obs["pose_hypotheses"][0] = obs["pose"]
    assert feature_disagreement("cup", obs).tolist() == [0.0]
    assert feature_disagreement("cube", obs).tolist() == [180.0]  # no feature to agree on


def test_ablate_active_rows(tmp_path):
    cfg = ActiveAblationConfig(
        episodes=2, cases=(("cup", "handle"),), perceptions=("oracle",), policies=("commit", "nbv")
    )
    payload = run_active_ablation(cfg, tmp_path, tmp_path / "a.json", progress=False)
    rows = payload["results"]
    assert [(r["policy"], r["success_rate"], r["mean_looks"]) for r in rows] == [
        ("commit", 1.0, 0.0),
        ("nbv", 1.0, 0.0),
    ]
    keys = {"object", "task", "perception", "policy", "seed", "success_rate", "mean_looks"}
    assert keys | {"episodes", "successes", "ci95"} <= set(rows[0])
    assert json.loads((tmp_path / "a.json").read_text())["complete"] is True
    assert (tmp_path / "ablation_active.png").stat().st_size > 1000
    assert "| cup | handle | oracle | 100 | 0.00 |" in markdown_table(rows, cfg)
    with pytest.raises(ValueError, match="Allowed objects"):
        ActiveAblationConfig(cases=(("cube", "orient"),))


def test_learned_arm_trains_caches_and_acts(tmp_path):
    from ambigrasp.policies.active_train import (
        TRAINER_VERSION,
        ActivePPOConfig,
        evaluate_cases,
        load_active_model,
        train_active_ppo,
    )

    cfg = ActivePPOConfig(
        perception="oracle", cases=(("cup", "handle"),), bc_episodes=3, bc_epochs=20, n_steps=8
    )
    train_active_ppo(cfg, tmp_path)
    meta = json.loads((tmp_path / "train.json").read_text())
    assert meta["demonstrations"]["cup/handle"] == {"episodes": 3, "won": 3}
    assert meta["behaviour_cloning"]["demonstrations"] == 3  # oracle: one act per episode
    assert (
        meta["behaviour_cloning"]["action_mse"]
        < meta["behaviour_cloning"]["action_mse_first_epoch"]
    )
    model = load_active_model(tmp_path, cfg)
    assert model is not None
    # Another config is not served from the cache.
    assert load_active_model(tmp_path, ActivePPOConfig(perception="oracle", bc_episodes=4)) is None
    # Nor is a run of another trainer version (training changed under the same config).
    assert meta["trainer_version"] == TRAINER_VERSION
    (tmp_path / "train.json").write_text(json.dumps({**meta, "trainer_version": 1}))
    assert load_active_model(tmp_path, cfg) is None
    (tmp_path / "train.json").write_text(json.dumps(meta))
    (records,) = evaluate_cases(model, "oracle", cfg.all_cases, [11, 12])
    assert len(records) == 2 and all(r["looks"] == 0 for r in records)
    with pytest.raises(ValueError, match="perception must be one of"):
        ActivePPOConfig(perception="psychic")
