"""train-policy's hyperparameters default to the shipped RL Zoo files: the config it builds
and the SB3 model it builds hold the values RL Baselines3 Zoo reads from the same file.

The zoo's view comes from rl_zoo3 itself (``ExperimentManager.read_hyperparameters`` and
``_preprocess_hyperparams``) when it is installed; without it, from ``yaml.safe_load`` (what
the zoo calls) plus ``eval`` of the strings the zoo evaluates, as the zoo does.
"""

from __future__ import annotations

import argparse
import dataclasses

import gymnasium as gym
import pytest

import ambigrasp  # noqa: F401  (registers the ids)
from ambigrasp.cli import build_parser, main
from ambigrasp.policies import zoo
from ambigrasp.policies.train import (
    HYPERPARAMETERS,
    PolicyTrainConfig,
    build_model,
    config_from_args,
    fallback,
    make_train_env,
    policy_kwargs,
)

# zoo keys that are config fields of the same name
_SAME_NAME = {
    "learning_rate", "batch_size", "gamma", "n_steps", "n_epochs", "gae_lambda", "ent_coef",
    "clip_range", "buffer_size", "learning_starts", "tau", "train_freq", "gradient_steps",
}  # fmt: skip


def _zoo_view(algo: str, env_id: str) -> tuple[dict, dict, int, int, dict]:
    """(raw entry, entry as the zoo passes it to the algorithm, n_envs, n_timesteps, the env
    settings: ``normalize_kwargs`` ({} without normalize), ``env_kwargs`` and
    ``eval_env_kwargs`` as the zoo builds its training and evaluation envs with them)."""
    path = zoo.zoo_path(algo)
    try:
        from rl_zoo3.exp_manager import ExperimentManager
    except ImportError:
        import yaml
        from stable_baselines3 import HerReplayBuffer  # noqa: F401  (the zoo's eval namespace)

        raw = yaml.safe_load(path.read_text())[env_id]
        drop = ("n_envs", "n_timesteps", "normalize", "env_kwargs")
        processed = {k: v for k, v in raw.items() if k not in drop}
        for key in ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs"):
            if isinstance(processed.get(key), str):
                processed[key] = eval(processed[key])  # what the zoo does with these strings
        normalize = raw.get("normalize", False)
        env = {
            "normalize_kwargs": eval(normalize) if isinstance(normalize, str) else {},
            "env_kwargs": dict(raw.get("env_kwargs", {})),
            "eval_env_kwargs": {},  # the zoo's, without --eval-env-kwargs / --env-kwargs
        }
        return dict(raw), processed, int(raw.get("n_envs", 1)), int(raw["n_timesteps"]), env
    manager = ExperimentManager(argparse.Namespace(), algo, env_id, "unused", config=str(path))
    raw, _ = manager.read_hyperparameters()
    raw = dict(raw)
    processed = manager._preprocess_hyperparams(dict(raw))[0]
    env = {
        "normalize_kwargs": dict(manager.normalize_kwargs) if manager.normalize else {},
        "env_kwargs": dict(manager.env_kwargs),
        "eval_env_kwargs": dict(manager.eval_env_kwargs),
    }
    return raw, processed, int(manager.n_envs), int(manager.n_timesteps), env


def _train_policy_config(*flags: str) -> PolicyTrainConfig:
    """The config `ambigrasp train-policy FLAGS` trains with."""
    args = build_parser().parse_args(["train-policy", *flags])
    return config_from_args(args, PolicyTrainConfig).resolved()


@pytest.mark.parametrize(
    ("algo", "env_id"), [("ppo", "ambigrasp/Grasp-v0"), ("sac", "ambigrasp/Lift-v0")]
)
def test_train_policy_config_is_the_zoo_entry(algo, env_id):
    from ambigrasp.policies.train import env_kwargs

    cfg = _train_policy_config("--env", env_id, "--algo", algo)
    raw, processed, n_envs, n_timesteps, zoo_env = _zoo_view(algo, env_id)
    checked = {"policy", "n_envs", "n_timesteps", "policy_kwargs"}
    assert cfg.total_timesteps == n_timesteps
    assert cfg.n_envs == n_envs
    for key in set(raw) & _SAME_NAME:
        assert getattr(cfg, key) == raw[key], key
        checked.add(key)
    assert processed["policy"] == "MultiInputPolicy"
    # The policy_kwargs train-policy builds are the ones the zoo evaluates.
    assert policy_kwargs(cfg, gym.spaces.Dict({})) == processed["policy_kwargs"]
    if "replay_buffer_class" in raw:
        from stable_baselines3 import HerReplayBuffer

        assert processed["replay_buffer_class"] is HerReplayBuffer and cfg.her is True
        assert processed["replay_buffer_kwargs"] == {
            "n_sampled_goal": cfg.her_goals,
            "goal_selection_strategy": cfg.her_strategy,
        }
        checked |= {"replay_buffer_class", "replay_buffer_kwargs"}
    else:
        assert cfg.her is False
    # Observation normalisation: the VecNormalize the zoo wraps its training env in.
    norm = zoo_env["normalize_kwargs"]
    assert cfg.normalize is bool(norm)
    if norm:
        assert norm["norm_obs"] is True and norm["norm_reward"] is False
        assert cfg.clip_obs == norm.get("clip_obs", 10.0)
        checked.add("normalize")
    # The training env's kwargs are the zoo's env_kwargs; both evaluate on the registered task.
    ours_train, ours_eval = env_kwargs(cfg, training=True), env_kwargs(cfg)
    for key, value in zoo_env["env_kwargs"].items():
        got = ours_train[key]
        assert (list(got) if isinstance(got, tuple) else got) == value, key
        assert key not in ours_eval
        checked.add("env_kwargs")
    assert zoo_env["eval_env_kwargs"] == {}
    assert set(raw) <= checked, set(raw) - checked  # every zoo entry is honoured
    assert all(src == "zoo" for k, src in _sources(env_id, algo).items() if k in _zoo_fields(raw))


def _sources(env_id: str, algo: str) -> dict[str, str]:
    return PolicyTrainConfig(env=env_id, algo=algo).hyperparameter_sources()


def _zoo_fields(raw: dict) -> set[str]:
    names = {"n_timesteps": "total_timesteps"}
    return {names.get(k, k) for k in raw if names.get(k, k) in HYPERPARAMETERS}


@pytest.mark.parametrize(
    ("algo", "env_id"), [("ppo", "ambigrasp/Grasp-v0"), ("sac", "ambigrasp/Lift-v0")]
)
def test_the_model_matches_the_one_the_zoo_builds(algo, env_id):
    """The SB3 model train-policy builds has the hyperparameters of the model the zoo builds
    from the same entry (the replay buffer made small in both: 1e6 transitions would be
    allocated for nothing)."""
    from ambigrasp.policies.rl import ALGORITHMS

    small = ["--buffer-size", "512"] if algo == "sac" else []
    cfg = _train_policy_config(
        "--env", env_id, "--algo", algo, "--object", "box", "--no-tensorboard", *small
    )
    _, processed, _, _, _ = _zoo_view(algo, env_id)
    if algo == "sac":
        processed["buffer_size"] = 512
    venv = make_train_env(cfg)
    try:
        ours = build_model(cfg, venv, None)
        theirs = ALGORITHMS[algo](env=venv, device="cpu", seed=0, **processed)
        names = {
            "ppo": ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef"),
            "sac": ("buffer_size", "learning_starts", "batch_size", "gamma", "tau", "gradient_steps"),
        }[algo]  # fmt: skip
        for name in names:
            assert getattr(ours, name) == getattr(theirs, name), name
        assert ours.lr_schedule(1.0) == pytest.approx(theirs.lr_schedule(1.0))
        assert type(ours.policy.features_extractor) is type(theirs.policy.features_extractor)
        assert ours.policy_kwargs == theirs.policy_kwargs
        assert sum(p.numel() for p in ours.policy.parameters()) == sum(
            p.numel() for p in theirs.policy.parameters()
        )
        if algo == "ppo":
            assert ours.clip_range(1.0) == pytest.approx(theirs.clip_range(1.0))
        else:
            assert ours.train_freq == theirs.train_freq
            assert type(ours.replay_buffer) is type(theirs.replay_buffer)
            assert ours.replay_buffer.n_sampled_goal == theirs.replay_buffer.n_sampled_goal
    finally:
        venv.close()


def test_explicit_flags_win_over_the_zoo():
    cfg = _train_policy_config(
        "--env", "ambigrasp/Lift-v0", "--algo", "sac", "--batch-size", "32", "--no-her",
        "--learning-rate", "0.01", "--net-arch", "",
    )  # fmt: skip
    assert (cfg.batch_size, cfg.her, cfg.learning_rate, cfg.net_arch) == (32, False, 0.01, "")
    assert (cfg.gamma, cfg.tau, cfg.learning_starts) == (0.95, 0.05, 1000)  # still the zoo's
    raw = PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", batch_size=32, her=False)
    sources = raw.hyperparameter_sources()
    assert sources["batch_size"] == sources["her"] == "given"
    assert sources["gamma"] == "zoo" and sources["n_steps"] == "fallback"
    assert raw.default_run_name() == "Lift-v0__oracle__sac__s0"  # no HER: no "-her"
    assert PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac").default_run_name() == (
        "Lift-v0__oracle__sac-her__s0"
    )


def test_an_env_without_a_zoo_entry_takes_the_fallbacks():
    cfg = PolicyTrainConfig(env="ambigrasp/ActiveGrasp-v0", algo="ppo")
    assert set(cfg.hyperparameter_sources().values()) == {"fallback"}
    resolved = cfg.resolved()
    assert all(getattr(resolved, n) == fallback(n) for n in HYPERPARAMETERS)
    assert resolved.resolved() is resolved


def test_help_says_where_each_default_comes_from(capsys):
    with pytest.raises(SystemExit):
        main(["train-policy", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "assets/zoo/<algo>.yml's entry for --env: ppo Grasp-v0 256; else 256" in text
    assert "sac Grasp-v0 256, sac Lift-v0 256; else 64" in text  # --batch-size
    assert "--n-steps N_STEPS PPO: rollout steps per env per update (default: assets/zoo" in text
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub.choices["train-policy"]._actions}
    for name in HYPERPARAMETERS:  # every one says where its default comes from
        assert helps[name].count("(default: ") == 1, name
        assert "(default: None)" not in helps[name], name


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"n_timesteps": 1e3, "frame_stack": 4}, r"no setting for \['frame_stack'\]"),
        ({"n_timesteps": 1e3, "normalize": True}, "true makes the zoo normalise rewards"),
        (
            {"normalize": "dict(norm_obs=True)"},
            "norm_obs must be True and norm_reward given as False",
        ),
        ({"normalize": "dict(norm_obs=True, norm_reward=False, gamma=0.9)"}, "no setting for"),
        ({"env_kwargs": {"perception_interval": 5}}, r"no setting for \['perception_interval'\]"),
        ({"env_kwargs": {"goal_height_m": [0.0, 0.3]}}, r"goal_height_m must be \[low, 0.18\]"),
        ({"env_kwargs": "dict(in_hand_start_prob=0.5)"}, "env_kwargs must be a mapping"),
        ({"n_timesteps": 1e3, "learning_rate": "lin_3e-4"}, "schedules are not supported"),
        ({"n_timesteps": 1e3, "n_steps": 64.5}, "n_steps must be an integer"),
        ({"policy": "CnnPolicy"}, "policy must be 'MultiInputPolicy'"),
        (
            {"policy_kwargs": "dict(features_extractor_class=__import__('x').Y)"},
            "features_extractor_class must be ambigrasp.policies.extractor",
        ),
        (
            {
                "policy_kwargs": "dict(features_extractor_class=__import__("
                "'ambigrasp.policies.extractor', fromlist=['RobustPoseExtractor'])"
                ".RobustPoseExtractor, features_extractor_kwargs=dict(features_dim=64))"
            },
            "features_dim needs a learned features_extractor_class",
        ),
        ({"policy_kwargs": "dict(net_arch=__import__('os').system('true'))"}, "cannot read"),
        ({"policy_kwargs": "dict(net_arch=dict(pi=[64], vf=[64]))"}, "net_arch must be a list"),
        ({"replay_buffer_class": "DictReplayBuffer"}, "must be 'HerReplayBuffer'"),
    ],
)
def test_zoo_values_train_policy_cannot_honour_are_errors(monkeypatch, entry, match):
    monkeypatch.setattr(zoo, "zoo_entry", lambda env_id, algo: dict(entry))
    with pytest.raises(ValueError, match=match):
        zoo.zoo_hyperparameters("ambigrasp/Grasp-v0", "ppo")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(net_arch="64,x"), "net_arch must be a comma list of positive layer sizes"),
        (dict(tau=0.0), r"tau must be in \(0, 1\], got 0.0"),
        (dict(her_strategy="random"), "her_strategy must be one of"),
        (dict(eval_freq=-1), "eval_freq must be an int >= 0"),
        (dict(curve_episodes=0), "curve_episodes must be an int >= 1, got 0"),
    ],
)
def test_bad_hyperparameters_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PolicyTrainConfig(**kwargs)


def test_lift_training_envs_start_in_hand_and_evaluation_envs_as_registered():
    from ambigrasp.policies.train import env_kwargs

    lift = PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", in_hand_start=0.5)
    assert env_kwargs(lift, training=True)["in_hand_start_prob"] == 0.5
    assert "in_hand_start_prob" not in env_kwargs(lift)  # evaluation, curves
    off = PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", in_hand_start=0.0)
    assert "in_hand_start_prob" not in env_kwargs(off, training=True)
    # Unset, the zoo's recipe (assets/zoo/sac.yml env_kwargs): in-hand starts, goals 0-18 cm.
    zoo_kwargs = env_kwargs(PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac"), training=True)
    assert zoo_kwargs["in_hand_start_prob"] == 0.5 and zoo_kwargs["goal_height_m"] == (0.0, 0.18)
    registered = PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", goal_height_low=0.18)
    assert "goal_height_m" not in env_kwargs(registered, training=True)
    env = make_train_env(PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", in_hand_start=1.0))
    try:
        env.reset()
        assert env.get_attr("_in_hand_prob") == [1.0]
    finally:
        env.close()
    # Grasp-v0 has no such start: asking for one is an error.
    assert "in_hand_start_prob" not in env_kwargs(PolicyTrainConfig(), training=True)
    with pytest.raises(ValueError, match=r"Grasp-v0 has no training curriculum.*in_hand_start=0.3"):
        env_kwargs(PolicyTrainConfig(in_hand_start=0.3), training=True)
    with pytest.raises(ValueError, match=r"no training curriculum 'goal_height_m'.*=0.05"):
        env_kwargs(PolicyTrainConfig(goal_height_low=0.05), training=True)
    with pytest.raises(ValueError, match=r"goal_height_low must be in \[0, 0.18\], got 0.3"):
        PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", goal_height_low=0.3)
    both = PolicyTrainConfig(
        env="ambigrasp/Lift-v0", algo="sac", in_hand_start=0.5, pregrasp_start=0.3
    )
    assert env_kwargs(both, training=True)["pregrasp_start_prob"] == 0.3
    assert "pregrasp_yaw_offset_rad" not in env_kwargs(both, training=True)
    turned = dataclasses.replace(both, pregrasp_yaw_offset=0.5)
    assert env_kwargs(turned, training=True)["pregrasp_yaw_offset_rad"] == 0.5
    assert "pregrasp_yaw_offset_rad" not in env_kwargs(turned)  # evaluation: the registered task
    with pytest.raises(ValueError, match=r"pregrasp_yaw_offset must be in \[0, 1.5708\], got 2"):
        dataclasses.replace(both, pregrasp_yaw_offset=2)
    with pytest.raises(ValueError, match=r"in_hand_start \+ pregrasp_start must be <= 1"):
        PolicyTrainConfig(
            env="ambigrasp/Lift-v0", algo="sac", in_hand_start=0.5, pregrasp_start=0.6
        )
    with pytest.raises(ValueError, match=r"in_hand_start must be in \[0, 1\], got 1.5"):
        PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", in_hand_start=1.5)


def test_the_robust_pose_extractor_reads_as_extractor_pose(monkeypatch):
    text = (
        "dict(features_extractor_class=__import__('ambigrasp.policies.extractor', "
        "fromlist=['RobustPoseExtractor']).RobustPoseExtractor, net_arch=[64, 64])"
    )
    monkeypatch.setattr(zoo, "zoo_entry", lambda env_id, algo: {"policy_kwargs": text})
    got = zoo.zoo_hyperparameters("ambigrasp/Lift-v0", "sac")
    assert got["extractor"] == "pose" and got["net_arch"] == "64,64"
    assert "features_dim" not in got


def test_hand_frame_axes_reach_every_lift_env_and_only_lift():
    """The observation key is asked of the training, evaluation and curve envs alike (a policy
    trained with it needs it wherever it acts); Grasp-v0 has no such key."""
    from ambigrasp.policies.train import env_kwargs

    cfg = PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", hand_frame_axes=True)
    assert env_kwargs(cfg, training=True)["hand_frame_axes"] is True
    assert env_kwargs(cfg)["hand_frame_axes"] is True
    off = env_kwargs(dataclasses.replace(cfg, hand_frame_axes=False))
    assert off["hand_frame_axes"] is False
    # Unset (train-policy's default): no kwarg, so every env gets the env's default, the key.
    unset = dataclasses.replace(cfg, hand_frame_axes=None)
    assert "hand_frame_axes" not in env_kwargs(unset, training=True)
    assert "hand_frame_axes" not in env_kwargs(unset)
    assert PolicyTrainConfig().hand_frame_axes is None
    assert "hand_frame_axes" not in env_kwargs(PolicyTrainConfig())  # Grasp-v0: nothing asked
    env = gym.make(cfg.env, **env_kwargs(cfg))
    try:
        assert "object_axes_hand" in env.observation_space.spaces
    finally:
        env.close()
    with pytest.raises(ValueError, match=r"Grasp-v0 has no 'hand_frame_axes' kwarg"):
        env_kwargs(PolicyTrainConfig(hand_frame_axes=True))
    with pytest.raises(ValueError, match=r"hand_frame_axes must be True, False or None .*'yes'"):
        PolicyTrainConfig(env="ambigrasp/Lift-v0", algo="sac", hand_frame_axes="yes")  # type: ignore[arg-type]
