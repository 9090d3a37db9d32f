"""The fixed-shape observation Dict shared by every perception mode (oracle/single/multi).

One policy network serves every ablation arm, so the keys and shapes never depend on the
mode: the hypothesis slots are masked, the mode slots weighted. Positions are in the world
frame (metres, origin at the table centre), quaternions w-x-y-z in the upper hemisphere.

``mode_scores`` holds the mode check's agreement of each mode slot with the image (the edge
score, 0..1; 0 where the mode was not checked: beyond the check's render budget, a single
mode, or oracle perception). Symmetric poses render alike and score alike, so it tells the
modes the image cannot separate from those it rules out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from ambigrasp.perception.poseset import PoseSet

MAX_HYPOTHESES = 30  # M of the shipped multi-hypothesis checkpoint
MAX_MODES = 8
AMBIGUITY_DIM = 10  # flag, 4 singular values, axis (3), rotation std (rad), mode count / MAX_MODES
_POS_BOUND_M = 2.0


def observation_space(object_names: Sequence[str]) -> spaces.Dict:
    """The observation space for an env whose detector knows ``object_names``."""
    f32 = np.float32
    pose_low = np.array([-_POS_BOUND_M] * 3 + [-1.0] * 4, dtype=f32)
    pose_high = -pose_low
    return spaces.Dict(
        {
            "pose_hypotheses": spaces.Box(
                np.tile(pose_low, (MAX_HYPOTHESES, 1)),
                np.tile(pose_high, (MAX_HYPOTHESES, 1)),
                dtype=f32,
            ),
            "hypothesis_mask": spaces.Box(0.0, 1.0, (MAX_HYPOTHESES,), dtype=f32),
            "pose": spaces.Box(pose_low, pose_high, dtype=f32),
            "modes": spaces.Box(
                np.tile(pose_low, (MAX_MODES, 1)), np.tile(pose_high, (MAX_MODES, 1)), dtype=f32
            ),
            "mode_weights": spaces.Box(0.0, 1.0, (MAX_MODES,), dtype=f32),
            "mode_scores": spaces.Box(0.0, 1.0, (MAX_MODES,), dtype=f32),
            "ambiguity": spaces.Box(
                np.array([0, 0, 0, 0, 0, -1, -1, -1, 0, 0], dtype=f32),
                np.array([1, 1, 1, 1, 1, 1, 1, 1, np.pi, 1], dtype=f32),
                dtype=f32,
            ),
            "object_class": spaces.Box(0.0, 1.0, (len(object_names),), dtype=f32),
            "detection": spaces.Box(0.0, 1.0, (2,), dtype=f32),
        }
    )


def _pose7(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    q = q if q[0] >= 0 else -q
    return np.concatenate([np.clip(t, -_POS_BOUND_M, _POS_BOUND_M), q]).astype(np.float32)


def empty_observation(num_classes: int) -> dict[str, np.ndarray]:
    """The observation when nothing was detected: every slot masked."""
    return {
        "pose_hypotheses": np.zeros((MAX_HYPOTHESES, 7), np.float32),
        "hypothesis_mask": np.zeros(MAX_HYPOTHESES, np.float32),
        "pose": np.zeros(7, np.float32),
        "modes": np.zeros((MAX_MODES, 7), np.float32),
        "mode_weights": np.zeros(MAX_MODES, np.float32),
        "mode_scores": np.zeros(MAX_MODES, np.float32),
        "ambiguity": np.zeros(AMBIGUITY_DIM, np.float32),
        "object_class": np.zeros(num_classes, np.float32),
        "detection": np.zeros(2, np.float32),
    }


def pose_set_observation(pose_set: PoseSet | None, num_classes: int) -> dict[str, np.ndarray]:
    """Fill the observation from a world-frame :class:`PoseSet` (None: nothing detected)."""
    obs = empty_observation(num_classes)
    if pose_set is None:
        return obs
    m = min(len(pose_set.hypotheses), MAX_HYPOTHESES)
    for i in range(m):
        obs["pose_hypotheses"][i] = _pose7(pose_set.translations_m[i], pose_set.hypotheses[i])
    obs["hypothesis_mask"][:m] = 1.0
    obs["pose"][:] = _pose7(pose_set.translation_m, pose_set.rotation)
    k = min(len(pose_set.modes), MAX_MODES)
    order = np.argsort(-np.asarray(pose_set.mode_weights), kind="stable")[:k]
    mode_scores = pose_set.mode_scores
    assert mode_scores is not None  # PoseSet fills it on construction (NaN: not checked)
    for slot, j in enumerate(order):
        obs["modes"][slot] = _pose7(pose_set.mode_translations_m[j], pose_set.modes[j])
        obs["mode_weights"][slot] = float(pose_set.mode_weights[j])
        score = float(mode_scores[j])
        obs["mode_scores"][slot] = float(np.clip(score, 0.0, 1.0)) if np.isfinite(score) else 0.0
    amb = obs["ambiguity"]
    amb[0] = float(pose_set.ambiguous)
    amb[1:5] = np.clip(pose_set.singular_values, 0.0, 1.0)
    axis = np.asarray(pose_set.axis, dtype=np.float64)
    amb[5:8] = np.nan_to_num(axis) if np.all(np.isfinite(axis)) else 0.0
    amb[8] = float(np.clip(pose_set.rotation_std_rad, 0.0, np.pi))
    amb[9] = k / MAX_MODES
    obs["object_class"][int(pose_set.class_id)] = 1.0
    obs["detection"][:] = (1.0, float(np.clip(pose_set.score, 0.0, 1.0)))
    return obs
