"""Trained policies as safetensors + JSON: what a user can receive from someone else and load
without running their code.

SB3's ``.zip`` (``final_model.zip``, the checkpoints) stores part of the model with cloudpickle
(schedules, ``policy_kwargs``, spaces), and loading one runs whatever that pickle holds
(:mod:`ambigrasp.policies.rl`). ``train-policy`` therefore also writes the final policy as

* ``<stem>.safetensors``: the policy network's tensors (actor and critics; the optimiser and
  the replay buffer are training state and stay in the run folder), and
* ``<stem>.json``: the format and its version, the algorithm, the policy class and its
  constructor arguments, the observation and action spaces, the SHA-256 of the tensor file,
  the run's settings (env, perception, action frame, the observation's own kwargs) and the
  SB3 / torch versions that wrote it,

beside ``<stem>.zip`` (``final_model.*``), with the observation statistics of a normalised run in
``<stem>.normalize.json`` (:mod:`.normalization`). :func:`load_policy` rebuilds the network from
names on an allow-list (:data:`CLASSES`: the SB3 policies, extractors, activations and
optimisers that train-policy uses) and numbers; nothing is unpickled, and anything else in the
JSON is refused with the allowed names. ``ambigrasp export-policy`` converts a zip of one's own
run; ``eval-policy --policy <stem>.json`` and :func:`ambigrasp.policies.rl.load_policy_for_env`
take the result.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

__all__ = [
    "CLASSES",
    "FORMAT",
    "FORMAT_VERSION",
    "RUN_SETTINGS",
    "ExportedPolicy",
    "check_spaces",
    "convert_zip",
    "export_policy",
    "exported_paths",
    "exported_run_settings_of",
    "is_exported",
    "load_policy",
    "run_settings",
]

FORMAT = "ambigrasp-policy"
FORMAT_VERSION = 1


def _classes() -> dict[str, type]:
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy
    from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor
    from stable_baselines3.sac.policies import MultiInputPolicy as SACMultiInputPolicy

    from ambigrasp.policies.extractor import HypothesisSetExtractor, RobustPoseExtractor

    named: list[type] = [
        MultiInputActorCriticPolicy,
        SACMultiInputPolicy,
        CombinedExtractor,
        FlattenExtractor,
        HypothesisSetExtractor,
        RobustPoseExtractor,
        torch.nn.ReLU,
        torch.nn.Tanh,
        torch.nn.ELU,
        torch.nn.LeakyReLU,
        torch.nn.SiLU,
        torch.nn.GELU,
        torch.optim.Adam,
        torch.optim.AdamW,
        torch.optim.RMSprop,
        torch.optim.SGD,
    ]
    return {_class_name(c): c for c in named}


def _class_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


CLASSES: tuple[str, ...] = ()
"""The class names a policy JSON may name (filled on first use: importing SB3 is slow)."""


def _allowed() -> dict[str, type]:
    global CLASSES
    table = _classes()
    CLASSES = tuple(sorted(table))
    return table


RUN_SETTINGS = (
    "env",
    "algo",
    "perception",
    "action_frame",
    "object",
    "seed",
    "total_timesteps",
    "normalize",
    "extractor",
    "hand_frame_axes",
    "checkpoint",
)
"""The run settings (``PolicyTrainConfig`` fields) an exported policy records under ``run``:
what made the env it observes (env, perception, action frame, ``hand_frame_axes``) and how it
was trained."""


def run_settings(config: Mapping[str, Any]) -> dict[str, Any]:
    """The :data:`RUN_SETTINGS` entries of a run config (``dataclasses.asdict`` of a
    ``PolicyTrainConfig``, or a run's ``config.json``)."""
    return {k: config[k] for k in RUN_SETTINGS if k in config}


def _run_config_beside(path: Path) -> dict[str, Any]:
    """The ``config.json`` of the run folder holding ``path`` (its parent, or grandparent for a
    checkpoint), or ``{}``."""
    for folder in (path.parent, path.parent.parent):
        cfg = folder / "config.json"
        if cfg.is_file():
            try:
                doc = json.loads(cfg.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError):
                return {}
            return doc if isinstance(doc, dict) else {}
    return {}


def exported_run_settings_of(path: str | Path) -> dict[str, Any]:
    """The run settings behind a policy file: an exported JSON's ``run`` entry, or for an SB3
    zip the :data:`RUN_SETTINGS` of its run's ``config.json`` (``{}`` when neither is there)."""
    p = Path(path)
    if is_exported(p):
        json_path, _ = exported_paths(p)
        try:
            doc = json.loads(json_path.read_text())
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            return {}  # load_policy reports what is wrong with the file
        run = doc.get("run") if isinstance(doc, dict) else None
        return dict(run) if isinstance(run, dict) else {}
    return run_settings(_run_config_beside(p))


def exported_paths(stem: str | Path) -> tuple[Path, Path]:
    """``(<stem>.json, <stem>.safetensors)`` of a stem, or of either file's path."""
    p = Path(stem)
    if p.suffix in (".json", ".safetensors", ".zip"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".json"), p.with_name(p.name + ".safetensors")


def is_exported(path: str | Path) -> bool:
    """Whether ``path`` names an exported policy (a ``.json`` or ``.safetensors`` path)."""
    return Path(path).suffix in (".json", ".safetensors")


# ------------------------------------------------------------------ encoding
def _encode_value(value: Any, where: str, table: Mapping[type, str]) -> Any:
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where}={value!r}: only finite numbers can be exported")
        return value
    if isinstance(value, type):
        if value not in table:
            raise ValueError(
                f"{where}={_class_name(value)} is not on the export allow-list; allowed: "
                f"{sorted(table.values())}"
            )
        return {"class": table[value]}
    if isinstance(value, list | tuple):
        return [_encode_value(v, f"{where}[{i}]", table) for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        return {str(k): _encode_value(v, f"{where}.{k}", table) for k, v in value.items()}
    raise ValueError(
        f"{where} is a {type(value).__name__}, which a policy JSON cannot hold; allowed: "
        "numbers, strings, lists, dicts and allow-listed classes"
    )


def _decode_value(value: Any, where: str, table: Mapping[str, type]) -> Any:
    if isinstance(value, Mapping):
        if set(value) == {"class"}:
            name = value["class"]
            if name not in table:
                raise ValueError(f"{where} names class {name!r}; allowed: {sorted(table)}")
            return table[name]
        return {k: _decode_value(v, f"{where}.{k}", table) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode_value(v, f"{where}[{i}]", table) for i, v in enumerate(value)]
    return value


def _box_doc(box: spaces.Box, bounds: bool) -> dict[str, Any]:
    doc: dict[str, Any] = {"shape": list(box.shape), "dtype": str(box.dtype)}
    if bounds:
        doc["low"] = box.low.astype(np.float64).ravel().tolist()
        doc["high"] = box.high.astype(np.float64).ravel().tolist()
    return doc


def _space_doc(space: gym.Space, name: str) -> dict[str, Any]:
    if isinstance(space, spaces.Dict):
        out = {}
        for key, sub in space.spaces.items():
            if not isinstance(sub, spaces.Box):
                raise ValueError(
                    f"{name}[{key!r}] is a {type(sub).__name__}; allowed: Box entries only"
                )
            out[key] = _box_doc(sub, bounds=False)
        return {"type": "Dict", "spaces": out}
    raise ValueError(f"{name} is a {type(space).__name__}; allowed: a Dict of Box entries")


def _action_doc(space: gym.Space) -> dict[str, Any]:
    if not isinstance(space, spaces.Box) or not (
        np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    ):
        raise ValueError(f"action space {space}; allowed: a Box with finite bounds")
    return {"type": "Box", **_box_doc(space, bounds=True)}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def export_policy(
    model: Any,
    stem: str | Path,
    *,
    algo: str,
    run: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``model``'s policy (an SB3 PPO / SAC with a ``MultiInputPolicy``) as
    ``<stem>.safetensors`` + ``<stem>.json``, each atomically (tensors first, the JSON that
    names their hash last). ``run``: the run's settings to record (JSON values). Returns the
    two paths.

    Raises:
        ValueError: a policy class, constructor argument or space the format cannot hold (the
            message names it and what is allowed).
    """
    import stable_baselines3
    from safetensors.torch import save

    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.perception.atomic_write import atomic_write_bytes

    by_class = {cls: name for name, cls in _allowed().items()}
    policy = model.policy
    cls_name = by_class.get(type(policy))
    if cls_name is None:
        raise ValueError(
            f"policy class {_class_name(type(policy))} cannot be exported; allowed: "
            f"{sorted(n for n in by_class.values() if 'Policy' in n)}"
        )
    params = dict(policy._get_constructor_parameters())
    # SB3 leaves this constructor argument out of its own list; the network's layout needs it.
    if hasattr(policy, "share_features_extractor"):
        params.setdefault("share_features_extractor", bool(policy.share_features_extractor))
    observation_space = params.pop("observation_space")
    action_space = params.pop("action_space")
    params.pop("lr_schedule", None)  # training only; a constant stands in when loading
    constructor = _encode_value(params, "constructor", by_class)
    json_path, tensor_path = exported_paths(stem)
    tensor_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {
        k: v.detach().to("cpu", copy=True).contiguous() for k, v in policy.state_dict().items()
    }
    atomic_write_bytes(tensor_path, save(tensors))
    doc = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "algo": algo,
        "policy_class": cls_name,
        "constructor": constructor,
        "observation_space": _space_doc(observation_space, "observation space"),
        "action_space": _action_doc(action_space),
        "tensors": {"file": tensor_path.name, "sha256": _sha256(tensor_path)},
        "timesteps": int(getattr(model, "num_timesteps", 0)),
        "run": dict(run or {}),
        "written_by": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
        },
    }
    write_json_atomic(json_path, doc)
    return json_path, tensor_path


# ------------------------------------------------------------------- loading
@dataclass(frozen=True)
class ExportedPolicy:
    """A policy network loaded from safetensors + JSON, in evaluation mode.

    ``predict(obs, deterministic)`` acts as SB3's ``model.predict`` does (the same
    preprocessing, squashing and clipping), on observations already normalised where the run
    normalised them (:meth:`act` applies ``normalizer``)."""

    policy: Any
    """The SB3 policy module (``torch.nn.Module``)."""
    algo: str
    meta: Mapping[str, Any]
    """The JSON document."""
    normalizer: Any
    """:class:`~ambigrasp.policies.normalization.ObservationNormalizer` or None."""
    observation_space: spaces.Dict
    action_space: spaces.Box

    def predict(
        self, obs: Mapping[str, np.ndarray], deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        action, state = self.policy.predict(dict(obs), deterministic=deterministic)
        return np.asarray(action), state

    def act(self, obs: Mapping[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """Action (float32) for a raw env observation, normalised first where it must be."""
        seen = self.normalizer.normalize(obs) if self.normalizer is not None else obs
        action, _ = self.predict(seen, deterministic=deterministic)
        return np.asarray(action, dtype=np.float32)


def _require(doc: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: Path) -> Any:
    if key not in doc:
        raise ValueError(f"{where} has no {key!r} entry: not an exported ambigrasp policy")
    value = doc[key]
    if not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ValueError(f"{where}: {key!r} is {value!r}; allowed: a JSON {names}")
    return value


def _spaces_from(doc: Mapping[str, Any], where: Path) -> tuple[spaces.Dict, spaces.Box]:
    obs = _require(doc, "observation_space", dict, where)
    act = _require(doc, "action_space", dict, where)
    if obs.get("type") != "Dict" or act.get("type") != "Box":
        raise ValueError(
            f"{where}: spaces of types {obs.get('type')!r} / {act.get('type')!r}; allowed: "
            "a Dict observation and a Box action"
        )
    try:
        entries: dict[str, gym.Space] = {
            str(k): spaces.Box(-np.inf, np.inf, tuple(v["shape"]), dtype=np.dtype(v["dtype"]))
            for k, v in obs["spaces"].items()
        }
        shape = tuple(act["shape"])
        dtype = np.dtype(act["dtype"])
        low = np.asarray(act["low"], dtype=dtype).reshape(shape)
        high = np.asarray(act["high"], dtype=dtype).reshape(shape)
        action = spaces.Box(low, high, shape, dtype=dtype)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: malformed space entry ({exc})") from exc
    return spaces.Dict(entries), action


def check_spaces(exported: ExportedPolicy, env: gym.Env, name: str | Path) -> None:
    """Raise ``ValueError`` unless ``env``'s spaces are those the policy was trained on (the
    same observation keys, shapes and dtypes; the same action shape and bounds)."""
    space = env.observation_space
    if not isinstance(space, spaces.Dict):
        raise ValueError(f"{name} observes a Dict; the env's observation is {space}")
    want, have = exported.observation_space.spaces, space.spaces
    if set(want) != set(have):
        hint = ""
        if "object_axes_hand" in set(want) ^ set(have):
            trained = exported.meta.get("run", {}).get("hand_frame_axes")
            hint = f" (the policy was trained with hand_frame_axes={trained})"
        raise ValueError(
            f"{name} was trained on observation keys {sorted(want)}, the env has "
            f"{sorted(have)}{hint}"
        )
    for key, box in want.items():
        other = have[key]
        if other.shape != box.shape or np.dtype(other.dtype) != box.dtype:
            raise ValueError(
                f"{name}: observation {key!r} is {box.shape} {box.dtype} in the policy, "
                f"{other.shape} {other.dtype} in the env"
            )
    act = env.action_space
    if not isinstance(act, spaces.Box) or act.shape != exported.action_space.shape:
        raise ValueError(
            f"{name} acts in a {exported.action_space.shape} action space but the env's is "
            f"{getattr(act, 'shape', act)} (check action_frame)"
        )
    if not (
        np.allclose(act.low, exported.action_space.low)
        and np.allclose(act.high, exported.action_space.high)
    ):
        raise ValueError(f"{name}: the env's action bounds differ from the policy's")


def load_policy(path: str | Path, env: gym.Env | None = None) -> ExportedPolicy:
    """Load an exported policy (``<stem>.json`` or ``<stem>.safetensors``, or the stem).

    Nothing is unpickled: the classes come from :data:`CLASSES` by name, the tensors from
    safetensors (their SHA-256 checked against the JSON's), the normalisation statistics from
    ``<stem>.normalize.json`` when the run normalised. With ``env`` its spaces are checked
    against the policy's (:func:`check_spaces`).

    Raises:
        ValueError: a missing or malformed file, another format or version, a class not on the
            allow-list, tensors that do not match the JSON or the network, spaces that do not
            match ``env`` (each message names the value and what is allowed).
    """
    from ambigrasp.perception.checkpoint import read_safetensors
    from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path

    json_path, tensor_path = exported_paths(path)
    for p in (json_path, tensor_path):
        if not p.is_file():
            raise ValueError(
                f"exported policy file {p} does not exist (an exported policy is <stem>.json + "
                "<stem>.safetensors, written by train-policy or ambigrasp export-policy)"
            )
    try:
        doc = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{json_path} is not JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{json_path} has format {found!r}; allowed: {FORMAT!r}")
    if doc.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"{json_path} has format version {doc.get('version')!r}; this ambigrasp reads "
            f"version {FORMAT_VERSION}"
        )
    table = _allowed()
    cls_name = _require(doc, "policy_class", str, json_path)
    policy_cls = table.get(cls_name)
    if policy_cls is None or "Policy" not in cls_name:
        raise ValueError(
            f"{json_path} names policy class {cls_name!r}; allowed: "
            f"{sorted(n for n in table if 'Policy' in n)}"
        )
    algo = _require(doc, "algo", str, json_path)
    tensors_doc = _require(doc, "tensors", dict, json_path)
    digest = _sha256(tensor_path)
    if tensors_doc.get("sha256") != digest:
        raise ValueError(
            f"{tensor_path} has SHA-256 {digest}, {json_path} names {tensors_doc.get('sha256')!r}: "
            "the two files are not one export"
        )
    constructor = _decode_value(_require(doc, "constructor", dict, json_path), "constructor", table)
    observation_space, action_space = _spaces_from(doc, json_path)
    try:
        policy = policy_cls(observation_space, action_space, lambda _: 0.0, **constructor)
    except TypeError as exc:
        raise ValueError(
            f"{json_path}: constructor arguments do not fit {cls_name}: {exc}"
        ) from exc
    state = read_safetensors(tensor_path)
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ValueError(
            f"{tensor_path} does not fit the network {json_path} describes: {exc}"
        ) from exc
    policy.set_training_mode(False)
    stats = normalizer_path(json_path)
    run = doc.get("run", {}) if isinstance(doc.get("run"), dict) else {}
    normalizer = ObservationNormalizer.load(stats) if stats.is_file() else None
    if normalizer is None and run.get("normalize"):
        raise ValueError(
            f"{json_path} was trained on normalised observations (run.normalize is true) but "
            f"{stats} is missing"
        )
    exported = ExportedPolicy(policy, algo, doc, normalizer, observation_space, action_space)
    if env is not None:
        check_spaces(exported, env, json_path)
    return exported


def convert_zip(zip_path: str | Path, out: str | Path | None = None) -> list[Path]:
    """Export the policy of an SB3 zip written by train-policy (``final_model.zip`` or a
    checkpoint) as ``<out>.safetensors`` + ``<out>.json`` (default ``out``: the zip's path
    without ``.zip``), with its observation statistics as ``<out>.normalize.json``. The zip is
    loaded with SB3, which runs its pickled parts: convert only your own runs. Returns the
    files written.

    Raises:
        ValueError: not an existing ``.zip``; a run that normalised without its statistics.
    """
    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.policies.normalization import ObservationNormalizer, normalizer_path
    from ambigrasp.policies.rl import algorithm_of, custom_objects, load_model

    src = Path(zip_path)
    if src.suffix != ".zip" or not src.is_file():
        raise ValueError(f"--policy {src}: allowed: an existing SB3 .zip written by train-policy")
    algo = algorithm_of(src)
    config = _run_config_beside(src)
    run = {"algo": algo, **run_settings(config)}
    stem = Path(out) if out is not None else src.with_suffix("")
    json_path = exported_paths(stem)[0]
    stats_src = normalizer_path(src)
    if run.get("normalize") and not stats_src.is_file():
        raise ValueError(
            f"{src} was trained on normalised observations (its run's config.json says normalize: "
            f"true) but {stats_src} is missing"
        )
    model = load_model(src, custom_objects=custom_objects(acting=True))
    written = list(export_policy(model, json_path, algo=algo, run=run))
    if stats_src.is_file():
        stats_dst = normalizer_path(json_path)
        if stats_dst != stats_src:
            write_json_atomic(stats_dst, ObservationNormalizer.load(stats_src).to_json())
        written.append(stats_dst)
    return written
