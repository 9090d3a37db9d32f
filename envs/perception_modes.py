"""Perception modes of the environments: ``oracle``, ``single`` and ``multi``.

Each perceiver turns the rendered camera image into a world-frame :class:`PoseSet` for the
target object. ``oracle`` reads the simulator (the true pose as a one-hypothesis set, with the
ground-truth ambiguity); ``single`` and ``multi`` run the shipped M = 1 and M = 30 estimators
(or any checkpoint) on the image, exactly as a deployed robot would.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, get_args

import numpy as np

from ambigrasp.envs.camera import CameraPose, project
from ambigrasp.envs.ground_truth import ViewGroundTruth
from ambigrasp.perception.poseset import PoseSet, analyze_hypotheses
from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix

PerceptionMode = Literal["oracle", "single", "multi"]
PERCEPTION_MODES: tuple[str, ...] = get_args(PerceptionMode)


def validate_mode(mode: str) -> PerceptionMode:
    if mode not in PERCEPTION_MODES:
        raise ValueError(f"perception must be one of {list(PERCEPTION_MODES)}, got {mode!r}")
    return mode  # type: ignore[return-value]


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
