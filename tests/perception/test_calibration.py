"""Threshold calibration of Algorithm 1 (perception.calibration) on constructed sigma_2
values and on a fake estimator's hypotheses (no rendering)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from ambigrasp.perception.calibration import (
    DENSITY_CONCENTRATIONS,
    calibrate,
    calibrate_density,
    calibrate_threshold,
)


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
        box = [10.0, 10.0, 50.0, 50.0]
        det = SimpleNamespace(
            class_id=0,
            box_xyxy=box,
            quaternions=q,
            depths_m=np.full(len(q), 0.5),
            center_px=np.array([30.0, 30.0]),
            score=0.9,
        )
        return [[det]]

    def replace(self, **changes: Any) -> _FakeEstimator:
        other = _FakeEstimator(self.num_hypotheses)
        other.config = self.config.with_analysis(**changes)
        return other

    def analyze(self, det: SimpleNamespace, K: Any, mode_scorer: Any = None) -> Any:
        """The real ``Estimator.analyze`` (it reads only ``config.analysis``)."""
        from ambigrasp.perception.inference import Estimator

        return Estimator.analyze(self, det, K, mode_scorer)  # type: ignore[arg-type]  # a duck-typed fake


_IDENTITY = np.array([[1.0, 0.0, 0.0, 0.0]])


def _sample(q: np.ndarray, ambiguous: bool, truth: np.ndarray = _IDENTITY) -> dict[str, object]:
    image = np.zeros((8, 8, 3), dtype=np.uint8).view(_Image)
    image.hypotheses = q
    return {
        "image": image,
        "K": np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]]),
        "classes": np.array([0]),
        "boxes": np.array([[10.0, 10.0, 50.0, 50.0]]),
        "ambiguous": np.array([ambiguous]),
        "equivalent_quaternions": truth,
        "equivalent_offsets": np.array([0, len(truth)]),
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
    assert cfg.cluster_unambiguous is False and fig["ambiguity_balanced_accuracy_val"] is None
    assert cfg.ambiguity_threshold == 0.2


def test_density_calibration_picks_the_best_held_out_concentration_per_class() -> None:
    grid = (25.0, 100.0, 900.0)
    ll = np.array([[1.0, 2.0, 0.5], [1.2, 1.8, 0.1], [0.0, 1.0, 3.0]])[:, :, None]
    caps, weights, best = calibrate_density(
        np.array([0, 0, 2]), ll, 4, grid, uniform_weights=(0.0,), default=900.0
    )
    # class 0: mean (1.1, 1.9, 0.3) -> 100; class 2: 900; classes 1 and 3 have no views.
    assert caps == (100.0, 900.0, 900.0, 900.0) and weights == (0.0,) * 4
    assert best[0] == pytest.approx(1.9) and best[2] == pytest.approx(3.0)
    assert best[1] is None and best[3] is None
    with pytest.raises(ValueError, match="one column per concentration"):
        calibrate_density(np.array([0]), np.zeros((1, 2, 1)), 1, grid, uniform_weights=(0.0,))
    with pytest.raises(ValueError, match=r"allowed: \(1, 3, 1\)"):
        calibrate_density(np.array([0]), np.zeros((1, 3)), 1, grid, uniform_weights=(0.0,))


def test_density_calibration_picks_the_cap_and_the_uniform_weight_jointly() -> None:
    """Class 0 is best at (900, 0.01), class 1 at (25, 0): the two are chosen together, and
    on a tie the wider cap and the smaller weight win."""
    grid, weights = (25.0, 900.0), (0.0, 0.01)
    ll = np.array(
        [
            [[0.0, 1.0], [2.0, 3.0]],  # class 0
            [[2.0, 1.0], [1.0, 0.0]],  # class 1
            [[1.0, 1.0], [1.0, 1.0]],  # class 2: a tie everywhere
        ]
    )
    cal = calibrate_density(np.array([0, 1, 2]), ll, 3, grid, weights)
    assert cal.concentrations == (900.0, 25.0, 25.0)
    assert cal.uniform_weights == (0.01, 0.0, 0.0)
    assert cal.best == [3.0, 2.0, 1.0]


def test_calibrate_adds_a_uniform_part_where_the_estimator_misses_equivalent_poses() -> None:
    """Hypotheses on one of two equivalent true poses: the other one is missed by every mode,
    so the calibration gives the density a uniform part, which scores the pair far better
    than the best cap alone; an estimator that covers both gets none."""
    from ambigrasp.perception.rotations import axis_angle_to_quat

    half_turn = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.pi)
    pair = np.stack([_IDENTITY[0], half_turn])
    views = [_sample(np.tile(_IDENTITY, (8, 1)), True, truth=pair) for _ in range(4)]
    cfg, fig = calibrate(_FakeEstimator(8), views, limit=100)
    (weight,) = cfg.analysis.density_uniform_weight
    assert weight > 0.0 and fig["density_uniform_weight"] == [weight]
    assert fig["density_log_likelihood_val"][0] > fig["density_log_likelihood_val_cap_only"][0] + 3
    both = np.concatenate([np.tile(_IDENTITY, (4, 1)), np.tile(half_turn, (4, 1))])
    covered = [_sample(both, True, truth=pair) for _ in range(4)]
    cfg, fig = calibrate(_FakeEstimator(8), covered, limit=100)
    assert cfg.analysis.density_uniform_weight == (0.0,)
    assert fig["density_log_likelihood_val"] == fig["density_log_likelihood_val_cap_only"]


def test_calibrate_widens_a_density_sharper_than_the_error() -> None:
    """Repeated hypotheses (a resampled slot) 8 deg off the truth: the uncapped ML fit is the
    sharpest Bingham (|z| = 900) and scores the truth far below what a calibrated, wider one
    does; hypotheses exactly at the truth keep the sharpest."""
    from ambigrasp.perception.rotations import axis_angle_to_quat

    off = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.deg2rad(8.0))
    views = [_sample(np.tile(off, (8, 1)), False) for _ in range(4)]
    cfg, fig = calibrate(_FakeEstimator(8), views, limit=100)
    (cap,) = cfg.analysis.density_concentration
    assert cap < 900.0 and cap in DENSITY_CONCENTRATIONS
    assert fig["density_concentration"] == [cap]
    gain = fig["density_log_likelihood_val"][0] - fig["density_log_likelihood_val_uncalibrated"][0]
    assert gain > 1.0
    exact = [_sample(np.tile(_IDENTITY, (8, 1)), False) for _ in range(4)]
    cfg, _ = calibrate(_FakeEstimator(8), exact, limit=100)
    assert cfg.analysis.density_concentration == (900.0,)
