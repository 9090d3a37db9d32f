"""train-policy: config, --help, run names, training + resume, loading, eval-policy, guards."""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import pytest

import ambigrasp  # noqa: F401
from ambigrasp.cli import build_parser, main
from ambigrasp.policies.rl import algorithm_of, load_policy_for_env
from ambigrasp.policies.train import (
    TrainConfig,
    add_config_arguments,
    config_from_args,
    latest_checkpoint,
    require_registered,
    train,
)


def test_help_comes_from_the_config_fields(capsys):
    with pytest.raises(SystemExit):
        main(["train-policy", "--help"])
    text = capsys.readouterr().out
    for flag in ("--algo", "--her", "--total-timesteps", "--resume", "--action-frame"):
        assert flag in text
    assert "continue from the run folder's latest checkpoint" in text


def test_config_round_trips_through_argparse():
    p = argparse.ArgumentParser()
    add_config_arguments(p)
    args = p.parse_args(["--algo", "sac", "--seed", "3", "--no-tensorboard", "--run-name", "x"])
    cfg = config_from_args(args)
    assert cfg == TrainConfig(algo="sac", seed=3, tensorboard=False, run_name="x")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(algo="dqn"), r"algo must be one of \['ppo', 'sac'\]"),
        (dict(perception="stereo"), "perception must be one of"),
        (dict(total_timesteps=0), "total_timesteps must be an int >= 1"),
        (dict(her=True), "her needs algo='sac'"),
        (dict(gamma=1.5), r"gamma must be in \[0, 1\]"),
        (dict(bc_episodes=-1), "bc_episodes must be an int >= 0, got -1"),
        (dict(bc_episodes=8, algo="sac"), "bc_episodes needs algo='ppo' on ambigrasp/Grasp-v0"),
    ],
)
def test_bad_config_names_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kwargs)


def test_run_names_encode_env_perception_frame_algo_seed():
    assert TrainConfig(perception="multi").default_run_name() == "Grasp-v0__multi__ppo__s0"
    cfg = TrainConfig(algo="sac", action_frame="object", seed=2)
    assert cfg.default_run_name() == "Grasp-v0__oracle__object__sac__s2"


def test_unregistered_env_is_a_clear_error():
    with pytest.raises(ValueError, match=r"not registered.*registered: \[.ambigrasp/"):
        require_registered("ambigrasp/Nope-v0")


def test_her_needs_a_goal_env(tmp_path):
    cfg = TrainConfig(algo="sac", her=True, object="box", out=str(tmp_path), progress=False)
    with pytest.raises(ValueError, match="her needs a goal-Dict env"):
        train(cfg)


def test_train_resume_and_evaluate(tmp_path):
    base = dict(
        object="box",
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        checkpoint_freq=32,
        out=str(tmp_path),
        progress=False,
        eval_episodes=0,
    )
    first = train(TrainConfig(total_timesteps=64, **base))
    run = first.run_dir
    assert run.name == "Grasp-v0__oracle__ppo__s0"
    assert latest_checkpoint(run)[1] == 64
    assert (run / "final_model.zip").is_file()
    assert any(p.name.startswith("events.out.tfevents") for p in run.rglob("*"))
    with pytest.raises(ValueError, match="pass --resume"):
        train(TrainConfig(total_timesteps=64, **base))
    base["eval_episodes"] = 2
    second = train(
        TrainConfig(total_timesteps=96, resume=True, json=str(tmp_path / "e.json"), **base)
    )
    assert second.resumed_from is not None and second.resumed_from.name == "model_64_steps.zip"
    assert second.timesteps == 96
    payload = json.loads((tmp_path / "e.json").read_text())
    assert set(payload["per_object"]) == {"box"}
    assert set(payload["per_object"]["box"]) == {"success_rate", "episodes", "ci95"}
    assert algorithm_of(second.model_path) == "ppo"

    env = gym.make("ambigrasp/Grasp-v0", object="box")
    act = load_policy_for_env(second.model_path, env)
    obs, _ = env.reset(seed=0)
    a = act(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1.0 + 1e-6)
    env.close()
    wrong = gym.make("ambigrasp/Grasp-v0", object="box", action_frame="object")
    with pytest.raises(ValueError, match="action space"):
        load_policy_for_env(second.model_path, wrong)
    wrong.close()

    out = tmp_path / "eval.json"
    rc = main(
        [
            "eval-policy",
            "--policy",
            str(second.model_path),
            "--objects",
            "box",
            "--episodes",
            "1",
            "--quiet",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    assert json.loads(out.read_text())["per_object"]["box"]["episodes"] == 1


def test_sac_trains_a_few_steps(tmp_path):
    cfg = TrainConfig(
        algo="sac",
        object="cube",
        total_timesteps=24,
        learning_starts=8,
        batch_size=8,
        buffer_size=100,
        out=str(tmp_path),
        progress=False,
        eval_episodes=0,
        checkpoint_freq=0,
        extractor="set",
        features_dim=16,
    )
    result = train(cfg)
    assert result.timesteps == 24
    assert algorithm_of(result.model_path) == "sac"


def test_cli_lists_the_new_subcommands():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert {"train-policy", "ablate", "eval-policy"} <= set(sub.choices)


def test_behaviour_cloning_copies_the_scripted_planner(tmp_path):
    """The warm start fits the PPO policy's mean to the planner's successful actions (its
    deterministic actions then match them closely), sets the std from the residuals (floored
    at 0.05), and is recorded in bc.json; PPO then trains from there."""
    from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy
    from ambigrasp.policies.train import collect_demonstrations

    cfg = TrainConfig(
        object="box", perception="oracle", total_timesteps=8, n_steps=8, batch_size=8,
        bc_episodes=12, bc_epochs=150, out=str(tmp_path), checkpoint_freq=0, eval_episodes=0,
        tensorboard=False, progress=False,
    )  # fmt: skip
    obs, actions, episodes = collect_demonstrations(cfg)
    assert episodes == 12 and len(actions) == 12  # the oracle planner wins every episode
    env = gym.make("ambigrasp/Grasp-v0", object="box")
    expert = AmbiguityAwareGraspPolicy(env.unwrapped.class_names)
    o, _ = env.reset(seed=cfg.bc_seed + 3)
    np.testing.assert_allclose(actions[3], expert.predict(o), atol=1e-6)
    result = train(cfg)
    bc = json.loads((result.run_dir / "bc.json").read_text())
    assert bc["demonstrations"] == 12 and bc["action_mse"] < 0.2 * bc["action_mse_first_epoch"]
    assert min(bc["std"]) >= 0.05 - 1e-9
    from ambigrasp.policies.rl import load_model

    model = load_model(result.model_path)
    predicted = np.stack(
        [model.predict({k: v[i] for k, v in obs.items()}, deterministic=True)[0] for i in range(12)]
    )
    assert np.mean((predicted - actions) ** 2) < 0.05  # still the planner's after 8 PPO steps
    env.close()


def test_sac_checkpoints_keep_only_the_newest_replay_buffer(tmp_path):
    """A SAC buffer is pickled at its allocated size at every checkpoint; only the newest is
    kept (the one a resume reads), every model checkpoint stays."""
    from stable_baselines3 import SAC

    from ambigrasp.policies.train import LatestBufferCheckpointCallback

    model = SAC("MlpPolicy", "Pendulum-v1", buffer_size=500, learning_starts=10, seed=0)
    callback = LatestBufferCheckpointCallback(
        save_freq=20, save_path=str(tmp_path), name_prefix="model", save_replay_buffer=True
    )
    model.learn(total_timesteps=60, callback=callback)
    assert sorted(p.name for p in tmp_path.glob("model_*_steps.zip")) == [
        "model_20_steps.zip",
        "model_40_steps.zip",
        "model_60_steps.zip",
    ]
    assert [p.name for p in tmp_path.glob("*.pkl")] == ["model_replay_buffer_60_steps.pkl"]
