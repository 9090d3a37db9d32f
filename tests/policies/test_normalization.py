"""Observation normalisation (train-policy --normalize, the Lift-v0 zoo recipe): the statistics
are JSON beside every checkpoint and the final model, they are the training env's, a resume
reads them back, and evaluation acts through them."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import ambigrasp  # noqa: F401
from ambigrasp.policies.normalization import FORMAT, ObservationNormalizer, normalizer_path
from ambigrasp.policies.rl import load_policy_for_env
from ambigrasp.policies.train import (
    PolicyTrainConfig,
    _load_for_resume,
    latest_checkpoint,
    make_train_env,
    train,
)


def _stepped_vec_normalize(steps: int = 40) -> VecNormalize:
    venv = VecNormalize(
        make_vec_env("ambigrasp/Lift-v0", n_envs=1, seed=3, env_kwargs={"object": "box"}),
        norm_obs=True,
        norm_reward=False,
        clip_obs=5.0,
    )
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        venv.step(rng.uniform(-1, 1, size=(1, 5)).astype(np.float32))
    return venv


def test_the_normaliser_is_the_vec_normalize_it_came_from_and_survives_json(tmp_path):
    venv = _stepped_vec_normalize()
    try:
        norm = ObservationNormalizer.from_vec_normalize(venv)
        path = norm.save(tmp_path / "m.normalize.json")
        back = ObservationNormalizer.load(path)
        raw = venv.get_original_obs()
        ours, sb3 = back.normalize(raw), venv.normalize_obs(raw)
        want = {"observation", "achieved_goal", "desired_goal", "object_axes_hand"}
        assert set(ours) == set(sb3) == want
        for key in ours:
            assert ours[key].dtype == np.float32
            np.testing.assert_allclose(ours[key], sb3[key], rtol=1e-6, atol=1e-6)
        # Not the identity: the statistics moved away from (0, 1) and the clip holds.
        assert back.stats["observation"].count > 40
        assert np.abs(back.stats["observation"].mean).max() > 1e-3
        single = {k: v[0] for k, v in raw.items()}  # an unbatched gym observation
        np.testing.assert_allclose(back.normalize(single)["observation"], ours["observation"][0])
        big = {k: v * 0 + 1e6 for k, v in single.items()}
        assert back.normalize(big)["observation"].max() == pytest.approx(5.0)
        data = json.loads(path.read_text())
        assert data["format"] == FORMAT and data["clip_obs"] == 5.0
    finally:
        venv.close()


def test_bad_normaliser_files_name_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        ObservationNormalizer.load(tmp_path / "nothing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "vecnormalize.pkl", "version": 1}))
    with pytest.raises(ValueError, match=r"not an ambigrasp observation normaliser.*vecnormalize"):
        ObservationNormalizer.load(bad)
    bad.write_text(json.dumps({"format": FORMAT, "version": 1, "clip_obs": 5.0, "keys": {}}))
    with pytest.raises(ValueError, match="malformed normaliser"):
        ObservationNormalizer.load(bad)
    with pytest.raises(ValueError, match=r"clip_obs must be > 0, got -1"):
        ObservationNormalizer({}, clip_obs=-1.0)
    norm = ObservationNormalizer.from_vec_normalize(venv := _stepped_vec_normalize(2))
    venv.close()
    with pytest.raises(
        ValueError, match=r"lacks the normalised keys \['desired_goal', 'object_axes_hand'\]"
    ):
        norm.normalize({"observation": np.zeros(72), "achieved_goal": np.zeros(3)})
    assert normalizer_path("run/final_model.zip").as_posix() == "run/final_model.normalize.json"


def _small_lift(tmp_path, **kw) -> PolicyTrainConfig:
    # The Lift-v0 zoo recipe (normalize, curricula, HER) at toy size.
    base = dict(
        env="ambigrasp/Lift-v0",
        algo="sac",
        object="box",
        total_timesteps=240,
        learning_starts=100,
        buffer_size=2_000,
        batch_size=16,
        net_arch="16",
        checkpoint_freq=120,
        eval_episodes=1,
        eval_freq=120,
        curve_episodes=1,
        tensorboard=False,
        progress=False,
        out=str(tmp_path),
    )
    base.update(kw)
    return PolicyTrainConfig(**base)


def test_a_normalised_run_saves_resumes_and_evaluates_through_its_statistics(tmp_path):
    cfg = _small_lift(tmp_path)
    assert cfg.resolved().normalize is True  # the zoo's Lift-v0 entry
    result = train(cfg)
    run = result.run_dir
    final = ObservationNormalizer.load(normalizer_path(result.model_path))
    for steps in (120, 240):
        ckpt = run / "checkpoints" / f"model_{steps}_steps.zip"
        assert ckpt.is_file() and normalizer_path(ckpt).is_file()
    # One running count per observation the training env returned: the first reset and one
    # per step (an auto-reset's first observation replaces the last one), + SB3's initial 1e-4.
    assert final.stats["observation"].count == pytest.approx(1 + 240 + 1e-4)
    at_120 = ObservationNormalizer.load(normalizer_path(run / "checkpoints/model_120_steps.zip"))
    assert at_120.stats["observation"].count == pytest.approx(1 + 120 + 1e-4)
    assert json.loads((run / "config.json").read_text())["normalize"] is True

    # A resume puts the checkpoint's statistics back into the new training env.
    env = make_train_env(cfg)
    try:
        found = latest_checkpoint(run)
        assert found is not None and found[1] == 240
        model = _load_for_resume(cfg.resolved(), found[0], found[1], env)
        assert isinstance(env, VecNormalize)
        np.testing.assert_array_equal(
            env.obs_rms["observation"].mean, final.stats["observation"].mean
        )
        assert model.get_vec_normalize_env() is env
    finally:
        env.close()

    # eval-policy's loader acts through the statistics: the action is the model's on the
    # normalised observation, not on the raw one.
    lift = gym.make("ambigrasp/Lift-v0", object="box")
    try:
        obs, _ = lift.reset(seed=5)
        act = load_policy_for_env(result.model_path, lift)
        from stable_baselines3 import SAC

        from ambigrasp.policies.rl import custom_objects

        sac = SAC.load(result.model_path, device="cpu", custom_objects=custom_objects(acting=True))
        np.testing.assert_allclose(
            act(obs), sac.predict(final.normalize(obs), deterministic=True)[0], atol=1e-6
        )
        assert not np.allclose(act(obs), sac.predict(obs, deterministic=True)[0], atol=1e-3)
        normalizer_path(result.model_path).unlink()
        with pytest.raises(ValueError, match=r"trained on normalised observations.*missing"):
            load_policy_for_env(result.model_path, lift)
    finally:
        lift.close()
    curve = json.loads((run / "curve.json").read_text())
    assert curve["steps"] == [0, 120, 240]


def test_resuming_a_normalised_run_without_its_statistics_is_an_error(tmp_path):
    cfg = _small_lift(tmp_path, total_timesteps=120, eval_episodes=0, eval_freq=0)
    result = train(cfg)
    ckpt = result.run_dir / "checkpoints" / "model_120_steps.zip"
    normalizer_path(ckpt).unlink()
    with pytest.raises(ValueError, match=r"cannot resume .*model_120_steps.zip with normalize"):
        train(_small_lift(tmp_path, total_timesteps=240, resume=True, eval_freq=0))
