"""Ambiguity: normalised singular values, the threshold, the axis for arcs and discrete modes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from quat_helpers import about_axis, noisy

from ambigrasp.perception import ambiguity as A
from ambigrasp.perception import rotations as R


def test_tight_cluster_is_not_ambiguous(q0: np.ndarray, rng: np.random.Generator) -> None:
    sv = A.singular_values(noisy(q0, 30, 0.05, rng))
    assert sv[0] > 0.99 and sv[1] < 0.05
    assert np.sum(sv**2) == pytest.approx(1.0)
    assert not A.is_ambiguous(noisy(q0, 30, 0.05, rng))


def test_straddling_cluster_is_not_ambiguous(rng: np.random.Generator) -> None:
    center = R.axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), np.pi)
    q = R.to_upper_hemisphere(noisy(center, 30, 0.05, rng))
    assert (q[:, 1:] @ [0, 1.0, 0] > 0).any() and (q[:, 1:] @ [0, 1.0, 0] < 0).any()
    assert A.singular_values(q)[1] < 0.05
    assert not A.is_ambiguous(q)


def test_two_modes_180_deg(q0: np.ndarray) -> None:
    q = about_axis([1, 0, 0], np.repeat([0.0, np.pi], 10), q0)
    sv = A.singular_values(q)
    np.testing.assert_allclose(sv, [np.sqrt(0.5), np.sqrt(0.5), 0, 0], atol=1e-7)
    assert A.is_ambiguous(q)
    np.testing.assert_allclose(np.abs(A.ambiguity_axis(q)), [1, 0, 0], atol=1e-7)


@pytest.mark.parametrize("phi", [np.pi / 2, np.pi, 2 * np.pi])
def test_uniform_arc_sigma2_closed_form(q0: np.ndarray, phi: float) -> None:
    q = about_axis([0, 1, 0], np.linspace(-phi / 2, phi / 2, 2001), q0)
    expected = np.sqrt(0.5 - np.sin(phi / 2) / phi)
    assert A.singular_values(q)[1] == pytest.approx(expected, abs=2e-3)


@pytest.mark.parametrize("axis", [[0, 0, 1], [1, 1, 0], [0.2, -0.7, 0.4]])
def test_axis_of_arc_and_four_modes(
    q0: np.ndarray, axis: list[float], rng: np.random.Generator
) -> None:
    s = np.asarray(axis) / np.linalg.norm(axis)
    arc = about_axis(axis, rng.uniform(-0.8, 0.8, 30), q0)
    four = about_axis(axis, np.repeat(np.arange(4) * np.pi / 2, 8), q0)
    for q in (arc, four):
        assert abs(A.ambiguity_axis(q) @ s) == pytest.approx(1.0, abs=1e-9)
    noisy_arc = R.quat_multiply(R.quat_exp(rng.normal(scale=0.01, size=(30, 3))), arc)
    assert abs(A.ambiguity_axis(noisy_arc) @ s) > 0.99


@pytest.mark.parametrize("axis", [[0, 0, 1], [0.3, -0.5, 0.8]])
def test_axis_of_an_arc_with_its_end_over_end_flip(
    q0: np.ndarray, axis: list[float], rng: np.random.Generator
) -> None:
    """A plain cylinder's hypotheses: a full turn about s plus the flipped copy (a half turn
    about an axis orthogonal to s). The two arcs span orthogonal planes of R^4, so the scatter
    is isotropic and a single reference point is arbitrary; the pairwise turns still give s."""
    s = np.asarray(axis) / np.linalg.norm(axis)
    ortho = np.cross(s, [1.0, 0.0, 0.0] if abs(s[0]) < 0.9 else [0.0, 1.0, 0.0])
    flip = R.axis_angle_to_quat(ortho / np.linalg.norm(ortho), np.pi)
    arc = about_axis(s, rng.uniform(-np.pi, np.pi, 15), q0)
    flipped = about_axis(s, rng.uniform(-np.pi, np.pi, 15), R.quat_multiply(flip, q0))
    q = np.concatenate([arc, flipped])
    assert A.singular_values(q)[1] > 0.45  # near-isotropic: sigma ~ (1/2, 1/2, 1/2, 1/2)
    assert abs(A.ambiguity_axis(q) @ s) > np.cos(np.deg2rad(1.0))
    noisy_q = R.quat_multiply(R.quat_exp(rng.normal(scale=0.05, size=(30, 3))), q)
    assert abs(A.ambiguity_axis(noisy_q) @ s) > np.cos(np.deg2rad(8.0))


def test_axis_of_two_noisy_modes_half_a_turn_apart(
    q0: np.ndarray, rng: np.random.Generator
) -> None:
    """Two modes 180 deg about s with a few degrees of noise: the turns within a mode are
    noise (below ARC_MIN_RAD), so the half turns between the modes give the axis."""
    s = np.array([0.6, 0.0, 0.8])
    two = about_axis(s, np.repeat([0.0, np.pi], 15), q0)
    q = R.quat_multiply(R.quat_exp(rng.normal(scale=0.04, size=(30, 3))), two)
    assert abs(A.ambiguity_axis(q) @ s) > np.cos(np.deg2rad(5.0))


def test_axis_of_two_modes_is_not_decided_by_a_hypothesis_off_both(
    q0: np.ndarray, rng: np.random.Generator
) -> None:
    """A two-fold set whose 28 hypotheses sit on its two modes and two off both (70 deg about
    another axis): their 2 x 27 turns point along that axis and their mean sin^2 exceeded the
    arc threshold, so the outliers' axis was returned (~90 deg off); the median turn is noise."""
    s = np.array([0.6, 0.0, 0.8])
    two = about_axis(s, np.repeat([0.0, np.pi], 14), q0)
    two = R.quat_multiply(R.quat_exp(rng.normal(scale=0.03, size=(28, 3))), two)
    off = about_axis([0.0, 1.0, 0.0], np.deg2rad([70.0, -65.0]), q0)
    q = np.concatenate([two, off])
    assert abs(A.ambiguity_axis(q) @ s) > np.cos(np.deg2rad(5.0))
    # The arc test still holds for a genuine arc with a half-turn partner (the flipped cylinder
    # above) and for an arc alone, with a few hypotheses off it.
    arc = about_axis(s, rng.uniform(-np.pi, np.pi, 28), q0)
    assert abs(A.ambiguity_axis(np.concatenate([arc, off])) @ s) > np.cos(np.deg2rad(5.0))


def test_axis_degenerate_and_threshold_validation(q0: np.ndarray) -> None:
    np.testing.assert_array_equal(A.ambiguity_axis(np.tile(q0, (5, 1))), [0, 0, 1])
    with pytest.raises(ValueError, match="threshold"):
        A.is_ambiguous(np.tile(q0, (5, 1)), threshold=0.9)
    with pytest.raises(ValueError, match="zero-norm"):
        A.singular_values(np.zeros((3, 4)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_invariances(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q0 = R.to_upper_hemisphere(rng.normal(size=4))
    s = rng.normal(size=3)
    s /= np.linalg.norm(s)
    q = about_axis(s, rng.uniform(-1.0, 1.0, 20), q0)
    g = R.to_upper_hemisphere(rng.normal(size=4))
    sv = A.singular_values(q)
    signs = rng.choice([-1.0, 1.0], size=(20, 1))
    perm = rng.permutation(20)
    np.testing.assert_allclose(
        A.singular_values(q[perm] * signs), sv, atol=1e-6
    )  # sqrt of ~1e-16 eigenvalues
    np.testing.assert_allclose(
        A.singular_values(R.quat_multiply(g, q)), sv, atol=1e-6
    )  # sqrt of ~1e-16 eigenvalues
    np.testing.assert_allclose(
        A.singular_values(R.quat_multiply(q, g)), sv, atol=1e-6
    )  # sqrt of ~1e-16 eigenvalues
    # left-rotating the set rotates the axis; right-multiplying (other object frame) keeps it
    rot = R.quat_to_matrix(g)
    assert abs(A.ambiguity_axis(R.quat_multiply(g, q)) @ (rot @ s)) == pytest.approx(1, abs=1e-7)
    assert abs(A.ambiguity_axis(R.quat_multiply(q, g)) @ s) == pytest.approx(1, abs=1e-7)
    assert abs(A.ambiguity_axis(q[perm] * signs) @ s) == pytest.approx(1, abs=1e-7)
