"""Perception modes of the environments: ``oracle``, ``single`` and ``multi``.

Each perceiver turns the rendered camera image into a world-frame :class:`PoseSet` for the
target object. ``oracle`` reads the simulator (the true pose as a one-hypothesis set, with the
ground-truth ambiguity); ``single`` and ``multi`` run the shipped M = 1 and M = 30 estimators
(or any checkpoint) on the image, exactly as a deployed robot would.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal, cast, get_args

import numpy as np

from ambigrasp.envs.camera import CameraPose, project
from ambigrasp.envs.ground_truth import ViewGroundTruth
from ambigrasp.perception.device import check_device_name
from ambigrasp.perception.model import MODE_CHECKS, ModeCheckName
from ambigrasp.perception.poseset import PoseSet, analyze_hypotheses
from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix

PerceptionMode = Literal["oracle", "single", "multi"]
PERCEPTION_MODES: tuple[str, ...] = get_args(PerceptionMode)


def validate_mode(mode: str) -> PerceptionMode:
    if mode not in PERCEPTION_MODES:
        raise ValueError(f"perception must be one of {list(PERCEPTION_MODES)}, got {mode!r}")
    return cast(PerceptionMode, mode)


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Every perception setting of an env, in one JSON-serialisable value (in the spirit of
    dm_control's observation settings). ``gym.make(id, perception=...)`` takes this object,
    a dict of its fields, or just the mode's name::

        gym.make("ambigrasp/Grasp-v0", perception={"mode": "multi", "mode_check": "photometric"})

    The flat kwargs ``checkpoint``, ``mode_check``, ``refine_pose`` and ``support_plane`` of
    the envs remain as shorthands for the same fields.
    """

    mode: PerceptionMode = "oracle"
    """``"oracle"`` (the true pose), ``"single"`` (M = 1 estimator) or ``"multi"`` (M = 30)."""
    checkpoint: str | None = None
    """Estimator checkpoint stem for single/multi; None = the shipped one."""
    mode_check: ModeCheckName | None = None
    """None = the checkpoint's own calibrated mode check and ambiguity test; ``"contour"``
    (the paper's, with the PCA test) or ``"photometric"`` (with the render test) override it."""
    refine_pose: bool = False
    """Refine the chosen pose by render-and-compare (~90 renders, ~0.2 s per perception)."""
    support_plane: bool = True
    """Place the poses of an object perceived at rest on the table top."""
    device: str = "cpu"
    """Where the estimator's networks run for single/multi: ``"cpu"`` (default: fixed
    thread count, bit-identical episodes), ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (CUDA when
    available). Checked for existence when the env loads the estimator."""

    def __post_init__(self) -> None:
        validate_mode(self.mode)
        check_device_name(self.device, "perception device")
        if self.checkpoint is not None and not isinstance(self.checkpoint, str):
            raise ValueError(f"checkpoint must be a path string or None, got {self.checkpoint!r}")
        if self.mode_check not in (None, *MODE_CHECKS):
            raise ValueError(
                f"mode_check must be one of {[None, *MODE_CHECKS]}, got {self.mode_check!r}"
            )
        for name in ("refine_pose", "support_plane"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict of the fields."""
        return dataclasses.asdict(self)

    @classmethod
    def from_value(cls, value: PerceptionConfig | Mapping[str, Any] | str) -> PerceptionConfig:
        """A config from itself, a dict of fields (unknown keys name themselves) or a mode."""
        if isinstance(value, PerceptionConfig):
            return value
        if isinstance(value, str):
            return cls(mode=validate_mode(value))
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - {f.name for f in dataclasses.fields(cls)})
            if unknown:
                raise ValueError(
                    f"unknown perception settings {unknown}; allowed: "
                    f"{[f.name for f in dataclasses.fields(cls)]}"
                )
            return cls(**value)
        raise ValueError(
            f"perception must be a mode name {list(PERCEPTION_MODES)}, a dict of "
            f"PerceptionConfig fields or a PerceptionConfig, got {value!r}"
        )

    def with_shorthands(self, **shorthands: Any) -> PerceptionConfig:
        """Apply the envs' flat kwargs (None = not given); one given both ways must agree."""
        given = {k: v for k, v in shorthands.items() if v is not None}
        default = PerceptionConfig(mode=self.mode)
        clash = [
            k
            for k, v in given.items()
            if getattr(self, k) != getattr(default, k) and getattr(self, k) != v
        ]
        if clash:
            raise ValueError(
                f"{clash} given both in perception= and as a kwarg, with different values; "
                "allowed: one of the two"
            )
        return dataclasses.replace(self, **given)


def oracle_pose_set(
    class_id: int,
    t_world_obj: np.ndarray,
    q_world_obj: np.ndarray,
    cam: CameraPose,
    K: np.ndarray,
    truth: ViewGroundTruth | None,
) -> PoseSet:
    """The true pose as a one-hypothesis world-frame set, carrying the true ambiguity."""
    R_cam_obj = cam.R_world_cam.T @ quat_to_matrix(q_world_obj)
    t_cam = cam.world_to_cam(t_world_obj)
    center = project(K, t_cam)
    ps_cam = analyze_hypotheses(
        matrix_to_quat(R_cam_obj)[None],
        np.array([t_cam[2]]),
        center,
        K,
        class_id=class_id,
        score=1.0,
    )
    ps = ps_cam.transformed(cam.T_world_cam)
    if truth is None:
        return ps
    return dataclasses.replace(
        ps,
        ambiguous=bool(truth.ambiguous),
        axis=np.nan_to_num(np.asarray(truth.axis, dtype=np.float64)),
    )
