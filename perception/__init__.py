"""Perception: multi-hypothesis 6D pose estimation and pose-set analysis (Manhardt et al. 2019).

Imports neither MuJoCo nor Stable-Baselines3. Quaternions are w-x-y-z, unit norm; angles are
radians. Names are resolved lazily so that ``import ambigrasp.perception`` stays cheap and the
numpy-only analysis never pulls in torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    # pose_stage.py, train_pose_stage.py, collapse.py
    "CropPoseNet": "pose_stage",
    "PoseStageConfig": "pose_stage",
    "PoseStageTrainConfig": "train_pose_stage",
    "CollapseStats": "collapse",
    "collapse_stats": "collapse",
    "summarize_collapse": "collapse",
    # rotations.py
    "geodesic_distance": "rotations",
    "to_upper_hemisphere": "rotations",
    "geodesic_median": "rotations",
    "karcher_mean": "rotations",
    "rotation_std": "rotations",
    "validate_quaternions": "rotations",
    "quat_multiply": "rotations",
    "quat_conjugate": "rotations",
    "quat_to_matrix": "rotations",
    "matrix_to_quat": "rotations",
    "axis_angle_to_quat": "rotations",
    "quat_log": "rotations",
    "quat_exp": "rotations",
    "chordal_mean": "rotations",
    # ambiguity.py
    "singular_values": "ambiguity",
    "is_ambiguous": "ambiguity",
    "ambiguity_axis": "ambiguity",
    "equivalence_axis": "ambiguity",
    "DEFAULT_AMBIGUITY_THRESHOLD": "ambiguity",
    # clustering.py
    "mean_shift": "clustering",
    "DEFAULT_BANDWIDTH_RAD": "clustering",
    # bingham.py
    "normalization_constant": "bingham",
    "fit_bingham": "bingham",
    "Bingham": "bingham",
    "normalization_constant_grad": "bingham",
    # metrics.py
    "add": "metrics",
    "adi": "metrics",
    "re": "metrics",
    "te": "metrics",
    "mssd": "metrics",
    "mspd": "metrics",
    "proj": "metrics",
    "vss": "metrics",
    "iou": "metrics",
    "symmetry_transformations": "metrics",
    "detection_f1": "metrics",
    "recall_at": "metrics",
    # verify.py
    "edge_score": "verify",
    "ContourVerifier": "verify",
    "appearance_agreement": "verify",
    "photometric_check": "verify",
    # poseset.py
    "PoseSet": "poseset",
    "analyze_hypotheses": "poseset",
    "backproject": "poseset",
    "ModeScorer": "poseset",
    "ModeCheck": "poseset",
    "equivalence_statistic": "poseset",
    # fusion.py
    "fuse_pose_sets": "fusion",
    "fused_log_density": "fusion",
    "fused_log_weights": "fusion",
    "kernel_mass": "fusion",
    "DEFAULT_FUSION_BANDWIDTH_RAD": "fusion",
    "DEFAULT_FLOOR": "fusion",
    "DEFAULT_MIN_RELATIVE_WEIGHT": "fusion",
    # plotting.py (matplotlib, Agg)
    "plot_bingham": "plotting",
    # checkpoint.py / model.py / inference.py (torch)
    "load_estimator": "checkpoint",
    "save_estimator": "checkpoint",
    "Estimator": "inference",
    "RawDetection": "inference",
    "EstimatorConfig": "model",
    "AnalysisConfig": "config",
    "MultiHypothesisSSD": "model",
    "EstimatorTrainConfig": "train",
    "TrainConfig": "train",  # deprecated: EstimatorTrainConfig (warns on access)
    "train": "train",
    "preset": "train",
    "ShardDataset": "data",
    "OnTheFlyDataset": "data",
    "write_shard": "data",
    "read_shard": "data",
}

__all__ = sorted(_EXPORTS)
_DEPRECATED = frozenset({"TrainConfig"})


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ambigrasp.perception' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    if name not in _DEPRECATED:  # a deprecated name warns on every access
        globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
