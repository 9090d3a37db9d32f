"""The shipped RL Baselines3 Zoo hyperparameters (``assets/zoo/<algo>.yml``) as
:class:`~ambigrasp.policies.train.PolicyTrainConfig` defaults.

The files are RL Zoo's own format (one entry per env id), so that
``python -m rl_zoo3.train --conf-file .../ppo.yml`` and ``ambigrasp train-policy`` train with
the same values. They are read as the zoo reads them (``yaml.safe_load``); the strings the zoo
evaluates as Python (``policy_kwargs``, ``replay_buffer_kwargs``) are read here by a literal
reader that accepts ``dict(...)``, lists, numbers, strings and ``__import__('m',
fromlist=[...]).Name`` class references, and evaluates nothing. A key or value train-policy
cannot reproduce (a schedule string, an unknown extractor, a zoo key without a config field)
is a ValueError naming it, never silently dropped.

Two zoo keys configure the training env rather than the algorithm, both as the zoo applies
them: ``normalize`` (SB3's ``VecNormalize`` on the training env; the zoo's string form
``"dict(norm_obs=True, norm_reward=False, clip_obs=X)"``, since a bare ``true`` makes the zoo
normalise rewards too) and ``env_kwargs`` (a mapping the zoo passes to the training env's
constructor only: its evaluation env is built without them unless ``--eval-env-kwargs`` says
otherwise). train-policy reads the start-state and goal curricula of Lift-v0 from
``env_kwargs`` (``in_hand_start_prob``, ``pregrasp_start_prob``, ``pregrasp_yaw_offset_rad``,
``goal_height_m``) and applies them to its training envs only, exactly as the zoo does.
"""

from __future__ import annotations

import ast
import functools
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

__all__ = ["ZOO_DIR", "ClassRef", "zoo_entry", "zoo_env_ids", "zoo_hyperparameters", "zoo_path"]

ZOO_DIR = Path(str(files("ambigrasp.assets"))) / "zoo"
"""Folder of the shipped zoo files (package data)."""

SET_EXTRACTOR = "ambigrasp.policies.extractor.HypothesisSetExtractor"
POSE_EXTRACTOR = "ambigrasp.policies.extractor.RobustPoseExtractor"
_POLICY = "MultiInputPolicy"  # the only SB3 policy of Dict observations

# zoo key -> (config field, type); both algorithms read the keys they define.
_SCALARS: dict[str, tuple[str, type]] = {
    "n_timesteps": ("total_timesteps", int),
    "n_envs": ("n_envs", int),
    "learning_rate": ("learning_rate", float),
    "batch_size": ("batch_size", int),
    "gamma": ("gamma", float),
    # PPO
    "n_steps": ("n_steps", int),
    "n_epochs": ("n_epochs", int),
    "gae_lambda": ("gae_lambda", float),
    "ent_coef": ("ent_coef", float),
    "clip_range": ("clip_range", float),
    # SAC
    "buffer_size": ("buffer_size", int),
    "learning_starts": ("learning_starts", int),
    "tau": ("tau", float),
    "train_freq": ("train_freq", int),
    "gradient_steps": ("gradient_steps", int),
}
_STRUCTURED = (
    "policy",
    "policy_kwargs",
    "replay_buffer_class",
    "replay_buffer_kwargs",
    "normalize",
    "env_kwargs",
)
# env kwarg of the zoo's ``env_kwargs`` -> config field (see _env_fields)
_ENV_FIELDS = {
    "in_hand_start_prob": "in_hand_start",
    "pregrasp_start_prob": "pregrasp_start",
    "pregrasp_yaw_offset_rad": "pregrasp_yaw_offset",
    "goal_height_m": "goal_height_low",
}


@dataclass(frozen=True)
class ClassRef:
    """A class named in a zoo string (``__import__('m', fromlist=['C']).C`` -> ``m.C``)."""

    path: str


def zoo_path(algo: str) -> Path:
    """``assets/zoo/<algo>.yml``."""
    return ZOO_DIR / f"{algo}.yml"


@functools.cache
def _load(algo: str) -> dict[str, dict[str, Any]]:
    import yaml

    path = zoo_path(algo)
    if not path.is_file():
        return {}
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ValueError(f"{path} must map env ids to hyperparameter mappings, got {data!r}")
    return data


def zoo_env_ids(algo: str) -> list[str]:
    """The env ids ``assets/zoo/<algo>.yml`` has an entry for (file order)."""
    return list(_load(algo))


def zoo_entry(env_id: str, algo: str) -> dict[str, Any]:
    """The raw entry of ``env_id`` in ``assets/zoo/<algo>.yml`` (as ``yaml.safe_load`` gives
    it; the zoo's own reading), or ``{}`` when the file has none."""
    return dict(_load(algo).get(env_id, {}))


def zoo_hyperparameters(env_id: str, algo: str) -> dict[str, Any]:
    """The ``PolicyTrainConfig`` field values of ``env_id``'s entry in
    ``assets/zoo/<algo>.yml`` (``{}`` without one).

    ``policy_kwargs`` becomes ``extractor`` ("set" for the DeepSets extractor, "pose" for
    :class:`~ambigrasp.policies.extractor.RobustPoseExtractor`, else "flatten":
    SB3's ``CombinedExtractor``, what the zoo then uses), ``features_dim`` and ``net_arch``
    (comma list); ``replay_buffer_class: HerReplayBuffer`` becomes ``her=True`` with
    ``her_goals`` / ``her_strategy`` from ``replay_buffer_kwargs``.
    """
    entry = zoo_entry(env_id, algo)
    if not entry:
        return {}
    where = f"{zoo_path(algo)} [{env_id}]"
    unknown = sorted(set(entry) - set(_SCALARS) - set(_STRUCTURED))
    if unknown:
        raise ValueError(
            f"{where}: train-policy has no setting for {unknown}; allowed keys: "
            f"{sorted([*_SCALARS, *_STRUCTURED])}"
        )
    if entry.get("policy", _POLICY) != _POLICY:
        raise ValueError(f"{where}: policy must be {_POLICY!r}, got {entry['policy']!r}")
    out: dict[str, Any] = {}
    for key, (name, kind) in _SCALARS.items():
        if key in entry:
            out[name] = _number(entry[key], kind, f"{where} {key}")
    out.update(_policy_fields(entry.get("policy_kwargs", "dict()"), where))
    buffer = entry.get("replay_buffer_class")
    if buffer is not None:
        if buffer != "HerReplayBuffer":
            raise ValueError(
                f"{where}: replay_buffer_class must be 'HerReplayBuffer', got {buffer!r}"
            )
        out["her"] = True
        out.update(_her_fields(entry.get("replay_buffer_kwargs", "dict()"), where))
    elif "replay_buffer_kwargs" in entry:
        raise ValueError(f"{where}: replay_buffer_kwargs without replay_buffer_class")
    if "normalize" in entry:
        out.update(_normalize_fields(entry["normalize"], where))
    if "env_kwargs" in entry:
        out.update(_env_fields(entry["env_kwargs"], where))
    return out


def _normalize_fields(value: Any, where: str) -> dict[str, Any]:
    """``normalize`` -> ``normalize`` (+ ``clip_obs``): observations only, as
    ``dict(norm_obs=True, norm_reward=False[, clip_obs=X])`` says."""
    what = f"{where} normalize"
    if value is False:
        return {"normalize": False}
    if value is True:
        raise ValueError(
            f"{what}: true makes the zoo normalise rewards as well, which train-policy does not; "
            'write "dict(norm_obs=True, norm_reward=False)" (optionally clip_obs=X)'
        )
    kwargs = _literal_kwargs(value, what)
    allowed = {"norm_obs", "norm_reward", "clip_obs"}
    if set(kwargs) - allowed:
        raise ValueError(
            f"{what}: train-policy has no setting for {sorted(set(kwargs) - allowed)}; "
            f"allowed: {sorted(allowed)}"
        )
    if kwargs.get("norm_reward", True) is not False or kwargs.get("norm_obs", True) is not True:
        raise ValueError(
            f"{what}: train-policy normalises observations only: norm_obs must be True and "
            f"norm_reward given as False, got {kwargs!r}"
        )
    out: dict[str, Any] = {"normalize": True}
    if "clip_obs" in kwargs:
        out["clip_obs"] = _number(kwargs["clip_obs"], float, f"{what} clip_obs")
    return out


def _env_fields(value: Any, where: str) -> dict[str, Any]:
    """``env_kwargs`` -> the training-env curriculum fields (:data:`_ENV_FIELDS`)."""
    from ambigrasp.envs.lift import GOAL_HEIGHT_M

    what = f"{where} env_kwargs"
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a mapping of env kwargs, got {value!r}")
    unknown = sorted(set(value) - set(_ENV_FIELDS))
    if unknown:
        raise ValueError(
            f"{what}: train-policy has no setting for {unknown}; allowed: {sorted(_ENV_FIELDS)}"
        )
    out: dict[str, Any] = {}
    for key, item in value.items():
        if key == "goal_height_m":
            pair = item if isinstance(item, list) and len(item) == 2 else None
            numbers = pair is not None and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in pair
            )
            if (
                pair is None
                or not numbers
                or float(pair[1]) != GOAL_HEIGHT_M
                or not 0.0 <= float(pair[0]) <= GOAL_HEIGHT_M
            ):
                raise ValueError(
                    f"{what} goal_height_m must be [low, {GOAL_HEIGHT_M}] (training goals from "
                    f"low up to the registered height) with 0 <= low <= {GOAL_HEIGHT_M}, "
                    f"got {item!r}"
                )
            out["goal_height_low"] = float(pair[0])
        else:
            out[_ENV_FIELDS[key]] = _number(item, float, f"{what} {key}")
    return out


def _number(value: Any, kind: type, what: str) -> int | float:
    # `!!float 2e4` reads as 20000.0: an int field takes it when it is integral.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be a number, got {value!r} (schedules are not supported)")
    if kind is int:
        if float(value) != int(value):
            raise ValueError(f"{what} must be an integer, got {value!r}")
        return int(value)
    return float(value)


def _policy_fields(text: Any, where: str) -> dict[str, Any]:
    kwargs = _literal_kwargs(text, f"{where} policy_kwargs")
    allowed = {"features_extractor_class", "features_extractor_kwargs", "net_arch"}
    if set(kwargs) - allowed:
        raise ValueError(
            f"{where} policy_kwargs: train-policy has no setting for "
            f"{sorted(set(kwargs) - allowed)}; allowed: {sorted(allowed)}"
        )
    out: dict[str, Any] = {}
    cls = kwargs.get("features_extractor_class")
    if cls is None:
        out["extractor"] = "flatten"
    elif cls == ClassRef(SET_EXTRACTOR):
        out["extractor"] = "set"
    elif cls == ClassRef(POSE_EXTRACTOR):
        out["extractor"] = "pose"
    else:
        raise ValueError(
            f"{where} policy_kwargs: features_extractor_class must be {SET_EXTRACTOR} or "
            f"{POSE_EXTRACTOR} (or absent: SB3's CombinedExtractor), got {cls!r}"
        )
    extractor_kwargs = kwargs.get("features_extractor_kwargs", {})
    if not isinstance(extractor_kwargs, dict) or set(extractor_kwargs) - {"features_dim"}:
        raise ValueError(
            f"{where} policy_kwargs: features_extractor_kwargs may hold features_dim only, "
            f"got {extractor_kwargs!r}"
        )
    if "features_dim" in extractor_kwargs:
        if cls is None or out["extractor"] == "pose":
            raise ValueError(
                f"{where} policy_kwargs: features_dim needs a learned features_extractor_class "
                f"({SET_EXTRACTOR}), got {cls!r}"
            )
        out["features_dim"] = _number(
            extractor_kwargs["features_dim"], int, f"{where} features_dim"
        )
    arch = kwargs.get("net_arch")
    if arch is not None:
        if not isinstance(arch, list) or not all(isinstance(n, int) and n > 0 for n in arch):
            raise ValueError(
                f"{where} policy_kwargs: net_arch must be a list of positive ints (one network "
                f"shape shared by actor and critic), got {arch!r}"
            )
        out["net_arch"] = ",".join(str(n) for n in arch)
    return out


def _her_fields(text: Any, where: str) -> dict[str, Any]:
    kwargs = _literal_kwargs(text, f"{where} replay_buffer_kwargs")
    allowed = {"n_sampled_goal": "her_goals", "goal_selection_strategy": "her_strategy"}
    if set(kwargs) - set(allowed):
        raise ValueError(
            f"{where} replay_buffer_kwargs: train-policy has no setting for "
            f"{sorted(set(kwargs) - set(allowed))}; allowed: {sorted(allowed)}"
        )
    return {allowed[k]: v for k, v in kwargs.items()}


def _literal_kwargs(text: Any, what: str) -> dict[str, Any]:
    if isinstance(text, dict):
        return text
    if not isinstance(text, str):
        raise ValueError(f"{what} must be a dict or a 'dict(...)' string, got {text!r}")
    try:
        value = _literal(ast.parse(text, mode="eval").body, what)
    except SyntaxError as exc:
        raise ValueError(f"{what} is not a Python expression: {text!r} ({exc.msg})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{what} must evaluate to a dict, got {text!r}")
    return value


def _literal(node: ast.expr, what: str) -> Any:
    """The value of a zoo expression, restricted to literals, ``dict(k=v, ...)`` and
    ``__import__('module', fromlist=[...]).Name`` (-> :class:`ClassRef`)."""
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.List | ast.Tuple):
        return [_literal(e, what) for e in node.elts]
    if isinstance(node, ast.Dict) and all(k is not None for k in node.keys):
        return {
            _literal(k, what): _literal(v, what)
            for k, v in zip(node.keys, node.values, strict=True)
            if k is not None
        }
    if (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "dict"
        and not node.args
        and all(k.arg is not None for k in node.keywords)
    ):
        return {str(k.arg): _literal(k.value, what) for k in node.keywords}
    if (
        isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Call)
        and isinstance(node.value.func, ast.Name)
        and node.value.func.id == "__import__"
        and len(node.value.args) == 1
        and isinstance(node.value.args[0], ast.Constant)
        and isinstance(node.value.args[0].value, str)
    ):
        return ClassRef(f"{node.value.args[0].value}.{node.attr}")
    raise ValueError(
        f"{what}: cannot read {ast.unparse(node)!r}; allowed: literals, dict(k=v, ...) and "
        "__import__('module', fromlist=[...]).Name"
    )
