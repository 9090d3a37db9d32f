"""Loading trained SB3 grasp policies for evaluation (``ambigrasp eval-policy --policy PATH``).

SB3 ``.zip`` files are SB3's own format: beside the torch weights they hold data serialised with
cloudpickle (schedules, ``policy_kwargs``, spaces), and loading one runs that pickled code. Load
only checkpoints from your own runs, never files from someone you do not trust. A policy to
share or receive is the exported one, ``<stem>.json`` + ``<stem>.safetensors``
(:mod:`ambigrasp.policies.export`; train-policy writes ``final_model.{json,safetensors}``,
``ambigrasp export-policy`` converts a zip): :func:`load_policy_for_env` takes either.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm

AlgoName = Literal["ppo", "sac"]
"""The algorithms ``ambigrasp train-policy`` trains and ``eval-policy`` loads (the keys of
:data:`ALGORITHMS`; ``PolicyTrainConfig.algo``'s closed set)."""
ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
"""SB3 class of each :data:`AlgoName`."""
RUN_CONFIG_NAME = "config.json"


def algorithm_of(path: str | Path) -> str:
    """Name ("ppo" / "sac") of the algorithm that saved the SB3 zip at ``path``.

    Read from the run's ``config.json`` when the zip sits in (or under) a run folder, else from
    the module of the policy class recorded in the zip's JSON ``data`` entry.
    """
    path = Path(path)
    for folder in (path.parent, path.parent.parent):
        cfg = folder / RUN_CONFIG_NAME
        if cfg.is_file():
            algo = json.loads(cfg.read_text()).get("algo")
            if algo in ALGORITHMS:
                return str(algo)
    with zipfile.ZipFile(path) as zf:
        data = json.loads(zf.read("data"))
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for name in ALGORITHMS:
        if f".{name}." in module:
            return name
    raise ValueError(
        f"cannot tell which algorithm saved {path} (policy module {module!r}); "
        f"expected one of {list(ALGORITHMS)}"
    )


def custom_objects(learning_rate: float | None = None, acting: bool = False) -> dict[str, Any]:
    """``custom_objects`` for ``Algo.load``: replace the pickled schedules (which may not
    unpickle across Python/SB3 versions) by constants; nothing else is needed to act.

    ``acting``: the model only acts (evaluation): an off-policy model gets a one-transition
    plain replay buffer instead of its own (SB3 cannot build a ``HerReplayBuffer`` without the
    training env, and a 400k-transition buffer would be allocated for nothing).
    """
    objs: dict[str, Any] = {"lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.2}
    if acting:
        objs.update(replay_buffer_class=None, replay_buffer_kwargs={}, buffer_size=1)
    if learning_rate is not None:
        objs["learning_rate"] = learning_rate
        objs["lr_schedule"] = lambda _: learning_rate
    return objs


def load_model(path: str | Path, env: gym.Env | None = None, **kwargs: Any) -> BaseAlgorithm:
    """Load an SB3 policy zip saved by ``ambigrasp train-policy`` (see the module warning)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"policy checkpoint {path} does not exist (expected an SB3 .zip)")
    algo = ALGORITHMS[algorithm_of(path)]
    return algo.load(path, env=env, device="cpu", **kwargs)


def load_policy_for_env(
    path: str | Path, env: gym.Env, deterministic: bool = True
) -> Callable[[dict[str, np.ndarray]], np.ndarray]:
    """A callable observation -> action for ``env`` from a trained policy: an SB3 zip, or an
    exported ``<stem>.json`` / ``<stem>.safetensors`` (:func:`~.export.load_policy`, nothing
    unpickled).

    Raises ValueError when the policy's action or observation space does not match the env's
    (e.g. a ``world``-frame policy on an ``object``-frame env). A policy trained on normalised
    observations (``train-policy --normalize``) acts through the statistics saved beside it
    (``<policy>.normalize.json``); a run whose ``config.json`` says it normalised but has no
    statistics beside the zip is an error.
    """
    from ambigrasp.policies.export import is_exported, load_policy

    if is_exported(path):
        exported = load_policy(path, env)

        def act_exported(obs: dict[str, np.ndarray]) -> np.ndarray:
            return exported.act(obs, deterministic=deterministic)

        return act_exported

    from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

    model = load_model(path, custom_objects=custom_objects(acting=True))
    stats = normalizer_path(path)
    norm = ObservationNormalizer.load(stats) if stats.is_file() else None
    if norm is None and _run_normalized(Path(path)):
        raise ValueError(
            f"{path} was trained on normalised observations (its run's {RUN_CONFIG_NAME} says "
            f"normalize: true) but {stats} is missing"
        )
    if model.action_space.shape != env.action_space.shape:
        raise ValueError(
            f"{path} acts in a {model.action_space.shape} action space but the env's is "
            f"{env.action_space.shape} (check action_frame)"
        )
    keys_model = set(getattr(model.observation_space, "spaces", {}))
    keys_env = set(getattr(env.observation_space, "spaces", {}))
    if keys_model != keys_env:
        raise ValueError(
            f"{path} was trained on observation keys {sorted(keys_model)}, the env has "
            f"{sorted(keys_env)}"
        )

    def act(obs: dict[str, np.ndarray]) -> np.ndarray:
        seen = norm.normalize(obs) if norm is not None else obs
        action, _ = model.predict(seen, deterministic=deterministic)
        return np.asarray(action, dtype=np.float32)

    return act


def _run_normalized(path: Path) -> bool:
    """Whether the run folder holding ``path`` (its parent, or grandparent for a checkpoint)
    trained with ``normalize`` on."""
    for folder in (path.parent, path.parent.parent):
        cfg = folder / RUN_CONFIG_NAME
        if cfg.is_file():
            return bool(json.loads(cfg.read_text()).get("normalize"))
    return False
