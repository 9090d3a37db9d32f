"""The shipped estimator checkpoints load and drive single/multi perception in Grasp-v0."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ambigrasp.envs.estimator_perception import CHECKPOINT_DIR, shipped_checkpoint
from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.objects import OBJECT_NAMES
from ambigrasp.perception.checkpoint import load_estimator
from ambigrasp.perception.model import DEFAULT_POSE_HIDDEN
from ambigrasp.policies.scripted import ScriptedGraspPolicy


def _reject_constant(name: str) -> float:
    # NaN / Infinity are Python's extension, not JSON: other readers (jq, browsers) refuse them.
    raise ValueError(f"{name} in a shipped checkpoint's JSON; allowed: standard JSON (null)")


@pytest.mark.parametrize(("kind", "m"), [("single", 1), ("multi", 30)])
def test_shipped_checkpoint_loads(kind, m):
    stem = shipped_checkpoint(kind)
    assert stem is not None, f"{CHECKPOINT_DIR / kind}.safetensors is not installed"
    est = load_estimator(stem)
    assert est.num_hypotheses == m
    assert est.config.pose_hidden == DEFAULT_POSE_HIDDEN  # what train-estimator trains by default
    assert tuple(est.class_names) == OBJECT_NAMES
    doc = json.loads(stem.with_suffix(".json").read_text(), parse_constant=_reject_constant)
    # A detector (train-estimator, default preset) and a crop pose stage (train-pose-stage).
    assert doc["detector_command"].startswith("ambigrasp train-estimator")
    assert doc["detector_metrics"]["step"] == 10000
    assert doc["command"].startswith("ambigrasp train-pose-stage")
    assert est.pose_stage is not None and doc["pose_stage"]["num_hypotheses"] == m
    assert (est.config.mode_check, est.config.ambiguity_test) == ("contour", "pca")
    assert stem.with_suffix(".safetensors").stat().st_size < 6_000_000  # "a few MB"


@pytest.mark.parametrize(("kind", "m"), [("single", 1), ("multi", 30)])
def test_grasp_env_runs_on_shipped_perception(kind, m):
    env = GraspEnv(object="cube", perception=kind)
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert obs["detection"][0] == 1.0  # the trained detector finds the cube
        assert obs["hypothesis_mask"].sum() == m
        assert obs["object_class"][OBJECT_NAMES.index("cube")] == 1.0
        # The perceived position is the estimate, a few cm at most from the truth.
        assert np.linalg.norm(obs["pose"][:3] - info["object_position_m"]) < 0.03
        _, _, terminated, _, info = env.step(ScriptedGraspPolicy(env.class_names).predict(obs))
        assert terminated and "is_success" in info
    finally:
        env.close()


def test_single_mode_rejects_a_multi_checkpoint():
    with pytest.raises(ValueError, match="perception='single' needs an M = 1 checkpoint"):
        GraspEnv(object="cube", perception="single", checkpoint=str(shipped_checkpoint("multi")))
