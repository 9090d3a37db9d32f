"""Mean shift: known partitions, agreement with scikit-learn, ordering, invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from quat_helpers import about_axis, noisy
from sklearn.cluster import MeanShift
from sklearn.metrics import adjusted_rand_score

from ambigrasp.perception import clustering as C
from ambigrasp.perception import rotations as R


def _modes(q0: np.ndarray, k: int, rng: np.random.Generator, n: int = 30, sigma: float = 0.04):
    centers = about_axis([0, 0, 1], np.arange(k) * (2 * np.pi / k if k > 2 else np.pi), q0)
    labels = np.arange(n) % k
    rng.shuffle(labels)
    q = R.quat_multiply(R.quat_exp(rng.normal(scale=sigma, size=(n, 3))), centers[labels])
    return q, labels, centers


@pytest.mark.parametrize("k", [1, 2, 4])
def test_known_modes_and_sklearn_partition(
    q0: np.ndarray, rng: np.random.Generator, k: int
) -> None:
    q, labels, centers = _modes(q0, k, rng)
    found, lab = C.mean_shift(q, 0.5)
    assert found.shape == (k, 4) and lab.shape == (30,)
    assert adjusted_rand_score(labels, lab) == 1.0
    # sklearn on sign-aligned quaternions with the chordal bandwidth 2 sin(b / 4)
    aligned = (
        q * np.sign(q @ R.to_upper_hemisphere(q0))[:, None] if k == 1 else R.to_upper_hemisphere(q)
    )
    sk = MeanShift(bandwidth=2 * np.sin(0.5 / 4)).fit(aligned)
    assert adjusted_rand_score(sk.labels_, lab) == 1.0
    for j in range(k):
        # each centre is the geodesic median of its members
        np.testing.assert_allclose(found[j], R.geodesic_median(q[lab == j]), atol=1e-8)
        assert R.geodesic_distance(found[j], centers).min() < 0.05
    assert np.all(found[:, 0] >= 0)


def test_order_by_size_and_outlier(q0: np.ndarray, rng: np.random.Generator) -> None:
    q = np.concatenate(
        [
            noisy(q0, 5, 0.02, rng),
            noisy(R.quat_exp([0, 2.0, 0]), 20, 0.02, rng),
            R.quat_exp([[2.0, 0, 0]]),
        ]
    )
    _centers, lab = C.mean_shift(q, 0.4)
    assert np.bincount(lab).tolist() == [20, 5, 1]
    assert lab[-1] == 2 and np.all(lab[5:25] == 0)


def test_connected_arc_is_one_cluster(q0: np.ndarray) -> None:
    q = about_axis([1, 0, 0], np.linspace(-1.5, 1.5, 30), q0)
    centers, lab = C.mean_shift(q, 0.5)
    assert centers.shape == (1, 4) and np.all(lab == 0)
    # 30 points: the median is anywhere between the two middle ones (0.1 rad apart)
    assert R.geodesic_distance(centers[0], q0) <= 0.5 * 3.0 / 29 + 1e-9


def test_straddling_cluster(rng: np.random.Generator) -> None:
    q = noisy(R.axis_angle_to_quat(np.array([0, 0, 1.0]), np.pi), 30, 0.05, rng)
    centers, _lab = C.mean_shift(q, 0.5)
    assert centers.shape == (1, 4)


def test_bandwidth_validation(q0: np.ndarray) -> None:
    with pytest.raises(ValueError, match="bandwidth"):
        C.mean_shift(q0[None], 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        C.mean_shift([[np.nan, 0, 0, 1.0]], 0.3)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_invariances(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q0 = R.to_upper_hemisphere(rng.normal(size=4))
    q, _labels, _ = _modes(q0, 4, rng)
    centers, lab = C.mean_shift(q, 0.5)
    g = R.to_upper_hemisphere(rng.normal(size=4))
    perm = rng.permutation(30)
    signs = rng.choice([-1.0, 1.0], size=(30, 1))
    for variant, expect in (
        (R.quat_multiply(g, q), R.quat_multiply(g, centers)),
        (R.quat_multiply(q, g), R.quat_multiply(centers, g)),
        (q * signs, centers),
    ):
        c2, l2 = C.mean_shift(variant, 0.5)
        assert adjusted_rand_score(lab, l2) == 1.0
        assert R.geodesic_distance(c2[:, None], expect[None]).min(axis=1).max() < 1e-6
    c3, l3 = C.mean_shift(q[perm], 0.5)
    assert adjusted_rand_score(lab[perm], l3) == 1.0
    assert R.geodesic_distance(c3[:, None], centers[None]).min(axis=1).max() < 1e-6


def test_small_modes_have_exact_medians(q0: np.ndarray) -> None:
    """A one-member mode's centre is the member; a two-member mode's is the midpoint of the arc
    between them (every arc point is a median; the midpoint is the symmetric choice)."""
    far = R.quat_multiply(R.axis_angle_to_quat(np.array([1.0, 0, 0]), np.pi / 2), q0)
    pair = R.quat_multiply(R.axis_angle_to_quat(np.array([0, 0, 1.0]), np.array([-0.1, 0.1])), far)
    q = np.vstack([q0[None], pair[:1], -pair[1:]])  # the sign flip must not matter
    centers, labels = C.mean_shift(q, 0.5)
    assert centers.shape[0] == 2
    assert labels.tolist() == [1, 0, 0]
    np.testing.assert_allclose(centers[1], R.to_upper_hemisphere(q0), atol=1e-15)
    np.testing.assert_allclose(centers[0], R.to_upper_hemisphere(far), atol=1e-12)
    # A duplicated member outweighs the third: that mode's median is the duplicate, exactly.
    centers, _ = C.mean_shift(np.vstack([q, -pair[:1]]), 0.5)
    np.testing.assert_allclose(centers[0], R.to_upper_hemisphere(pair[0]), atol=1e-15)
