"""Exported policies (safetensors + JSON): train-policy writes them, they act as the SB3 model
does, loading unpickles nothing, and bad files are refused with the value and what is allowed."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest

import ambigrasp  # noqa: F401
from ambigrasp.cli import main
from ambigrasp.policies.export import (
    FORMAT,
    convert_zip,
    exported_paths,
    exported_run_settings_of,
    load_policy,
)
from ambigrasp.policies.rl import custom_objects, load_model, load_policy_for_env
from ambigrasp.policies.train import PolicyTrainConfig, train


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    cfg = PolicyTrainConfig(
        object="box",
        total_timesteps=64,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        checkpoint_freq=32,
        out=str(out),
        progress=False,
        eval_episodes=0,
        tensorboard=False,
    )
    return train(cfg)


@pytest.fixture(scope="module")
def sac_lift_run(tmp_path_factory):
    """SAC + HER on Lift-v0 with the zoo's normalisation and the env's default hand-frame axes
    key."""
    out = tmp_path_factory.mktemp("sac")
    cfg = PolicyTrainConfig(
        env="ambigrasp/Lift-v0",
        algo="sac",
        object="box",
        total_timesteps=120,
        learning_starts=100,  # past the first episode: HER samples whole episodes
        batch_size=8,
        buffer_size=500,
        net_arch="16",
        out=str(out),
        progress=False,
        eval_episodes=0,
        checkpoint_freq=0,
        tensorboard=False,  # hand_frame_axes unset: the env's default, the key
    )
    return train(cfg)


def _observations(env_id: str, n: int, **kwargs):
    env = gym.make(env_id, object="box", **kwargs)
    try:
        obs = []
        for seed in range(n):
            o, _ = env.reset(seed=seed)
            obs.append(o)
            o, *_ = env.step(env.action_space.sample())
            obs.append(o)
        return obs
    finally:
        env.close()


def _guard_pickle(monkeypatch):
    """Make every unpickling entry point raise: the exported loader must not need one."""

    def refuse(*_a, **_k):
        raise AssertionError("an exported policy was unpickled")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    import torch

    monkeypatch.setattr(torch, "load", refuse)


def test_train_policy_writes_the_export_and_it_acts_as_the_zip(ppo_run, monkeypatch):
    json_path, tensor_path = exported_paths(ppo_run.model_path)
    assert json_path.name == "final_model.json" and tensor_path.name == "final_model.safetensors"
    doc = json.loads(json_path.read_text())
    assert doc["format"] == FORMAT and doc["version"] == 1 and doc["algo"] == "ppo"
    assert doc["timesteps"] == 64
    assert doc["run"]["env"] == "ambigrasp/Grasp-v0" and doc["run"]["action_frame"] == "world"
    assert doc["action_space"]["low"] == [-1.0] * 4
    model = load_model(ppo_run.model_path, custom_objects=custom_objects(acting=True))
    observations = _observations("ambigrasp/Grasp-v0", 3)
    want = [model.predict(o, deterministic=True)[0] for o in observations]
    _guard_pickle(monkeypatch)
    env = gym.make("ambigrasp/Grasp-v0", object="box")
    try:
        exported = load_policy(json_path, env)
        act = load_policy_for_env(tensor_path, env)  # either file names the export
    finally:
        env.close()
    for o, w in zip(observations, want, strict=True):
        np.testing.assert_allclose(exported.predict(o)[0], w, atol=1e-6)
        np.testing.assert_allclose(act(o), w, atol=1e-6)
    # The tensors are the policy's, value for value.
    for k, v in model.policy.state_dict().items():
        np.testing.assert_array_equal(exported.policy.state_dict()[k].numpy(), v.numpy())


def test_a_normalised_lift_policy_exports_with_its_statistics(sac_lift_run, monkeypatch):
    from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

    json_path, _ = exported_paths(sac_lift_run.model_path)
    doc = json.loads(json_path.read_text())
    assert doc["run"]["normalize"] is True and doc["run"]["hand_frame_axes"] is True
    assert "object_axes_hand" in doc["observation_space"]["spaces"]
    assert exported_run_settings_of(json_path)["hand_frame_axes"] is True
    # The export records what the env did; the run's config.json what was asked (unset).
    assert exported_run_settings_of(sac_lift_run.model_path)["hand_frame_axes"] is None
    stats = ObservationNormalizer.load(normalizer_path(sac_lift_run.model_path))
    model = load_model(sac_lift_run.model_path, custom_objects=custom_objects(acting=True))
    observations = _observations("ambigrasp/Lift-v0", 2, hand_frame_axes=True)
    want = [model.predict(stats.normalize(o), deterministic=True)[0] for o in observations]
    _guard_pickle(monkeypatch)
    env = gym.make("ambigrasp/Lift-v0", object="box", hand_frame_axes=True)
    try:
        act = load_policy_for_env(json_path, env)
    finally:
        env.close()
    for o, w in zip(observations, want, strict=True):
        np.testing.assert_allclose(act(o), w, atol=1e-6)
    plain = gym.make("ambigrasp/Lift-v0", object="box", hand_frame_axes=False)
    try:
        with pytest.raises(ValueError, match=r"trained with hand_frame_axes=True"):
            load_policy(json_path, plain)
    finally:
        plain.close()


def test_export_policy_converts_a_checkpoint_zip(ppo_run, tmp_path):
    ckpt = ppo_run.run_dir / "checkpoints" / "model_32_steps.zip"
    assert ckpt.is_file()
    written = convert_zip(ckpt, tmp_path / "shared" / "ppo32")
    assert [p.name for p in written] == ["ppo32.json", "ppo32.safetensors"]
    doc = json.loads(written[0].read_text())
    assert doc["timesteps"] == 32 and doc["run"]["algo"] == "ppo"
    model = load_model(ckpt, custom_objects=custom_objects(acting=True))
    o = _observations("ambigrasp/Grasp-v0", 1)[0]
    np.testing.assert_allclose(
        load_policy(written[0]).predict(o)[0], model.predict(o, deterministic=True)[0], atol=1e-6
    )
    assert main(["export-policy", "--policy", str(ckpt), "--out", str(tmp_path / "cli")]) == 0
    assert (tmp_path / "cli.json").is_file() and (tmp_path / "cli.safetensors").is_file()
    with pytest.raises(ValueError, match=r"allowed: an existing SB3 \.zip"):
        convert_zip(tmp_path / "cli.json")


def test_eval_policy_takes_the_exported_json(sac_lift_run, tmp_path):
    json_path, _ = exported_paths(sac_lift_run.model_path)
    out = tmp_path / "eval.json"
    argv = ["eval-policy", "--env", "ambigrasp/Lift-v0", "--policy", str(json_path)]
    argv += ["--objects", "box", "--episodes", "1", "--quiet", "--json", str(out)]
    assert main(argv) == 0  # the Lift env gets hand_frame_axes from the export's run settings
    assert json.loads(out.read_text())["per_object"]["box"]["episodes"] == 1


def _copy_export(run, tmp_path):
    json_path, tensor_path = exported_paths(run.model_path)
    dst_json, dst_tensors = tmp_path / "p.json", tmp_path / "p.safetensors"
    dst_json.write_bytes(json_path.read_bytes())
    dst_tensors.write_bytes(tensor_path.read_bytes())
    return dst_json, dst_tensors, json.loads(json_path.read_text())


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(version=99), r"format version 99; this ambigrasp reads version 1"),
        (lambda d: d.update(format="sb3"), r"format 'sb3'; allowed: 'ambigrasp-policy'"),
        (
            lambda d: d["constructor"].update(activation_fn={"class": "os.system"}),
            r"names class 'os.system'; allowed: \[",
        ),
        (
            lambda d: d.update(policy_class="builtins.eval"),
            r"policy class 'builtins.eval'; allowed: \[",
        ),
        (lambda d: d["tensors"].update(sha256="0" * 64), r"are not one export"),
        (
            lambda d: d["constructor"].update(net_arch={"pi": [8], "vf": [8]}),
            r"does not fit the network",
        ),
    ],
)
def test_bad_exports_are_refused_with_the_value(ppo_run, tmp_path, edit, match):
    dst_json, _, doc = _copy_export(ppo_run, tmp_path)
    edit(doc)
    dst_json.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=match):
        load_policy(dst_json)


def test_a_missing_or_foreign_tensor_file_is_refused(ppo_run, tmp_path):
    dst_json, dst_tensors, _ = _copy_export(ppo_run, tmp_path)
    dst_tensors.unlink()
    with pytest.raises(ValueError, match=r"p\.safetensors does not exist"):
        load_policy(dst_json)
    env = gym.make("ambigrasp/Grasp-v0", object="box", action_frame="object")
    try:
        with pytest.raises(ValueError, match="action space"):
            load_policy(exported_paths(ppo_run.model_path)[0], env)
    finally:
        env.close()
