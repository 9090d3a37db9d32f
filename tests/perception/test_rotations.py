"""Rotations: distances, hemisphere map, conversions, geodesic median / Karcher mean / std."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from quat_helpers import about_axis, noisy
from scipy import optimize
from scipy.spatial.transform import Rotation

from ambigrasp.perception import rotations as R


def _cost(q: np.ndarray, x: np.ndarray) -> float:
    return float(R.geodesic_distance(x[None, :], q).sum())


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros((3, 4)), "zero-norm"),
        (np.array([[1.0, np.nan, 0, 0]]), "non-finite"),
        (np.array([[1.0, np.inf, 0, 0]]), "non-finite"),
        (np.ones((3, 3)), r"shape \(\.\.\., 4\)"),
        (np.float64(1.0), r"shape \(\.\.\., 4\)"),
    ],
)
def test_validation_messages(bad: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        R.validate_quaternions(bad)
    with pytest.raises(ValueError, match=match):
        R.geodesic_median(bad if np.ndim(bad) == 2 else [bad])


def test_validation_names_argument_and_normalises() -> None:
    with pytest.raises(ValueError, match="hyp"):
        R.validate_quaternions(np.zeros(4), name="hyp")
    out = R.validate_quaternions([2.0, 0, 0, 0])
    np.testing.assert_allclose(out, [1.0, 0, 0, 0])


def test_geodesic_distance_known_values(q0: np.ndarray) -> None:
    q = R.axis_angle_to_quat(np.array([0.0, 0, 1]), np.array([0.0, 0.3, np.pi, 1e-9]))
    d = R.geodesic_distance(q[0], q)
    np.testing.assert_allclose(d, [0.0, 0.3, np.pi, 1e-9], rtol=1e-9, atol=1e-15)
    assert R.geodesic_distance(q0, -q0) == pytest.approx(0.0, abs=1e-15)
    # broadcasting: (2, 1, 4) x (3, 4) -> (2, 3)
    assert R.geodesic_distance(q[:2, None, :], q[:3]).shape == (2, 3)


def test_upper_hemisphere_and_product_match_scipy(rng: np.random.Generator) -> None:
    a = R.to_upper_hemisphere(rng.normal(size=(20, 4)))
    b = R.to_upper_hemisphere(rng.normal(size=(20, 4)))
    assert np.all(a[:, 0] >= 0)
    ref = Rotation.from_quat(a[:, [1, 2, 3, 0]]) * Rotation.from_quat(b[:, [1, 2, 3, 0]])
    mine = R.quat_multiply(a, b)
    np.testing.assert_allclose(
        R.geodesic_distance(mine, ref.as_quat()[:, [3, 0, 1, 2]]), 0.0, atol=1e-7
    )
    np.testing.assert_allclose(
        R.quat_to_matrix(a), Rotation.from_quat(a[:, [1, 2, 3, 0]]).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(R.matrix_to_quat(R.quat_to_matrix(a)), a, atol=1e-12)
    np.testing.assert_allclose(R.quat_exp(R.quat_log(a)), a, atol=1e-12)
    # w == 0 exactly: tie broken on the first non-zero imaginary component
    np.testing.assert_allclose(R.to_upper_hemisphere([0.0, -1.0, 0.0, 0.0]), [0.0, 1.0, 0.0, 0.0])


def test_median_single_identical_antipodal(q0: np.ndarray) -> None:
    up = R.to_upper_hemisphere(q0)
    np.testing.assert_array_equal(R.geodesic_median(q0[None]), up)
    for q in (np.tile(q0, (7, 1)), np.stack([q0, -q0, q0, -q0])):
        for fn in (R.geodesic_median, R.karcher_mean):
            out = fn(q)
            assert np.all(np.isfinite(out))
            assert R.geodesic_distance(out, q0) < 1e-7
        assert R.rotation_std(q) < 1e-7


def test_median_straddling_hemisphere_boundary(rng: np.random.Generator) -> None:
    center = R.axis_angle_to_quat(np.array([1.0, 0.2, 0.0]), np.pi)  # w = 0
    q = noisy(center, 25, 0.05, rng)
    assert (q[:, 0] > 0).any() and (q[:, 0] < 0).any()
    q = R.to_upper_hemisphere(q)
    for fn in (R.geodesic_median, R.karcher_mean):
        assert R.geodesic_distance(fn(q), center) < 0.05
    assert R.rotation_std(q) < 0.15


def test_median_rejects_outliers_mean_does_not(q0: np.ndarray, rng: np.random.Generator) -> None:
    q = np.concatenate([noisy(q0, 24, 0.01, rng), noisy(R.quat_exp([2.0, 0, 0]), 6, 0.01, rng)])
    assert R.geodesic_distance(R.geodesic_median(q), q0) < 0.02
    assert R.geodesic_distance(R.karcher_mean(q), q0) > 0.2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_median_is_optimal_against_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = noisy(R.to_upper_hemisphere(rng.normal(size=4)), 15, 0.4, rng)
    w = rng.uniform(0.2, 2.0, 15)
    ours = R.geodesic_median(q, weights=w)

    def cost(v: np.ndarray) -> float:
        x = R.quat_exp(v)
        return float((w * R.geodesic_distance(x[None], q)).sum())

    best = np.inf
    for start in q[:8]:
        res = optimize.minimize(
            cost,
            R.quat_log(start),
            method="Nelder-Mead",
            options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000},
        )
        best = min(best, res.fun)
    assert cost(R.quat_log(ours)) <= best + 1e-8


def test_median_on_a_data_point_is_exact(q0: np.ndarray, rng: np.random.Generator) -> None:
    """Three points on one geodesic: the middle one is the median. A heavy point among light
    ones is too. Both are returned exactly (the subgradient check), not approached."""
    arc = about_axis([0.0, 1.0, 0.0], np.array([-0.4, 0.1, 0.7]), q0)
    np.testing.assert_allclose(
        R.to_upper_hemisphere(R.geodesic_median(arc)), R.to_upper_hemisphere(arc[1]), atol=1e-15
    )
    q = noisy(q0, 9, 0.3, rng)
    w = np.ones(9)
    w[4] = 8.5  # more than the pull of the other 8 (at most 8)
    med = R.geodesic_median(q, weights=w)
    np.testing.assert_allclose(med, R.to_upper_hemisphere(q[4]), atol=1e-15)
    # Duplicates share their weight: two copies of a point outweigh one other point.
    dup = np.stack([q0, -q0, arc[0]])
    np.testing.assert_allclose(R.geodesic_median(dup), R.to_upper_hemisphere(q0), atol=1e-15)


@pytest.mark.parametrize("seed", [3, 4])
def test_median_off_the_data_is_unchanged_by_the_vertex_check(seed: int) -> None:
    """Where no data point satisfies the optimality condition the iterations run as before and
    reach the brute-force optimum's first-order condition (zero tangent gradient)."""
    rng = np.random.default_rng(seed)
    q = noisy(R.to_upper_hemisphere(rng.normal(size=4)), 12, 0.3, rng)
    med = R.geodesic_median(q)
    v = R.quat_log(R.quat_multiply(R.quat_conjugate(med)[None], q))
    n = np.linalg.norm(v, axis=1)
    assert n.min() > 1e-6
    assert np.linalg.norm((v / n[:, None]).sum(axis=0)) < 1e-6


def test_karcher_mean_is_stationary(q0: np.ndarray, rng: np.random.Generator) -> None:
    q = noisy(q0, 30, 0.3, rng)
    mean = R.karcher_mean(q)
    rel = R.quat_log(R.quat_multiply(R.quat_conjugate(mean)[None], q))
    np.testing.assert_allclose(rel.mean(axis=0), 0.0, atol=1e-9)


def test_rotation_std_of_arc(q0: np.ndarray) -> None:
    angles = np.linspace(-0.5, 0.5, 101)
    q = about_axis([0, 0, 1], angles, q0)
    assert R.rotation_std(q) == pytest.approx(np.sqrt(np.mean(angles**2)), rel=1e-6)


def test_weights_validation(q0: np.ndarray) -> None:
    with pytest.raises(ValueError, match="weights"):
        R.geodesic_median(np.tile(q0, (3, 1)), weights=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="weights"):
        R.karcher_mean(np.tile(q0, (3, 1)), weights=[1.0, 1.0])


quat = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1
)


@settings(max_examples=25, deadline=None)
@given(g=quat, seed=st.integers(0, 10_000))
def test_invariances(g: list[float], seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = R.validate_quaternions(g)
    q = noisy(R.to_upper_hemisphere(rng.normal(size=4)), 12, 0.3, rng)
    med, mean = R.geodesic_median(q), R.karcher_mean(q)
    std = R.rotation_std(q)
    # left and right multiplication of every input moves the output the same way
    assert (
        R.geodesic_distance(R.geodesic_median(R.quat_multiply(g, q)), R.quat_multiply(g, med))
        < 1e-6
    )
    assert (
        R.geodesic_distance(R.geodesic_median(R.quat_multiply(q, g)), R.quat_multiply(med, g))
        < 1e-6
    )
    assert (
        R.geodesic_distance(R.karcher_mean(R.quat_multiply(g, q)), R.quat_multiply(g, mean)) < 1e-6
    )
    # permutation and sign flips change nothing
    perm = rng.permutation(12)
    signs = rng.choice([-1.0, 1.0], size=(12, 1))
    assert R.geodesic_distance(R.geodesic_median(q[perm] * signs), med) < 1e-6
    assert R.geodesic_distance(R.karcher_mean(q[perm] * signs), mean) < 1e-6
    assert R.rotation_std(R.quat_multiply(g, q[perm] * signs)) == pytest.approx(std, abs=1e-7)
