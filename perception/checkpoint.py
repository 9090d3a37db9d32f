"""Checkpoint IO: safetensors tensors plus JSON, written atomically; nothing is ever pickled.

Two formats:

* The exported estimator, ``<stem>.safetensors`` (model weights and BatchNorm buffers) beside
  ``<stem>.json`` (format version, :class:`~.config.EstimatorConfig`, class names, the command
  that trained it, its metrics). :func:`save_estimator` / :func:`load_estimator`. The config
  is written in its version 2 (architecture at the top level, the Algorithm 1 settings under
  ``"analysis"``); the flat version 1 of older files (the shipped checkpoints) loads to the
  same config.
* The training state, a directory ``<out>/checkpoints/step-XXXXXXXX/`` with ``state.safetensors``
  (model, Adam moments, torch RNG state) and ``state.json`` (step, configs, optimizer param
  groups and the index of its flattened state, numpy RNG states), published by an atomic
  directory rename and ``latest.json``. :func:`save_training_state` /
  :func:`load_training_state`.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import struct
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save, save_file
from torch import nn

from .atomic_write import atomic_write_bytes
from .device import resolve_device
from .inference import Estimator
from .model import EstimatorConfig, MultiHypothesisSSD
from .pose_stage import CropPoseNet, PoseStageConfig

__all__ = [
    "ESTIMATOR_FORMAT_VERSION",
    "POSE_STAGE_PREFIX",
    "export_with_pose_stage",
    "latest_training_state",
    "load_estimator",
    "load_training_state",
    "read_safetensors",
    "save_estimator",
    "save_training_state",
]

ESTIMATOR_FORMAT_VERSION = 1
POSE_STAGE_PREFIX = "pose_stage."
"""Tensor-name prefix of the crop pose stage's weights in an estimator's safetensors (its
config is the JSON's ``pose_stage`` entry); without them the SSD's own pose branch is used.

With a pose stage the file holds neither the SSD's pose branch (unused: the stage makes every
hypothesis; it loads as zeros, so the dense ``Estimator.forward`` quaternions are zero, never a
plausible pose) nor float32 stage weights: they are stored as float16 (the checkpoint stays a
few MB; the shipped figures are measured on the stored weights) and run in float32."""
_SSD_POSE_BRANCH = ("pose_hidden.", "pose_predictors.")


def _stage_tensors(pose_stage: nn.Module) -> dict[str, torch.Tensor]:
    return {
        POSE_STAGE_PREFIX + k: (v.half() if v.is_floating_point() else v)
        for k, v in pose_stage.state_dict().items()
    }


def _without_ssd_pose_branch(tensors: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in tensors.items() if not k.startswith(_SSD_POSE_BRANCH)}


_MAX_HEADER_BYTES = 100 * 1024 * 1024


def _cpu_copy(tensor: torch.Tensor) -> torch.Tensor:
    """A contiguous CPU copy: files are the same whatever device the tensors were on, and
    tensors that share storage are written apart (safetensors refuses shared ones)."""
    return tensor.detach().to("cpu", copy=True).contiguous()


def _atomic_save_tensors(path: Path, tensors: Mapping[str, torch.Tensor]) -> None:
    # safetensors' save() gives the bytes save_file() writes.
    atomic_write_bytes(path, save({k: _cpu_copy(v) for k, v in tensors.items()}))


def read_safetensors(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """Tensors of a safetensors file, checking its header first.

    Raises:
        OSError: the file is missing or unreadable (the message names it).
        ValueError: the file is not a safetensors file -- e.g. a pickle or zip renamed -- or is
            truncated or corrupt (the message names it).
    """
    path = Path(path)
    size = path.stat().st_size  # OSError (FileNotFoundError) names the file
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) < 8:
            raise ValueError(f"{path} is not a safetensors file: only {size} bytes")
        if head[:1] == b"\x80" or head[:2] == b"PK":
            kind = "a pickle" if head[:1] == b"\x80" else "a zip (torch.save) archive"
            raise ValueError(f"{path} is not a safetensors file: it looks like {kind}; refusing")
        (header_len,) = struct.unpack("<Q", head)
        if header_len > min(_MAX_HEADER_BYTES, size - 8):
            raise ValueError(
                f"{path} is not a valid safetensors file: header of {header_len} bytes in a "
                f"file of {size} bytes (truncated or another format)"
            )
        try:
            header = json.loads(f.read(header_len))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path} is not a safetensors file: bad header ({exc})") from exc
    ends = [v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"]
    if 8 + header_len + max(ends, default=0) > size:
        raise ValueError(
            f"{path} is truncated: its header needs {8 + header_len + max(ends)} bytes, the file "
            f"has {size}"
        )
    try:
        return load_file(str(path))
    except Exception as exc:
        raise ValueError(f"{path} could not be read as safetensors: {exc}") from exc


def _finite_or_null(value: Any) -> Any:
    """``value`` with every non-finite float (NaN: a figure that was not computed) as ``None``."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_null(v) for v in value]
    return value


def _metadata_bytes(doc: Mapping[str, Any]) -> bytes:
    """A checkpoint's JSON, standard JSON (NaN and Infinity are Python's extension, which other
    readers refuse: a figure that was not computed is written ``null``)."""
    return json.dumps(_finite_or_null(doc), indent=2, sort_keys=True, allow_nan=False).encode()


def _stem(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if p.suffix in (".safetensors", ".json"):
        return p.with_suffix("")
    return p


def save_estimator(
    estimator_or_model: Estimator | MultiHypothesisSSD | nn.Module,
    est_cfg: EstimatorConfig,
    path: str | os.PathLike[str],
    metrics: Mapping[str, Any] | None = None,
    command: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Export weights and config as ``<stem>.safetensors`` + ``<stem>.json``.

    Args:
        estimator_or_model: an :class:`~.inference.Estimator` (its crop pose stage, if any,
            is saved too), the model, or a DDP wrapper.
        est_cfg: the config the model was built with.
        path: the stem, or either file name.
        metrics: JSON-serialisable metrics to record (e.g. the training log's last validation).
        command: the command that produced the model (default: this process's ``sys.argv``).
        extra: further JSON entries to keep (e.g. ``detector_command`` of an estimator with a
            pose stage, see :func:`export_with_pose_stage`).

    Returns:
        The two paths written. Each is written atomically; the weights go first, so a JSON on
        disk always describes complete weights.
    """
    model = estimator_or_model
    pose_stage = None
    if isinstance(model, Estimator):
        pose_stage = model.pose_stage
        model = model.model
    model = getattr(model, "module", model)
    stem = _stem(path)
    stem.parent.mkdir(parents=True, exist_ok=True)
    weights, meta = stem.with_suffix(".safetensors"), stem.with_suffix(".json")
    tensors = dict(model.state_dict())
    doc: dict[str, Any] = dict(extra) if extra is not None else {}
    if pose_stage is not None:
        tensors = _without_ssd_pose_branch(tensors)
        tensors.update(_stage_tensors(pose_stage))
        doc["pose_stage"] = pose_stage.config.to_dict()
    _atomic_save_tensors(weights, tensors)
    doc |= {
        "format_version": ESTIMATOR_FORMAT_VERSION,
        "config": est_cfg.to_dict(),
        "class_names": list(est_cfg.class_names),
        "command": command if command is not None else shlex.join(sys.argv),
        "metrics": dict(metrics) if metrics is not None else {},
    }
    atomic_write_bytes(meta, _metadata_bytes(doc))
    return weights, meta


def load_estimator(
    path: str | os.PathLike[str],
    device: str | torch.device = "cpu",
    channels_last: bool = True,
) -> Estimator:
    """Load an estimator exported by :func:`save_estimator`.

    Args:
        path: the stem, ``<stem>.safetensors`` or ``<stem>.json``.
        device: where it runs (:meth:`~.inference.Estimator.to`): ``"cpu"`` (default),
            ``"cuda"``, ``"cuda:N"`` or ``"auto"``. The files are the same for every device.
        channels_last: keep the convolution weights in channels-last (NHWC) memory, and run
            the images and crops in it too (:func:`~.inference.in_memory_format_of`): the same
            values, other kernels; oneDNN's NHWC convolutions take ~1 ms off each frame on one
            CPU core (``benchmarks/perception_memory_format.py``). Outputs differ from the
            contiguous layout's by float rounding only (~1e-6). False: contiguous (NCHW).

    Raises:
        OSError: a file is missing or unreadable; the message names it.
        ValueError: a file is not what it should be (not safetensors -- e.g. a renamed pickle,
            which is never unpickled --, truncated, invalid JSON, or tensor names/shapes that
            do not match the config); the message names the file; or a device that is not
            available here (the message says which are).
    """
    if not isinstance(channels_last, bool):
        raise ValueError(f"channels_last={channels_last!r}; allowed: True or False")
    if not isinstance(device, torch.device):
        device = resolve_device(device)
    stem = _stem(path)
    weights, meta = stem.with_suffix(".safetensors"), stem.with_suffix(".json")
    for p in (meta, weights):
        if not p.is_file():
            raise FileNotFoundError(f"estimator file {p} does not exist (looked for {stem}.*)")
    try:
        doc = json.loads(meta.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{meta} is not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format_version") != ESTIMATOR_FORMAT_VERSION:
        got = doc.get("format_version") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{meta} has format_version={got!r}; allowed: {ESTIMATOR_FORMAT_VERSION}")
    try:
        cfg = EstimatorConfig.from_dict(doc["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{meta} holds an invalid estimator config: {exc}") from exc
    tensors = read_safetensors(weights)
    model = MultiHypothesisSSD(cfg)
    pose_tensors = {
        k[len(POSE_STAGE_PREFIX) :]: v
        for k, v in tensors.items()
        if k.startswith(POSE_STAGE_PREFIX)
    }
    ssd_tensors = {k: v for k, v in tensors.items() if not k.startswith(POSE_STAGE_PREFIX)}
    if "pose_stage" in doc and not any(k.startswith(_SSD_POSE_BRANCH) for k in ssd_tensors):
        # The pose stage makes the hypotheses: the SSD's pose branch was not stored.
        ssd_tensors |= {
            k: torch.zeros_like(v)
            for k, v in model.state_dict().items()
            if k.startswith(_SSD_POSE_BRANCH)
        }
    _load_state_checked(model, ssd_tensors, weights)
    pose_stage = None
    if "pose_stage" in doc:
        try:
            ps_cfg = PoseStageConfig.from_dict(doc["pose_stage"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{meta} holds an invalid pose_stage config: {exc}") from exc
        if ps_cfg.num_classes != cfg.num_classes:
            raise ValueError(
                f"{meta}: pose_stage has {ps_cfg.num_classes} classes, the detector "
                f"{cfg.num_classes}; allowed: equal"
            )
        pose_stage = CropPoseNet(ps_cfg)
        reference = pose_stage.state_dict()
        pose_tensors = {
            k: v.to(reference[k].dtype) if k in reference and v.is_floating_point() else v
            for k, v in pose_tensors.items()
        }
        _load_state_checked(pose_stage, pose_tensors, weights)
    elif pose_tensors:
        raise ValueError(f"{weights} holds pose_stage tensors but {meta} has no pose_stage config")
    if channels_last:
        for net in (model, pose_stage):
            if net is not None:
                net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # documented; torch's stubs omit this overload
    return Estimator(model, cfg, pose_stage=pose_stage).to(device)


def export_with_pose_stage(
    detector: str | os.PathLike[str],
    pose_stage: CropPoseNet,
    path: str | os.PathLike[str],
    metrics: Mapping[str, Any] | None = None,
    command: str | None = None,
) -> tuple[Path, Path]:
    """Write an estimator made of ``detector``'s SSD (its detection outputs and config, any
    pose stage it had dropped) and ``pose_stage`` as ``<stem>.safetensors`` + ``<stem>.json``.

    The detector's training command and metrics are kept under ``detector_command`` and
    ``detector_metrics``; ``command`` and ``metrics`` describe the pose stage's training.
    Each file is written atomically, the weights first.
    """
    src = _stem(detector)
    src_meta = src.with_suffix(".json")
    doc = json.loads(src_meta.read_text())
    tensors = _without_ssd_pose_branch(
        {
            k: v
            for k, v in read_safetensors(src.with_suffix(".safetensors")).items()
            if not k.startswith(POSE_STAGE_PREFIX)
        }
    )
    tensors.update(_stage_tensors(pose_stage))
    out = _stem(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    weights, meta = out.with_suffix(".safetensors"), out.with_suffix(".json")
    if "detector_command" not in doc:
        doc["detector_command"] = doc.get("command")
        doc["detector_metrics"] = doc.get("metrics", {})
    doc["pose_stage"] = pose_stage.config.to_dict()
    doc["command"] = command if command is not None else shlex.join(sys.argv)
    doc["metrics"] = dict(metrics) if metrics is not None else {}
    _atomic_save_tensors(weights, tensors)
    atomic_write_bytes(meta, _metadata_bytes(doc))
    return weights, meta


def _load_state_checked(model: nn.Module, tensors: Mapping[str, torch.Tensor], where: Path) -> None:
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = sorted(
        f"{k}: file {tuple(tensors[k].shape)} vs config {tuple(v.shape)}"
        for k, v in expected.items()
        if k in tensors and (tensors[k].shape != v.shape or tensors[k].dtype != v.dtype)
    )
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing tensors {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(
                f"unexpected tensors {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}"
            )
        if wrong:
            parts.append(f"mismatched shapes/dtypes {wrong[:5]}")
        raise ValueError(f"{where} does not match its config: " + "; ".join(parts))
    model.load_state_dict(dict(tensors), strict=True)


def save_training_state(
    out_dir: str | os.PathLike[str],
    step: int,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    info: Mapping[str, Any],
    keep: int = 2,
) -> Path:
    """Write the training state of ``step`` under ``out_dir/checkpoints`` and publish it.

    The step directory is filled under a temporary name, renamed into place, then
    ``latest.json`` is replaced atomically; an interruption at any point leaves the previous
    checkpoint intact. Older step directories beyond ``keep`` are removed.

    Args:
        out_dir: the training output directory.
        step: optimizer steps taken.
        model: the (unwrapped) model.
        optimizer: its optimizer; Adam-style state (tensors and scalars) is flattened into
            ``optim/<param index>/<name>`` tensors with a JSON index.
        info: JSON-serialisable extras (configs, numpy RNG states, metrics).
        keep: how many step directories to keep.

    Returns:
        The step directory.
    """
    root = Path(out_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, torch.Tensor] = {f"model/{k}": v for k, v in model.state_dict().items()}
    opt = optimizer.state_dict()
    index: dict[str, dict[str, Any]] = {}
    for pid, state in opt["state"].items():
        entry: dict[str, Any] = {}
        for name, value in state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim/{pid}/{name}"] = value
                entry[name] = "tensor"
            else:
                entry[name] = {"value": value}
        index[str(pid)] = entry
    tensors["rng/torch"] = torch.get_rng_state()
    doc = {
        "step": int(step),
        "optimizer": {"param_groups": opt["param_groups"], "state_index": index},
        **dict(info),
    }
    name = f"step-{step:08d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=root))
    try:
        save_file({k: _cpu_copy(v) for k, v in tensors.items()}, str(tmp / "state.safetensors"))
        (tmp / "state.json").write_text(json.dumps(doc, indent=2, sort_keys=True))
        final = root / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_bytes(root / "latest.json", json.dumps({"step": int(step), "dir": name}).encode())
    steps = sorted(p for p in root.glob("step-*") if p.is_dir() and p.name != name)
    for old in steps[: max(0, len(steps) - (keep - 1))]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_training_state(out_dir: str | os.PathLike[str]) -> Path | None:
    """The step directory ``latest.json`` points to, or None when there is no checkpoint."""
    latest = Path(out_dir) / "checkpoints" / "latest.json"
    if not latest.exists():
        return None
    try:
        doc = json.loads(latest.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{latest} is not valid JSON: {exc}") from exc
    path = latest.parent / str(doc["dir"])
    if not (path / "state.safetensors").is_file() or not (path / "state.json").is_file():
        raise OSError(f"{latest} points to {path}, which lacks state.safetensors/state.json")
    return path


def load_training_state(
    step_dir: str | os.PathLike[str], model: nn.Module, optimizer: torch.optim.Optimizer
) -> dict[str, Any]:
    """Restore model, optimizer and torch RNG from a step directory; returns its JSON."""
    step_dir = Path(step_dir)
    doc_path = step_dir / "state.json"
    try:
        doc = json.loads(doc_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{doc_path} is not valid JSON: {exc}") from exc
    weights = step_dir / "state.safetensors"
    tensors = read_safetensors(weights)
    _load_state_checked(
        model,
        {k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")},
        weights,
    )
    state: dict[int, dict[str, Any]] = {}
    for pid, entry in doc["optimizer"]["state_index"].items():
        state[int(pid)] = {
            name: tensors[f"optim/{pid}/{name}"] if spec == "tensor" else spec["value"]
            for name, spec in entry.items()
        }
    optimizer.load_state_dict({"state": state, "param_groups": doc["optimizer"]["param_groups"]})
    torch.set_rng_state(tensors["rng/torch"])
    return doc
