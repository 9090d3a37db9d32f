"""Clients we did not write: the RL Zoo hyperparameter files and SubprocVecEnv."""

from __future__ import annotations

import ast
import re
from importlib.resources import files
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ambigrasp

ZOO = Path(str(files("ambigrasp.assets"))) / "zoo"


def _load_zoo_yaml(path: Path) -> dict:
    """PyYAML when installed; else a parser for the two-level subset these files use."""
    try:
        import yaml
    except ImportError:
        yaml = None
    if yaml is not None:
        return yaml.safe_load(path.read_text())
    out: dict = {}
    current = None
    for line in path.read_text().splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if not line.startswith(" "):
            current = out.setdefault(line.rstrip(":"), {})
            continue
        key, value = re.match(r"^\s+(\w+):\s*(.*)$", line).groups()
        value = value.replace("!!float ", "")
        try:
            current[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            current[key] = value
    return out


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_zoo_files_name_our_ids_and_valid_arguments(algo):
    from stable_baselines3 import PPO, SAC

    conf = _load_zoo_yaml(ZOO / f"{algo}.yml")
    assert "ambigrasp/Grasp-v0" in conf
    assert set(conf) <= set(ambigrasp.ENV_IDS)
    cls = {"ppo": PPO, "sac": SAC}[algo]
    import inspect

    accepted = set(inspect.signature(cls.__init__).parameters)
    for env_id, hp in conf.items():
        zoo_only = {"n_timesteps", "n_envs", "policy", "normalize", "env_wrapper", "env_kwargs"}
        assert set(hp) - zoo_only <= accepted, (env_id, set(hp) - zoo_only - accepted)
        assert float(hp["n_timesteps"]) > 0
        if isinstance(hp.get("policy_kwargs"), str):
            kwargs = eval(hp["policy_kwargs"])  # the zoo evaluates this string too
            assert isinstance(kwargs, dict)


def test_zoo_files_are_package_data():
    import tomllib

    root = Path(__file__).resolve().parents[2]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["ambigrasp.assets"]
    assert "**/*.yml" in globs
    assert (ZOO / "ppo.yml").is_file() and (ZOO / "sac.yml").is_file()


def _make():
    import ambigrasp  # noqa: F401  (the worker process registers the ids)

    return gym.make("ambigrasp/Grasp-v0", object="box")


def test_subproc_vec_env_matches_single_envs():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = SubprocVecEnv([_make, _make])
    try:
        venv.seed(11)
        obs = venv.reset()
        actions = np.array([[0.1, -0.1, 0.2, 0.0], [0.0, 0.0, 0.0, 0.0]], dtype=np.float32)
        _next_obs, rewards, dones, infos = venv.step(actions)
    finally:
        venv.close()
    for i in range(2):
        env = _make()
        try:
            o, _ = env.reset(seed=11 + i)
            for k in o:
                np.testing.assert_array_equal(obs[k][i], o[k], err_msg=k)
            _, r, term, _, info = env.step(actions[i])
        finally:
            env.close()
        assert rewards[i] == r
        assert dones[i] == term
        assert infos[i]["is_success"] == info["is_success"]
        assert infos[i]["lift_height_m"] == pytest.approx(info["lift_height_m"])
