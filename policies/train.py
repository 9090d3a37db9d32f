"""``ambigrasp train-policy``: SB3 PPO / SAC (+ HER on goal envs) on the ambigrasp ids.

Driven by one frozen :class:`PolicyTrainConfig` whose field docstrings (the string literal right
after each field) are the ``--help`` text, CleanRL style (:mod:`ambigrasp.perception.config_flags`,
the convention of every training entry point; the closed sets are ``Literal`` types defined
beside their owners). The hyperparameters left unset take the RL Baselines3 Zoo file's values
for the env (``assets/zoo/<algo>.yml``, :mod:`ambigrasp.policies.zoo`;
:meth:`PolicyTrainConfig.resolved`).
A run lives in ``<out>/<run name>/``:

    config.json              the resolved config (JSON) + hyperparameter_sources, written first
    checkpoints/*.zip        SB3 checkpoints every ``checkpoint_freq`` steps (``--resume``)
    tb_1/                    TensorBoard logs (``tensorboard --logdir <out>``; a resume appends):
                             SB3's, plus episode/* and perception/* (:mod:`.callbacks`)
    curve.json               the learning curve, with ``eval_freq > 0`` (:mod:`.curves`)
    final_model.zip          the trained policy, SB3's zip (pickled parts: your own runs only)
    final_model.safetensors  the same policy network as safetensors + JSON, nothing pickled
    final_model.json         (:mod:`.export`): the file to share; ``eval-policy --policy`` takes
                             either this or the zip
    *.normalize.json         with ``normalize`` (the Lift-v0 zoo recipe): the observation
                             statistics beside final_model.zip and every checkpoint, JSON
                             (:mod:`.normalization`); evaluation, curves and resumes use them
    eval.json                success per object, the ``eval-policy --json`` format

Run names encode env, perception, action frame (when not ``world``), algorithm and seed, e.g.
``Grasp-v0__multi__ppo__s0`` or ``Grasp-v0__oracle__object__sac__s1``.

``--seeds 0,1,2`` trains one run per seed into ``<out>/seed_<S>/`` (the same files) through
the sweep executor (``--workers N`` local processes, or ``--ray auto|ADDRESS``: one Ray task
per seed) and writes ``<out>/seeds.json``: every run and the success per object pooled over
the seeds; with ``eval_freq > 0`` also ``<out>/rl_curves.{json,csv,png}``, the seeds' curves.

SB3 ``.zip`` checkpoints (and SAC's replay-buffer ``.pkl``) contain pickled data (SB3 stores
some objects with cloudpickle): they are for resuming and evaluating your own runs only. The
file to share is the export, ``final_model.{json,safetensors}`` (:mod:`.export`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import json
import math
import re
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from ambigrasp.envs.base import PerceivedObjectEnv
from ambigrasp.envs.grasp import ActionFrame, RewardType
from ambigrasp.envs.lift import GOAL_HEIGHT_M
from ambigrasp.envs.perception_modes import PerceptionMode
from ambigrasp.perception import config_flags
from ambigrasp.policies.callbacks import EpisodeStatsCallback, EvalCurveCallback, TqdmCallback
from ambigrasp.policies.evaluate import EvalResult, evaluate_policy
from ambigrasp.policies.extractor import (
    HypothesisSetExtractor,
    RobustPoseExtractor,
    default_policy_kwargs,
)
from ambigrasp.policies.rl import ALGORITHMS, RUN_CONFIG_NAME, AlgoName, custom_objects

GOAL_KEYS = frozenset({"observation", "achieved_goal", "desired_goal"})
LIFT_ID = "ambigrasp/Lift-v0"
_CHECKPOINT_RE = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")
_CHECKPOINT_PREFIX = "model"


VecEnvName = Literal["dummy", "subproc"]
"""SB3 vector env classes of ``PolicyTrainConfig.vec_env``."""
ExtractorName = Literal["auto", "set", "flatten", "pose"]
"""Features extractors of ``PolicyTrainConfig.extractor`` (see :func:`policy_kwargs`)."""


def __getattr__(name: str) -> Any:
    # The policies' TrainConfig was renamed (perception.train had a TrainConfig too).
    if name == "TrainConfig":
        warnings.warn(
            "ambigrasp.policies.train.TrainConfig is deprecated: it is PolicyTrainConfig now "
            "(the estimator's is ambigrasp.perception.train.EstimatorTrainConfig)",
            DeprecationWarning,
            stacklevel=2,
        )
        return PolicyTrainConfig
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


HerStrategy = Literal["future", "final", "episode"]
"""HER goal-selection strategies of ``PolicyTrainConfig.her_strategy`` (SB3's names)."""

_FALLBACKS: dict[str, Any] = {
    "total_timesteps": 20_000,
    "n_envs": 1,
    "learning_rate": 3e-4,
    "batch_size": 64,
    "gamma": 0.99,
    "n_steps": 256,
    "n_epochs": 10,
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
    "clip_range": 0.2,
    "buffer_size": 100_000,
    "learning_starts": 100,
    "tau": 0.005,
    "train_freq": 1,
    "gradient_steps": 1,
    "her": False,
    "her_goals": 4,
    "her_strategy": "future",
    "extractor": "auto",
    "features_dim": 128,
    "net_arch": "",
    "normalize": False,
    "clip_obs": 10.0,
    "in_hand_start": 0.0,
    "pregrasp_start": 0.0,
    "pregrasp_yaw_offset": 0.0,
    "goal_height_low": GOAL_HEIGHT_M,
}
HYPERPARAMETERS: tuple[str, ...] = tuple(_FALLBACKS)
"""The fields whose default (None) is the zoo file's value: ``assets/zoo/<algo>.yml``'s entry
for ``env`` (:func:`ambigrasp.policies.zoo.zoo_hyperparameters`), else the fallback of
:func:`fallback`. :meth:`PolicyTrainConfig.resolved` fills them in."""


def fallback(name: str) -> Any:
    """The value of hyperparameter ``name`` where the zoo file has no entry for the env."""
    return _FALLBACKS[name]


def parse_net_arch(text: str) -> list[int]:
    """``"256,256"`` -> ``[256, 256]``; ``""`` -> ``[]`` (SB3's default network)."""
    parts = [p.strip() for p in text.split(",")] if text.strip() else []
    if not all(p.isdigit() and int(p) > 0 for p in parts):
        raise ValueError(
            f"net_arch must be a comma list of positive layer sizes (e.g. 256,256) or '' "
            f"(SB3's default), got {text!r}"
        )
    return [int(p) for p in parts]


@dataclass(frozen=True)
class PolicyTrainConfig:
    """Everything a policy training run depends on (also its ``--help``).

    The hyperparameters (:data:`HYPERPARAMETERS`) default to None: the value of the zoo file
    ``assets/zoo/<algo>.yml`` for ``env`` (what RL Baselines3 Zoo trains with), else a
    fallback; a value given here wins. :meth:`resolved` is the config with every one filled in
    (``train`` and ``build_model`` use it; a run's ``config.json`` records it).
    """

    env: str = "ambigrasp/Grasp-v0"
    """environment id"""
    algo: AlgoName = "ppo"
    """algorithm"""
    her: bool | None = None
    """HER replay (HerReplayBuffer) with SAC on goal envs"""
    her_goals: int | None = None
    """HER: relabelled goals per transition (n_sampled_goal)"""
    her_strategy: HerStrategy | None = None
    """HER: goal selection strategy"""
    object: str = "random"
    """object name, comma list, or 'random' (all)"""
    perception: PerceptionMode = "oracle"
    """perception mode"""
    checkpoint: str | None = None
    """estimator checkpoint stem for single/multi"""
    action_frame: ActionFrame = "world"
    """Grasp-v0 action frame"""
    reward_type: RewardType = "sparse"
    """env reward"""
    in_hand_start: float | None = None
    """Lift-v0 training envs only: probability that an episode starts with the object already held
    (the env's in_hand_start_prob, a start-state curriculum); evaluation and curve envs always
    start as registered"""
    pregrasp_start: float | None = None
    """Lift-v0 training envs only: probability that an episode starts with the open hand over the
    grasp (the env's pregrasp_start_prob); in_hand_start + pregrasp_start <= 1"""
    pregrasp_yaw_offset: float | None = None
    """Lift-v0 training envs only: the pregrasp start's hand yaw is the grasp's plus an offset
    uniform in +-this (rad, [0, pi/2]; the env's pregrasp_yaw_offset_rad), so that the start asks
    for the turn to the grasp"""
    goal_height_low: float | None = None
    """Lift-v0 training envs only: draw each episode's goal height uniformly in [goal_height_low,
    0.18] m (the env's goal_height_m; 0.18 is the registered goal: no curriculum); evaluation and
    curve envs always have the registered goal"""
    hand_frame_axes: bool | None = None
    """Lift-v0, every env (training, evaluation, curves): the perceived object's axes seen from
    the hand's yaw in the observation (the env's hand_frame_axes, key object_axes_hand); unset:
    the env's default (on)"""
    image_size: int = 128
    """perception image side (px)"""
    total_timesteps: int | None = None
    """env steps to train for"""
    seed: int = 0
    """seed of the algorithm and the training envs"""
    n_envs: int | None = None
    """parallel training envs"""
    vec_env: VecEnvName = "dummy"
    """vector env class"""
    learning_rate: float | None = None
    """Adam learning rate"""
    n_steps: int | None = None
    """PPO: rollout steps per env per update"""
    batch_size: int | None = None
    """minibatch size"""
    n_epochs: int | None = None
    """PPO: epochs per update"""
    gamma: float | None = None
    """discount factor"""
    gae_lambda: float | None = None
    """PPO: GAE lambda"""
    ent_coef: float | None = None
    """PPO: entropy coefficient"""
    clip_range: float | None = None
    """PPO: clipping range"""
    buffer_size: int | None = None
    """SAC: replay buffer size"""
    learning_starts: int | None = None
    """SAC: steps before learning"""
    tau: float | None = None
    """SAC: target-network update rate"""
    train_freq: int | None = None
    """SAC: env steps per update"""
    gradient_steps: int | None = None
    """SAC: gradient steps per update"""
    extractor: ExtractorName | None = None
    """features extractor: 'set' (DeepSets over the pose set), 'flatten' (SB3's CombinedExtractor),
    'pose' (Lift-v0: the hand state and the robust pose, without the mode slots), 'auto' (set
    where the observation has the pose-set keys)"""
    features_dim: int | None = None
    """'set' extractor output size"""
    net_arch: str | None = None
    """hidden layer sizes of the policy and value / Q networks, comma list (e.g. 256,256,256); '' =
    SB3's default"""
    normalize: bool | None = None
    """normalise the observations by running statistics of the training envs (SB3's VecNormalize,
    rewards left alone); the statistics are saved as JSON beside every checkpoint and the final
    model (<model>.normalize.json) and used wherever the policy acts"""
    clip_obs: float | None = None
    """normalize: clip the normalised observations to +-clip_obs"""
    bc_episodes: int = 0
    """PPO on Grasp-v0: pretrain the policy by behaviour cloning the successful actions of the
    scripted ambiguity-aware planner on this many episodes (0: none)"""
    bc_epochs: int = 300
    """behaviour-cloning epochs"""
    bc_seed: int = 300_000
    """demonstration episode i is reset with bc_seed + i"""
    out: str = "runs/policies"
    """parent folder of the run folders"""
    run_name: str | None = None
    """run folder name (default: env__perception__algo__sSEED)"""
    checkpoint_freq: int = 5_000
    """save an SB3 checkpoint every this many steps (0: never)"""
    resume: bool = False
    """continue from the run folder's latest checkpoint"""
    eval_episodes: int = 20
    """episodes per object evaluated at the end (0: none)"""
    eval_seed: int = 100_000
    """evaluation episode i (final and curve) is reset with eval_seed + i"""
    eval_freq: int = 0
    """learning curve: evaluate the deterministic policy every this many env steps (and at the start
    and the end) on curve_episodes episodes of a separate env, into the run's curve.json (0: no
    curve)"""
    curve_episodes: int = 20
    """episodes per learning-curve point (seeds eval_seed + i)"""
    stats_window: int = 100
    """finished training episodes the logged success rate and perception statistics cover
    (TensorBoard episode/* and perception/*)"""
    json: str | None = None
    """also write the evaluation JSON (eval-policy format) here"""
    tensorboard: bool = True
    """write TensorBoard logs"""
    progress: bool = True
    """show a progress bar"""
    threads: int = 1
    """torch CPU threads"""

    def __post_init__(self) -> None:
        # The closed sets: the Literal annotations.
        for name, allowed in config_flags.field_choices(type(self)).items():
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")
        # None: the zoo's value, checked when resolved.
        positive = ("total_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "bc_epochs")
        for name in (
            *positive,
            *("buffer_size", "features_dim", "threads", "image_size", "train_freq"),
            *("gradient_steps", "her_goals", "curve_episodes", "stats_window"),
        ):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        for name in ("checkpoint_freq", "eval_episodes", "learning_starts", "bc_episodes"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 0):
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        if not isinstance(self.eval_freq, int) or self.eval_freq < 0:
            raise ValueError(f"eval_freq must be an int >= 0 (0: no curve), got {self.eval_freq!r}")
        for name, low, high, low_open in (
            ("learning_rate", 0.0, None, True),
            ("clip_range", 0.0, None, True),
            ("tau", 0.0, 1.0, True),
            ("gamma", 0.0, 1.0, False),
            ("gae_lambda", 0.0, 1.0, False),
            ("ent_coef", 0.0, None, False),
            ("in_hand_start", 0.0, 1.0, False),
            ("pregrasp_start", 0.0, 1.0, False),
            ("pregrasp_yaw_offset", 0.0, math.pi / 2, False),
            ("goal_height_low", 0.0, GOAL_HEIGHT_M, False),
            ("clip_obs", 0.0, None, True),
        ):
            value = getattr(self, name)
            if value is None:
                continue
            bad = not isinstance(value, int | float) or isinstance(value, bool)
            bad = bad or value < low or (low_open and value == low)
            bad = bad or (high is not None and value > high)
            if bad:
                span = (
                    f"{'(' if low_open else '['}{low:g}, {'inf)' if high is None else f'{high:g}]'}"
                )
                raise ValueError(f"{name} must be in {span}, got {value!r}")
        if self.hand_frame_axes is not None and not isinstance(self.hand_frame_axes, bool):
            raise ValueError(
                f"hand_frame_axes must be True, False or None (the env's default), got "
                f"{self.hand_frame_axes!r}"
            )
        if self.net_arch is not None:
            parse_net_arch(self.net_arch)
        if self.bc_episodes and (self.algo != "ppo" or self.env != "ambigrasp/Grasp-v0"):
            raise ValueError(
                "bc_episodes needs algo='ppo' on ambigrasp/Grasp-v0 (the demonstrator is the "
                f"scripted grasp planner), got algo={self.algo!r}, env={self.env!r}"
            )
        if (self.in_hand_start or 0.0) + (self.pregrasp_start or 0.0) > 1.0:
            raise ValueError(
                f"in_hand_start + pregrasp_start must be <= 1, got {self.in_hand_start!r} + "
                f"{self.pregrasp_start!r}"
            )
        if self.her and self.algo != "sac":
            raise ValueError(
                f"her needs algo='sac' (HerReplayBuffer is off-policy), got {self.algo!r}"
            )
        if self.checkpoint is not None and self.perception == "oracle":
            raise ValueError(
                f"checkpoint={self.checkpoint!r} with perception='oracle', which uses none; "
                "allowed: a checkpoint with perception 'single' or 'multi', or none"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")

    def zoo_defaults(self) -> dict[str, Any]:
        """The hyperparameters of ``assets/zoo/<algo>.yml``'s entry for ``env`` ({} without
        one), as config field values."""
        from ambigrasp.policies.zoo import zoo_hyperparameters

        return zoo_hyperparameters(self.env, self.algo)

    def resolved(self) -> PolicyTrainConfig:
        """This config with every hyperparameter left None set: the zoo file's value for
        ``env`` and ``algo``, else the fallback (:func:`fallback`). Idempotent."""
        if all(getattr(self, n) is not None for n in HYPERPARAMETERS):
            return self
        zoo = self.zoo_defaults()
        filled = {n: zoo.get(n, _FALLBACKS[n]) for n in HYPERPARAMETERS if getattr(self, n) is None}
        return dataclasses.replace(self, **filled)

    def hyperparameter_sources(self) -> dict[str, str]:
        """Per hyperparameter, where :meth:`resolved` takes its value: ``"given"``, ``"zoo"``
        (``assets/zoo/<algo>.yml``'s entry for ``env``) or ``"fallback"``."""
        zoo = self.zoo_defaults()
        return {
            n: "given" if getattr(self, n) is not None else "zoo" if n in zoo else "fallback"
            for n in HYPERPARAMETERS
        }

    @property
    def objects(self) -> list[str]:
        """The ``object`` field split into names (``["random"]``: every object)."""
        return [t.strip() for t in self.object.split(",") if t.strip()]

    def default_run_name(self) -> str:
        """``<env>__<perception>[__<frame>]__<algo>[+her]__s<seed>``."""
        parts = [self.env.split("/")[-1], self.perception]
        if self.action_frame != "world":
            parts.append(self.action_frame)
        her = self.her if self.her is not None else self.resolved().her
        parts.append(self.algo + ("-her" if her else ""))
        parts.append(f"s{self.seed}")
        return "__".join(parts)

    @property
    def run_dir(self) -> Path:
        return Path(self.out) / (self.run_name or self.default_run_name())


# ------------------------------------------------------------------ argparse
def add_config_arguments(
    parser: argparse.ArgumentParser, cls: type = PolicyTrainConfig, **options: Any
) -> None:
    """Add one ``--flag`` per dataclass field (help and choices from the field, see
    :func:`ambigrasp.perception.config_flags.add_config_arguments`, which takes ``options``).
    For :class:`PolicyTrainConfig` the help of each hyperparameter says where its default
    comes from (:func:`hyperparameter_default_help`)."""
    config_flags.add_config_arguments(parser, cls, **options)
    if not (isinstance(cls, type) and issubclass(cls, PolicyTrainConfig)):
        return
    docs = config_flags.field_docs(cls)
    for action in parser._actions:
        if action.dest in HYPERPARAMETERS and action.default is None:
            text = f"{docs.get(action.dest, '')} {hyperparameter_default_help(action.dest)}"
            action.help = text.replace("%", "%%")


def hyperparameter_default_help(name: str) -> str:
    """``"(default: assets/zoo/<algo>.yml's entry for --env: ...; else X)"`` for
    hyperparameter ``name``, listing the zoo files' values."""
    from ambigrasp.policies.zoo import zoo_env_ids, zoo_hyperparameters

    found = []
    for algo in sorted(ALGORITHMS):
        for env_id in zoo_env_ids(algo):
            values = zoo_hyperparameters(env_id, algo)
            if name in values:
                found.append(f"{algo} {env_id.split('/')[-1]} {values[name]!r}")
    other = f"else {fallback(name)!r}"
    if not found:
        return f"(default: {fallback(name)!r}; the zoo files do not set it)"
    return f"(default: assets/zoo/<algo>.yml's entry for --env: {', '.join(found)}; {other})"


def config_from_args(
    args: argparse.Namespace | Mapping[str, Any], cls: type = PolicyTrainConfig
) -> Any:
    """Build the dataclass from parsed arguments (validated in ``__post_init__``)."""
    return config_flags.config_from_args(args, cls)


# -------------------------------------------------------------------- envs
def require_registered(env_id: str) -> None:
    """Raise a ValueError naming the registered ids when ``env_id`` is not one of them."""
    import ambigrasp  # noqa: F401  (registers the ids)

    if env_id in gym.registry:
        return
    ours = sorted(i for i in gym.registry if i.startswith("ambigrasp/"))
    extra = (
        f" ({LIFT_ID} is not part of this installation yet: envs/lift.py must register it)"
        if env_id == LIFT_ID
        else ""
    )
    raise ValueError(f"environment {env_id!r} is not registered{extra}; registered: {ours}")


def env_kwargs(
    cfg: PolicyTrainConfig, object_: str | list[str] | None = None, *, training: bool = False
) -> dict[str, Any]:
    """The kwargs ``gym.make(cfg.env, ...)`` gets: those the env's constructor accepts.

    A field the env does not take is dropped only when it has its default value; a non-default
    value the env cannot honour is an error. ``training``: the kwargs of the training envs,
    which add the curricula (``cfg.in_hand_start``, ``cfg.pregrasp_start``,
    ``cfg.pregrasp_yaw_offset``, ``cfg.goal_height_low``; ``cfg.resolved()``'s, so the zoo's ``env_kwargs``) where they
    differ from the registered task; every other env (evaluation, curves, demonstrations) is
    the registered task.
    """
    require_registered(cfg.env)
    cfg = cfg.resolved()
    objects = cfg.objects
    obj: str | list[str] = (
        object_ if object_ is not None else (objects[0] if len(objects) == 1 else objects)
    )
    wanted: dict[str, Any] = {
        "object": obj,
        "perception": cfg.perception,
        "checkpoint": cfg.checkpoint,
        "action_frame": cfg.action_frame,
        "reward_type": cfg.reward_type,
        "image_size": cfg.image_size,
    }
    if cfg.hand_frame_axes is not None:  # unset: the env's own default
        wanted["hand_frame_axes"] = cfg.hand_frame_axes
    curriculum: dict[str, str] = {}  # env kwarg -> config field
    if training:
        for name, field, value in (
            ("in_hand_start_prob", "in_hand_start", cfg.in_hand_start),
            ("pregrasp_start_prob", "pregrasp_start", cfg.pregrasp_start),
            ("pregrasp_yaw_offset_rad", "pregrasp_yaw_offset", cfg.pregrasp_yaw_offset),
        ):
            if value:
                wanted[name] = float(value)
                curriculum[name] = field
        low = cfg.goal_height_low
        if low is not None and low < GOAL_HEIGHT_M:
            wanted["goal_height_m"] = (float(low), GOAL_HEIGHT_M)
            curriculum["goal_height_m"] = "goal_height_low"
    entry = gym.spec(cfg.env).entry_point
    ctor = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    if ctor is None:
        raise ValueError(f"env {cfg.env!r} has no entry point; allowed: a registered id")
    params = inspect.signature(ctor).parameters
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    defaults = {f.name: f.default for f in dataclasses.fields(PolicyTrainConfig)}
    kwargs: dict[str, Any] = {}
    for name, value in wanted.items():
        if takes_any or name in params:
            kwargs[name] = value
        elif name in curriculum:
            field = curriculum[name]
            raise ValueError(
                f"{cfg.env} has no training curriculum {name!r}; got {field}="
                f"{getattr(cfg, field)!r} (allowed on ambigrasp/Lift-v0)"
            )
        elif name != "object" and value != defaults.get(name):
            raise ValueError(f"{cfg.env} has no {name!r} kwarg; got {name}={value!r}")
    return kwargs


def make_train_env(cfg: PolicyTrainConfig) -> VecEnv:
    """The vectorised, Monitor-wrapped training env (seeded from ``cfg.seed``)."""
    cfg = cfg.resolved()
    assert cfg.n_envs is not None  # resolved
    vec_cls = SubprocVecEnv if cfg.vec_env == "subproc" else DummyVecEnv
    env = make_vec_env(
        cfg.env,
        n_envs=cfg.n_envs,
        seed=cfg.seed,
        vec_env_cls=vec_cls,
        env_kwargs=env_kwargs(cfg, training=True),
    )
    if cfg.normalize:
        # Observations only; the reward is the env's (HER recomputes it from the raw goals:
        # SB3 stores unnormalised observations in the replay buffer and normalises samples).
        assert cfg.clip_obs is not None and cfg.gamma is not None  # resolved
        env = VecNormalize(
            env, norm_obs=True, norm_reward=False, clip_obs=float(cfg.clip_obs), gamma=cfg.gamma
        )
    return env


def _is_goal_space(space: gym.Space) -> bool:
    return GOAL_KEYS <= set(getattr(space, "spaces", {}))


def policy_kwargs(cfg: PolicyTrainConfig, observation_space: gym.Space) -> dict[str, Any]:
    """``policy_kwargs`` for the configured features extractor and network sizes."""
    cfg = cfg.resolved()
    kwargs: dict[str, Any] = {}
    if cfg.extractor == "set":
        kwargs["features_extractor_class"] = HypothesisSetExtractor
    elif cfg.extractor == "auto":
        kwargs = default_policy_kwargs(observation_space)
    if kwargs:
        kwargs["features_extractor_kwargs"] = {"features_dim": cfg.features_dim}
    if cfg.extractor == "pose":  # no learned layers: features_dim is the kept slices' size
        kwargs["features_extractor_class"] = RobustPoseExtractor
    arch = parse_net_arch(cfg.net_arch or "")
    if arch:
        kwargs["net_arch"] = arch
    return kwargs


def build_model(cfg: PolicyTrainConfig, env: VecEnv, tensorboard_log: str | None) -> BaseAlgorithm:
    """A fresh PPO / SAC (/ SAC + HER) model for ``env`` with ``cfg.resolved()``'s
    hyperparameters."""
    cfg = cfg.resolved()
    common: dict[str, Any] = dict(
        policy="MultiInputPolicy",
        env=env,
        learning_rate=cfg.learning_rate,
        batch_size=cfg.batch_size,
        gamma=cfg.gamma,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
        tensorboard_log=tensorboard_log,
        policy_kwargs=policy_kwargs(cfg, env.observation_space),
    )
    if cfg.her and not _is_goal_space(env.observation_space):
        raise ValueError(
            f"her needs a goal-Dict env (keys {sorted(GOAL_KEYS)}); {cfg.env} observes "
            f"{sorted(getattr(env.observation_space, 'spaces', {}))}"
        )
    if cfg.algo == "ppo":
        # resolved() filled every hyperparameter; the fields' types still say "or None".
        ppo_kwargs: dict[str, Any] = dict(
            n_steps=cfg.n_steps,
            n_epochs=cfg.n_epochs,
            gae_lambda=cfg.gae_lambda,
            ent_coef=cfg.ent_coef,
            clip_range=cfg.clip_range,
        )
        return PPO(**ppo_kwargs, **common)
    sac_kwargs: dict[str, Any] = dict(
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts,
        tau=cfg.tau,
        train_freq=cfg.train_freq,
        gradient_steps=cfg.gradient_steps,
    )
    if cfg.her:
        from stable_baselines3 import HerReplayBuffer

        sac_kwargs["replay_buffer_class"] = HerReplayBuffer
        sac_kwargs["replay_buffer_kwargs"] = dict(
            n_sampled_goal=cfg.her_goals, goal_selection_strategy=cfg.her_strategy
        )
    return SAC(**sac_kwargs, **common)


# -------------------------------------------------------------- checkpoints
def latest_checkpoint(run_dir: Path) -> tuple[Path, int] | None:
    """The newest ``checkpoints/model_<steps>_steps.zip`` of a run and its step count."""
    best: tuple[Path, int] | None = None
    for p in (run_dir / "checkpoints").glob("*.zip"):
        m = _CHECKPOINT_RE.match(p.name)
        if m and m["prefix"] == _CHECKPOINT_PREFIX and (best is None or int(m["steps"]) > best[1]):
            best = (p, int(m["steps"]))
    return best


# -------------------------------------------------------------------- train
@dataclass(frozen=True)
class TrainResult:
    """What a training run produced."""

    run_dir: Path
    model_path: Path
    timesteps: int
    resumed_from: Path | None
    train_seconds: float
    evaluation: dict[str, Any] | None


class LatestBufferCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that keeps only the newest replay buffer.

    A SAC buffer is pickled at its allocated size (1M transitions of Lift-v0: ~650 MB at every
    checkpoint, however full), and a resume reads only the newest one
    (:func:`_load_for_resume`); the model checkpoints, a few hundred kB each, are all kept.
    With an observation-normalising training env the statistics go beside each checkpoint as
    JSON (:func:`~ambigrasp.policies.normalization.normalizer_path`).
    """

    def _on_step(self) -> bool:
        saved = self.n_calls % self.save_freq == 0
        result = super()._on_step()
        vec_normalize = self.model.get_vec_normalize_env()
        if saved and vec_normalize is not None:
            from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

            ObservationNormalizer.from_vec_normalize(vec_normalize).save(
                normalizer_path(self._checkpoint_path(extension="zip"))
            )
        if saved and self.save_replay_buffer:
            newest = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
            for old in Path(self.save_path).glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                if old != newest and newest.is_file():
                    old.unlink()
        return result


def _load_for_resume(cfg: PolicyTrainConfig, ckpt: Path, steps: int, env: VecEnv) -> BaseAlgorithm:
    if isinstance(env, VecNormalize):
        from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

        stats = normalizer_path(ckpt)
        if not stats.is_file():
            raise ValueError(
                f"cannot resume {ckpt} with normalize=True: its observation statistics {stats} "
                "are missing (was the run trained without --normalize?)"
            )
        ObservationNormalizer.load(stats).load_into(env)
    model = ALGORITHMS[cfg.algo].load(
        ckpt, env=env, device="cpu", custom_objects=custom_objects(cfg.learning_rate)
    )
    buffer = ckpt.with_name(f"{_CHECKPOINT_PREFIX}_replay_buffer_{steps}_steps.pkl")
    # Off-policy algorithms (SAC) keep a replay buffer beside the checkpoint.
    if isinstance(model, OffPolicyAlgorithm) and buffer.is_file():
        model.load_replay_buffer(buffer)
    return model


def train(cfg: PolicyTrainConfig) -> TrainResult:
    """Train (or resume) one policy, save it, and evaluate it per object.

    The hyperparameters are ``cfg.resolved()``'s (zoo defaults); ``config.json`` records them
    with ``hyperparameter_sources``. Training logs :class:`~.callbacks.EpisodeStatsCallback`'s
    statistics (TensorBoard when ``cfg.tensorboard``), shows a progress bar when
    ``cfg.progress`` and, with ``cfg.eval_freq > 0``, writes the learning curve ``curve.json``.
    """
    import torch

    from ambigrasp.fileio import write_json_atomic

    sources = cfg.hyperparameter_sources()
    cfg = cfg.resolved()
    torch.set_num_threads(cfg.threads)
    run_dir = cfg.run_dir
    existing = latest_checkpoint(run_dir)
    if existing is not None and not cfg.resume:
        raise ValueError(
            f"{run_dir} already holds checkpoints (latest {existing[0].name}); pass --resume to "
            "continue it or choose another --run-name / --out"
        )
    # The env first: a bad env id, object or env kwarg fails here, before the run folder and
    # its config exist.
    env = make_train_env(cfg)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            run_dir / RUN_CONFIG_NAME,
            {**dataclasses.asdict(cfg), "hyperparameter_sources": sources},
        )
    except BaseException:
        env.close()
        raise
    if cfg.progress and "zoo" in sources.values():
        from ambigrasp.policies.zoo import zoo_path

        print(f"hyperparameters: {zoo_path(cfg.algo)} [{cfg.env}] where not given")
    tb = _tensorboard_dir(cfg, run_dir)
    try:
        resumed_from: Path | None = None
        if cfg.resume and existing is not None:
            model = _load_for_resume(cfg, existing[0], existing[1], env)
            resumed_from = existing[0]
            if cfg.progress:
                print(f"resuming {existing[0]} at {model.num_timesteps} steps")
        else:
            if cfg.resume and cfg.progress:
                print(f"no checkpoint in {run_dir / 'checkpoints'}: starting a fresh run")
            model = build_model(cfg, env, tb)
            if cfg.bc_episodes:
                demos = collect_demonstrations(cfg)
                bc = behaviour_clone(
                    model,
                    *demos,
                    epochs=cfg.bc_epochs,
                    seed=cfg.seed,
                    periodic_dims=clone_periodic_dims(env, cfg.action_frame),
                )
                write_json_atomic(run_dir / "bc.json", bc)
        done = int(model.num_timesteps)
        callbacks = training_callbacks(cfg, run_dir, done, resumed=resumed_from is not None)
        t0 = time.perf_counter()
        total = cfg.total_timesteps
        assert total is not None  # resolved
        if done < total:
            model.learn(
                total_timesteps=total - done,
                callback=CallbackList(callbacks),
                tb_log_name="tb",
                reset_num_timesteps=resumed_from is None,
            )
        seconds = time.perf_counter() - t0
        model_path = run_dir / "final_model.zip"
        model.save(model_path)
        if isinstance(env, VecNormalize):
            from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

            ObservationNormalizer.from_vec_normalize(env).save(normalizer_path(model_path))
        from ambigrasp.envs.lift import AXES_KEY
        from ambigrasp.policies.export import export_policy, run_settings

        run = run_settings(dataclasses.asdict(cfg))
        if cfg.env.startswith("ambigrasp/Lift"):  # what the env did, not what was asked
            run["hand_frame_axes"] = AXES_KEY in getattr(env.observation_space, "spaces", {})
        export_policy(model, model_path, algo=cfg.algo, run=run)
    finally:
        env.close()
    evaluation = None
    if cfg.eval_episodes > 0:
        evaluation = evaluate_trained(cfg, model, model_path)
        write_json_atomic(run_dir / "eval.json", evaluation)
        if cfg.json:
            write_json_atomic(cfg.json, evaluation)
    return TrainResult(
        run_dir, model_path, int(model.num_timesteps), resumed_from, seconds, evaluation
    )


def training_callbacks(
    cfg: PolicyTrainConfig, run_dir: Path, done: int = 0, resumed: bool = False
) -> list[BaseCallback]:
    """The callbacks of a run of ``cfg`` (resolved) in ``run_dir`` that has ``done`` steps:
    checkpoints, episode statistics, the learning curve (``eval_freq > 0``; a resumed run
    keeps its earlier points), the progress bar."""
    from ambigrasp.policies.curves import CURVE_NAME

    cfg = cfg.resolved()
    n_envs = int(cfg.n_envs or 1)
    callbacks: list[BaseCallback] = []
    if cfg.checkpoint_freq > 0:
        callbacks.append(
            LatestBufferCheckpointCallback(
                save_freq=max(1, cfg.checkpoint_freq // n_envs),
                save_path=str(run_dir / "checkpoints"),
                name_prefix=_CHECKPOINT_PREFIX,
                save_replay_buffer=cfg.algo == "sac",
            )
        )
    stats = EpisodeStatsCallback(cfg.stats_window)
    callbacks.append(stats)
    if cfg.eval_freq > 0:
        curve_path = run_dir / CURVE_NAME
        points: list[tuple[int, float, float | None]] = []
        if resumed and curve_path.is_file():
            earlier = json.loads(curve_path.read_text())
            walls = earlier.get("wall_s") or [None] * len(earlier["steps"])
            points = list(zip(earlier["steps"], earlier["success_rate"], walls, strict=True))
        callbacks.append(
            EvalCurveCallback(
                functools.partial(_make_eval_env, cfg),
                curve_path,
                eval_freq=cfg.eval_freq,
                eval_episodes=cfg.curve_episodes,
                eval_seed=cfg.eval_seed,
                meta={
                    "env": cfg.env,
                    "algo": cfg.algo,
                    "perception": cfg.perception,
                    "action_frame": cfg.action_frame,
                    "seed": cfg.seed,
                    "object": cfg.object,
                },
                points=points,
            )
        )
    if cfg.progress:
        callbacks.append(
            TqdmCallback(int(cfg.total_timesteps or 0), initial=done, stats=stats.stats)
        )
    return callbacks


def _make_eval_env(cfg: PolicyTrainConfig) -> gym.Env:
    return gym.make(cfg.env, **env_kwargs(cfg))


# --------------------------------------------------------------- multi-seed
SEEDS_SUMMARY_NAME = "seeds.json"


def seed_config(
    cfg: PolicyTrainConfig, seed: int, progress: bool | None = None
) -> PolicyTrainConfig:
    """Seed ``seed`` of a multi-seed run: ``cfg`` with that seed, run folder
    ``<out>/seed_<seed>``, no ``--json`` of its own (the summary takes it)."""
    return dataclasses.replace(
        cfg,
        seed=seed,
        run_name=f"seed_{seed}",
        json=None,
        progress=cfg.progress if progress is None else progress,
    )


def _train_seed(seed: int, *, cfg: PolicyTrainConfig) -> TrainResult:
    """One sweep cell: the cell is the seed, and ``cfg`` is the same for every cell."""
    return train(seed_config(cfg, seed))


def train_seeds(
    cfg: PolicyTrainConfig,
    seeds: Sequence[int],
    *,
    workers: int = 1,
    ray: str | None = None,
) -> tuple[list[TrainResult], dict[str, Any]]:
    """Train one run of ``cfg`` per seed into ``<out>/seed_<S>/`` through
    :func:`ambigrasp.policies.sweep.run_cells` (in this process, ``workers`` local processes,
    or one Ray task per seed), then write the summary ``<out>/seeds.json`` (and ``cfg.json``).

    Each run is exactly ``train-policy --seed S --run-name seed_S`` with the other fields of
    ``cfg``: same demonstrations and evaluation episodes, whichever executor trains it.
    With ``cfg.eval_freq > 0`` the seeds' learning curves are gathered into
    ``<out>/rl_curves.{json,csv,png}`` (:func:`write_seed_curves`; listed in the summary's
    ``curves``). The summary and curves also keep the seeds an earlier call with the same
    settings left in ``<out>`` (a sweep adding seeds to a finished arm). Returns the per-seed
    results of this call (in the order of ``seeds``) and the summary.
    """
    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.policies.sweep import run_cells

    seeds = list(seeds)
    bad = [s for s in seeds if not isinstance(s, int | np.integer) or isinstance(s, bool)]
    if not seeds or bad:
        raise ValueError(f"seeds must be a non-empty list of ints, got {seeds!r}")
    repeated = sorted({int(s) for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"seeds must be distinct (one run folder each), got {repeated} twice")
    if cfg.run_name is not None:
        raise ValueError(
            f"run_name names one run, got {cfg.run_name!r}; with several seeds each run is "
            "<out>/seed_<S>: leave run_name unset"
        )
    seeds = [int(s) for s in seeds]
    in_process = workers == 1 and ray is None
    resolved = cfg.resolved()  # what every seed trains with (train() resolves the same way)
    # A Ray task may run on another node or in another working directory: absolute paths.
    base = dataclasses.replace(
        cfg,
        out=str(Path(cfg.out).resolve()) if ray is not None else cfg.out,
        progress=cfg.progress and in_process,  # bars from several processes would interleave
    )
    results = run_cells(
        functools.partial(_train_seed, cfg=base),
        seeds,
        workers=workers,
        ray=ray,
        cpus_per_cell=cfg.threads * (int(resolved.n_envs or 1) if cfg.vec_env == "subproc" else 1),
        progress=cfg.progress and not in_process,
        desc="train-policy",
        unit="seed",
        label=lambda s: f"seed {s}",
    )
    # Seeds of an earlier call into the same folder, with the same settings, stay in the
    # summary (a sweep that adds seeds to a finished arm trains only the new ones).
    earlier = _earlier_seed_runs(Path(cfg.out), resolved, exclude=seeds)
    every = sorted([*zip(seeds, results, strict=True), *earlier], key=lambda sr: sr[0])
    summary = seeds_summary(resolved, [s for s, _ in every], [r for _, r in every])
    if cfg.eval_freq > 0:
        summary["curves"] = [str(p) for p in write_seed_curves(cfg, [r for _, r in every])]
    write_json_atomic(Path(cfg.out) / SEEDS_SUMMARY_NAME, summary)
    if cfg.json:
        write_json_atomic(cfg.json, summary)
    return results, summary


def _summary_config(cfg: PolicyTrainConfig) -> dict[str, Any]:
    """The settings two calls of :func:`train_seeds` must share to be one sweep (not the
    seed, and not how the call reports: progress bars, its ``--json``)."""
    skip = {"seed", "progress", "json"}
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in skip}


def _earlier_seed_runs(
    out: Path, resolved: PolicyTrainConfig, exclude: Sequence[int]
) -> list[tuple[int, TrainResult]]:
    """The finished runs listed in ``out``'s seeds summary for seeds not in ``exclude``, if
    that summary was written with the same settings (else none: another sweep's runs)."""
    path = out / SEEDS_SUMMARY_NAME
    if not path.is_file():
        return []
    try:
        doc = json.loads(path.read_text())
        config = {k: v for k, v in doc["config"].items() if k not in ("progress", "json")}
        runs = doc["runs"]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return []
    try:
        same = json.loads(json.dumps(_summary_config(resolved))) == config
    except TypeError:  # a setting JSON does not hold as it is: compare nothing, merge nothing
        same = False
    if not same:
        return []
    earlier = []
    for run in runs:
        seed = run.get("seed")
        if seed in exclude or not Path(run.get("model_path", "")).is_file():
            continue
        earlier.append(
            (
                int(seed),
                TrainResult(
                    run_dir=Path(run["run_dir"]),
                    model_path=Path(run["model_path"]),
                    timesteps=int(run["timesteps"]),
                    resumed_from=None,
                    train_seconds=float(run["train_seconds"]),
                    evaluation=run.get("evaluation"),
                ),
            )
        )
    return earlier


CURVES_NAME = "rl_curves.json"


def write_seed_curves(cfg: PolicyTrainConfig, results: Sequence[TrainResult]) -> list[Path]:
    """The seeds' learning curves gathered into ``<out>/rl_curves.{json,csv,png}``
    (:func:`ambigrasp.policies.curves.write_curves`); returns the paths."""
    from ambigrasp.policies.curves import default_paths, gather_curves, write_curves

    payload = gather_curves(r.run_dir for r in results)
    path = Path(cfg.out) / CURVES_NAME
    csv_path, png_path = default_paths(path)
    title = f"{cfg.curve_episodes} episodes per point, every {cfg.eval_freq} steps"
    return write_curves(payload, path, csv_path, png_path, title=title)


def seeds_summary(
    cfg: PolicyTrainConfig, seeds: Sequence[int], results: Sequence[TrainResult]
) -> dict[str, Any]:
    """Per-seed runs and, when evaluated, success per object pooled over the seeds (Wilson
    interval of the pooled episodes) with the mean and std of the per-seed rates."""
    from ambigrasp.policies.evaluate import wilson_interval

    runs = [
        {
            "seed": seed,
            "run_dir": str(r.run_dir),
            "model_path": str(r.model_path),
            "timesteps": r.timesteps,
            "train_seconds": round(r.train_seconds, 1),
            "evaluation": r.evaluation,
        }
        for seed, r in zip(seeds, results, strict=True)
    ]
    per_object: dict[str, Any] = {}
    evaluations = [r.evaluation for r in results if r.evaluation is not None]
    if len(evaluations) == len(results):
        for name in evaluations[0]["per_object"]:
            cells = [e["per_object"][name] for e in evaluations]
            rates = np.array([c["success_rate"] for c in cells], dtype=float)
            n = sum(int(c["episodes"]) for c in cells)
            wins = sum(round(c["success_rate"] * c["episodes"]) for c in cells)
            lo, hi = wilson_interval(wins, n)
            per_object[name] = {
                "success_rate": wins / n,
                "episodes": n,
                "ci95": [lo, hi],
                "seed_mean": float(rates.mean()),
                "seed_std": float(rates.std(ddof=1)) if len(rates) > 1 else 0.0,
            }
    return {
        "env": cfg.env,
        "perception": cfg.perception,
        "action_frame": cfg.action_frame,
        "algo": cfg.algo,
        "seeds": list(seeds),
        "config": {k: v for k, v in dataclasses.asdict(cfg).items() if k != "seed"},
        "runs": runs,
        "per_object": per_object,
    }


# --------------------------------------------------------- behaviour cloning
_BC_MIN_LOG_STD = float(np.log(0.05))  # the cloned Gaussian keeps some exploration for PPO


def collect_demonstrations(cfg: PolicyTrainConfig) -> tuple[dict[str, np.ndarray], np.ndarray, int]:
    """Observations and actions of the scripted ambiguity-aware planner on ``cfg.bc_episodes``
    episodes of the configured Grasp-v0 (same perception and action frame), reset with seeds
    ``bc_seed + i``; only the episodes it wins are kept. Returns (obs, actions, episodes)."""
    from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy

    env = gym.make(cfg.env, **env_kwargs(cfg))
    try:
        base = env.unwrapped
        if not isinstance(base, PerceivedObjectEnv):
            raise ValueError(
                f"env={cfg.env!r} is not an ambigrasp env (the scripted planner reads its "
                f"class_names); allowed: ambigrasp/Grasp-v0"
            )
        expert = AmbiguityAwareGraspPolicy(base.class_names, action_frame=cfg.action_frame)
        keep_obs: list[dict[str, np.ndarray]] = []
        keep_act: list[np.ndarray] = []
        for i in range(cfg.bc_episodes):
            obs, _ = env.reset(seed=cfg.bc_seed + i)
            action = np.asarray(expert.predict(obs), dtype=np.float32)
            _, _, _, _, info = env.step(action)
            if info["is_success"]:
                keep_obs.append(obs)
                keep_act.append(action)
    finally:
        env.close()
    if not keep_obs:
        raise ValueError(
            f"the scripted planner won none of the {cfg.bc_episodes} demonstration episodes; "
            "nothing to clone (raise bc_episodes or check the perception)"
        )
    stacked = {k: np.stack([o[k] for o in keep_obs]) for k in keep_obs[0]}
    return stacked, np.stack(keep_act), cfg.bc_episodes


def env_periodic_action_dims(env: VecEnv) -> tuple[int, ...]:
    """The env's ``periodic_action_dims`` (action entries that wrap; none where it has no
    such attribute)."""
    try:
        return tuple(int(d) for d in env.get_attr("periodic_action_dims", [0])[0])
    except AttributeError:
        return ()


def clone_periodic_dims(env: VecEnv, action_frame: str) -> tuple[int, ...]:
    """The action entries a clone fits around the circle: the env's wrapping ones in the
    ``object`` frame, none in the ``world`` frame.

    In the object frame a planner's yaw entry is nearly constant per object (the bracket's sits
    at the box's edge, -0.99 or +0.99), and the circle fit removes a jump that is not there. In
    the world frame the entry winds once around the circle as the object turns, so a
    continuous regressor must jump somewhere whichever residual it fits; measured on Grasp-v0
    (oracle, scripted-aware, 800 demonstrations, the clone alone, 40 episodes per object):
    plain 315 of 320 successes, around the circle 304. The object frame: the ablation's PPO
    arms 469 -> 477 of 480 (oracle), 471 -> 476 (multi).
    """
    return env_periodic_action_dims(env) if action_frame == "object" else ()


def behaviour_clone(
    model: BaseAlgorithm,
    obs: dict[str, np.ndarray],
    actions: np.ndarray,
    episodes: int,
    epochs: int = 300,
    seed: int = 0,
    batch_size: int = 64,
    periodic_dims: Sequence[int] = (),
) -> dict[str, Any]:
    """Fit a PPO policy's Gaussian to demonstrations by maximum likelihood: the mean by
    least squares (Adam, ``epochs`` passes), then the state-independent std as the residual
    RMS per action dimension, floored at 0.05 so that PPO still explores. Returns the figures
    written to ``bc.json``.

    ``periodic_dims``: action entries whose mapping wraps with period 2 over the box
    (``env.periodic_action_dims``: a grasp yaw, a turn). Their residual is taken around the
    circle, to the nearest of ``a``, ``a +- 2``: a demonstrated -0.99 and +0.99 are the same
    grasp, and a plain least-squares fit would learn their mean, a grasp a quarter turn off.
    A mean just past the box's edge executes clipped, at most its residual away."""
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = model.policy
    log_std = getattr(policy, "log_std", None)
    if not isinstance(policy, ActorCriticPolicy) or not isinstance(log_std, torch.Tensor):
        raise ValueError(
            f"behaviour cloning needs a PPO policy with a Gaussian action head, got "
            f"{type(policy).__name__}"
        )
    n = len(actions)
    obs_t = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in obs.items()}
    act_t = torch.as_tensor(actions, dtype=torch.float32)
    dims = act_t.shape[1] if act_t.ndim == 2 else 0
    periodic = sorted({int(d) for d in periodic_dims})
    if any(not 0 <= d < dims for d in periodic):
        raise ValueError(f"periodic_dims must lie in [0, {dims}), got {list(periodic_dims)}")
    wrap = torch.zeros(dims, dtype=torch.bool)
    wrap[periodic] = True

    def residual_of(mean: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        d = mean - target
        return torch.where(wrap, torch.remainder(d + 1.0, 2.0) - 1.0, d)

    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(int(seed))

    def mean_of(o: dict[str, torch.Tensor]) -> torch.Tensor:
        dist = policy.get_distribution(o).distribution
        assert isinstance(dist, torch.distributions.Normal)  # a Box action space's Gaussian
        return dist.mean

    policy.set_training_mode(True)
    first = float("nan")
    for epoch in range(epochs):
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for start in range(0, n, batch_size):
            idx = order[start : start + batch_size]
            mean = mean_of({k: v[idx] for k, v in obs_t.items()})
            loss = (residual_of(mean, act_t[idx]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
        if epoch == 0:
            first = total / n
    policy.set_training_mode(False)
    with torch.no_grad():
        residual = residual_of(mean_of(obs_t), act_t)
        rms = residual.pow(2).mean(dim=0).sqrt().clamp_min(float(np.exp(_BC_MIN_LOG_STD)))
        log_std.copy_(torch.log(rms))
    return {
        "episodes": int(episodes),
        "demonstrations": int(n),
        "epochs": int(epochs),
        "action_mse_first_epoch": first,
        "action_mse": float(residual.pow(2).mean()),
        "std": [float(x) for x in rms],
    }


def _tensorboard_dir(cfg: PolicyTrainConfig, run_dir: Path) -> str | None:
    if not cfg.tensorboard:
        return None
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        print("tensorboard is not installed (pip install 'ambigrasp[dev]'): no TensorBoard logs")
        return None
    return str(run_dir)


def evaluate_trained(
    cfg: PolicyTrainConfig, model: BaseAlgorithm, model_path: Path
) -> dict[str, Any]:
    """Success per object of ``model`` (deterministic actions), in the eval-policy JSON format."""
    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

    objects = list(OBJECT_NAMES) if cfg.objects in (["random"], ["all"]) else cfg.objects
    norm = ObservationNormalizer.load(normalizer_path(model_path)) if cfg.normalize else None

    def make_env(name: str) -> gym.Env:
        return gym.make(cfg.env, **env_kwargs(cfg, object_=name))

    def policy_for_env(_env: gym.Env):
        def act(obs: dict[str, np.ndarray]) -> np.ndarray:
            return model.predict(norm.normalize(obs) if norm else obs, deterministic=True)[0]

        return act

    results: dict[str, EvalResult] = evaluate_policy(
        make_env, policy_for_env, objects, cfg.eval_episodes, cfg.eval_seed, progress=cfg.progress
    )
    return {
        "env": cfg.env,
        "policy": str(model_path),
        "perception": cfg.perception,
        "action_frame": cfg.action_frame,
        "algo": cfg.algo,
        "seed": cfg.eval_seed,
        "train_seed": cfg.seed,
        "timesteps": int(model.num_timesteps),
        "per_object": {n: r.to_dict() for n, r in results.items()},
    }
