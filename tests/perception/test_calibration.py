"""Threshold calibration of Algorithm 1 (perception.calibration) on constructed sigma_2
values and on a fake estimator's hypotheses (no rendering)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from ambigrasp.perception.calibration import calibrate, calibrate_threshold


def test_calibration_separates_the_classes():
    sigma2 = np.array([0.01, 0.02, 0.05, 0.30, 0.40, 0.65])
    labels = np.array([False, False, False, True, True, True])
    t, acc = calibrate_threshold(sigma2, labels)
    assert 0.05 < t < 0.30 and acc == 1.0


def test_calibration_balances_unequal_classes():
    # One ambiguous view among many unambiguous ones must still count half.
    sigma2 = np.array([0.01] * 20 + [0.25, 0.5])
    labels = np.array([False] * 20 + [False, True])
    t, acc = calibrate_threshold(sigma2, labels)
    assert 0.25 <= t < 0.5 and acc == 1.0


def test_calibration_rejects_bad_input():
    with pytest.raises(ValueError, match="equal non-empty 1-D arrays"):
        calibrate_threshold(np.zeros(3), np.zeros(2, bool))


def test_calibration_ignores_numerical_noise():
    # M = 1: sigma_2 is ~1e-9 whatever the view; no threshold below the floor is chosen.
    t, _ = calibrate_threshold(np.array([1e-9, 2e-9, 3e-9]), np.array([True, False, True]))
    assert t >= 0.05


class _Image(np.ndarray):
    hypotheses: np.ndarray


class _FakeEstimator:
    """Detects one box per image with the hypotheses given per image (for calibrate)."""

    def __init__(self, m: int) -> None:
        from ambigrasp.perception.model import EstimatorConfig

        self.config = EstimatorConfig(num_classes=1, class_names=("cube",), num_hypotheses=m)
        self.num_hypotheses = m

    def detect(self, image: _Image, K: Any = None) -> list[list[SimpleNamespace]]:
        q = image.hypotheses
        return [[SimpleNamespace(class_id=0, box_xyxy=[10.0, 10.0, 50.0, 50.0], quaternions=q)]]


def _sample(q: np.ndarray, ambiguous: bool) -> dict[str, object]:
    image = np.zeros((8, 8, 3), dtype=np.uint8).view(_Image)
    image.hypotheses = q
    return {
        "image": image,
        "classes": np.array([0]),
        "boxes": np.array([[10.0, 10.0, 50.0, 50.0]]),
        "ambiguous": np.array([ambiguous]),
    }


def _spread(rng: np.random.Generator, scale: float, m: int = 8) -> np.ndarray:
    from ambigrasp.perception.rotations import _qmul

    base = np.array([1.0, 0.0, 0.0, 0.0])
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0, scale, size=(m, 1))
    jitter = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=1)
    return _qmul(jitter, base[None])


def test_calibrate_sets_cluster_unambiguous_only_when_unambiguous_sets_split() -> None:
    rng = np.random.default_rng(0)
    # Collapsed sets on unambiguous views, wide spreads on ambiguous ones: the paper's case.
    good = [_sample(_spread(rng, 0.05), False) for _ in range(6)]
    good += [_sample(_spread(rng, np.pi), True) for _ in range(6)]
    cfg, fig = calibrate(_FakeEstimator(8), good, limit=100)
    assert (
        fig["ambiguity_balanced_accuracy_val"] == 1.0 and fig["ambiguity_calibration_objects"] == 12
    )
    assert fig["unambiguous_sets_split_val"] == 0.0 and cfg.cluster_unambiguous is False
    # Sets spread on unambiguous views too, if less (our estimators): the threshold still
    # separates them, but the sets it calls unambiguous fall into several modes.
    bad = [_sample(_spread(rng, 1.5), False) for _ in range(6)]
    bad += [_sample(_spread(rng, np.pi), True) for _ in range(6)]
    cfg, fig = calibrate(_FakeEstimator(8), bad, limit=100)
    assert fig["unambiguous_sets_split_val"] > 0.1 and cfg.cluster_unambiguous is True
    assert cfg.ambiguity_threshold == fig["ambiguity_threshold"]
    # M = 1 cannot express ambiguity: the threshold stays, nothing is clustered.
    single = [_sample(_spread(rng, 0.0, m=1), bool(i % 2)) for i in range(4)]
    cfg, fig = calibrate(_FakeEstimator(1), single, limit=100)
    assert cfg.cluster_unambiguous is False and np.isnan(fig["ambiguity_balanced_accuracy_val"])
    assert cfg.ambiguity_threshold == 0.2
