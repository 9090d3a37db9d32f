"""Local render-and-compare refinement: the pattern search and the pose parametrisation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ambigrasp.perception import poseset as P
from ambigrasp.perception import rotations as R
from ambigrasp.perception.refine import pattern_search, refine_pose

K = np.array([[120.0, 0.0, 64.0], [0.0, 110.0, 60.0], [0.0, 0.0, 1.0]])


def test_pattern_search_finds_the_optimum_of_a_separable_bowl() -> None:
    target = np.array([0.3, -0.7])
    x, best, n = pattern_search(
        lambda x: -float(np.sum((x - target) ** 2)),
        [0.0, 0.0],
        [[0.2, 0.2], [0.05, 0.05], [0.01, 0.01]],
        20,
    )
    np.testing.assert_allclose(x, target, atol=0.01)
    assert best == pytest.approx(-float(np.sum((x - target) ** 2)))
    assert n > 10
    # Never worse than the start: a score that only gets worse leaves x0 where it is.
    x, best, n = pattern_search(lambda x: -float(np.abs(x).sum()), [0.0], [[0.1]])
    assert x[0] == 0.0 and best == 0.0 and n == 3


def test_pattern_search_validation() -> None:
    with pytest.raises(ValueError, match="positive finite"):
        pattern_search(lambda x: 0.0, [0.0, 0.0], [[0.1, 0.0]])
    with pytest.raises(ValueError, match="max_sweeps=0; allowed"):
        pattern_search(lambda x: 0.0, [0.0], [[0.1]], 0)
    with pytest.raises(ValueError, match="score returned nan"):
        pattern_search(lambda x: float("nan"), [0.0], [[0.1]])


def test_refine_pose_recovers_a_perturbed_pose() -> None:
    q_true = R.axis_angle_to_quat(np.array([0.2, 0.9, -0.3]), 1.3)
    t_true = np.array([0.03, -0.02, 0.55])

    def score(q: np.ndarray, t: np.ndarray) -> float:
        # Agreement falls with the rotation angle and the translation error, as a render's.
        return -float(R.geodesic_distance(q, q_true)) - 20.0 * float(np.linalg.norm(t - t_true))

    q0 = R.quat_multiply(R.axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), math.radians(6)), q_true)
    t0 = t_true + np.array([0.005, -0.003, 0.01])
    out = refine_pose(score, q0, t0)
    assert math.degrees(float(R.geodesic_distance(out.rotation, q_true))) < 1.0
    assert np.linalg.norm(out.translation_m - t_true) < 0.001
    assert out.score > out.start_score and out.evaluations > 20
    assert out.rotation[0] >= 0.0
    with pytest.raises(ValueError, match="schedule stage"):
        refine_pose(score, q0, t0, schedule=[(0.01, 0.01, 0.01)])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="translation_m must be 3 finite values"):
        refine_pose(score, q0, [0.0, 0.0])


def test_pose_set_refined_replaces_the_robust_pose_and_its_mode() -> None:
    q0 = R.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 0.4)
    other = R.quat_multiply(R.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), math.pi / 2), q0)
    q = np.concatenate([np.tile(q0, (10, 1)), np.tile(other, (10, 1))])
    ps = P.analyze_hypotheses(q, np.full(20, 0.5), [64.0, 60.0], K, cluster_unambiguous=True)
    new_q = R.axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), 0.1)
    out = ps.refined(-new_q, [0.01, 0.02, 0.6])  # the sign is normalised
    np.testing.assert_allclose(out.rotation, R.to_upper_hemisphere(new_q))
    np.testing.assert_array_equal(out.modes[out.best_mode], out.rotation)
    np.testing.assert_array_equal(out.mode_translations_m[out.best_mode], [0.01, 0.02, 0.6])
    other_mode = 1 - out.best_mode
    np.testing.assert_array_equal(out.modes[other_mode], ps.modes[other_mode])
    np.testing.assert_array_equal(out.hypotheses, ps.hypotheses)
    assert out.ambiguous == ps.ambiguous and not out.translation_m.flags.writeable
    with pytest.raises(ValueError, match="translation_m must be 3 finite values"):
        ps.refined(new_q, [0.0, np.nan, 1.0])
