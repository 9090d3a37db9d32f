"""Bingham: normalisation constant vs reference values and quadrature, gradient, fit/sample."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, special

from ambigrasp.perception import bingham as B


def _quad_reference(z: tuple[float, ...]) -> float:
    """Adaptive quadrature of the same integral with the *other* pairing (z1, z3), (z2, z4)."""
    a, b, c, d = z

    def f(t: float) -> float:
        g1 = np.exp(t * max(a, c)) * special.ive(0, t * (a - c) / 2)
        g2 = np.exp((1 - t) * max(b, d)) * special.ive(0, (1 - t) * (b - d) / 2)
        return g1 * g2

    pts = [min(0.5, 5.0 / (1 + abs(v))) for v in z if v != 0]
    val, _ = integrate.quad(f, 0, 1, epsabs=0, epsrel=1e-12, limit=500, points=pts or None)
    return 2 * np.pi**2 * val


@pytest.mark.parametrize(
    ("z", "expected"),
    [
        ((0.0, 0.0, 0.0), 2 * np.pi**2),
        ((-1.0, -2.0, -3.0), 5.4011378),
        ((-10.0, -10.0, -10.0), 0.38626761),
        ((-100.0, -50.0, -10.0), 0.051656981),
    ],
)
def test_reference_values(z: tuple[float, ...], expected: float) -> None:
    assert B.normalization_constant(z) == pytest.approx(expected, rel=1e-6)
    assert B.normalization_constant((*z, 0.0)) == pytest.approx(expected, rel=1e-6)
    # the shift identity F(Z + c) = e^c F(Z)
    assert B.normalization_constant(np.array((*z, 0.0)) - 2.0) == pytest.approx(
        B.normalization_constant(z) * np.exp(-2.0), rel=1e-12
    )


@pytest.mark.parametrize(
    "z",
    [
        (-900.0, -900.0, -900.0, 0.0),
        (-900.0, -0.5, -3.0, 0.0),
        (-0.2, -450.0, -899.0, 0.0),
        (-37.0, -5.0, -600.0, 0.0),
    ],
)
def test_against_quadrature_over_range(z: tuple[float, ...]) -> None:
    assert B.normalization_constant(z) == pytest.approx(_quad_reference(z), rel=1e-8)


def test_monte_carlo(rng: np.random.Generator) -> None:
    x = rng.standard_normal((400_000, 4))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    z = np.array([-1.0, -2.0, -3.0, 0.0])
    mc = 2 * np.pi**2 * np.exp((x * x) @ z).mean()
    assert B.normalization_constant(z[:3]) == pytest.approx(mc, rel=5e-3)


@pytest.mark.parametrize("z", [(-1.0, -2.0, -3.0), (-300.0, -20.0, -0.5)])
def test_gradient_finite_differences(z: tuple[float, ...]) -> None:
    grad = B.normalization_constant_grad(z)
    z4 = np.array((*z, 0.0))
    for i in range(4):
        h = 1e-5 * max(1.0, abs(z4[i]))
        e = np.zeros(4)
        e[i] = h
        fd = (B.normalization_constant(z4 + e) - B.normalization_constant(z4 - e)) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-6)
    assert grad.sum() == pytest.approx(B.normalization_constant(z), rel=1e-10)


def test_fit_sample_refit(rng: np.random.Generator) -> None:
    m = np.linalg.qr(rng.normal(size=(4, 4)))[0]
    true = B.Bingham(M=m, Z=np.array([-60.0, -25.0, -4.0, 0.0]))
    s = true.sample(6000, rng)
    assert s.shape == (6000, 4) and np.all(s[:, 0] >= 0)
    fit = B.fit_bingham(s)
    np.testing.assert_allclose(fit.Z[:3], true.Z[:3], rtol=0.15)
    assert abs(fit.mode @ true.mode) > 0.999
    assert np.all(np.diff(fit.Z) >= 0) and fit.Z[3] == 0.0
    np.testing.assert_allclose(fit.M.T @ fit.M, np.eye(4), atol=1e-10)


def test_pdf_normalised_and_antipodal(rng: np.random.Generator) -> None:
    b = B.Bingham(M=np.eye(4), Z=np.array([-5.0, -3.0, -1.0, 0.0]))
    x = rng.standard_normal((400_000, 4))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    assert 2 * np.pi**2 * b.pdf(x).mean() == pytest.approx(1.0, rel=5e-3)
    np.testing.assert_allclose(b.pdf(x[:10]), b.pdf(-x[:10]))
    np.testing.assert_allclose(b.log_pdf(x[:10]), np.log(b.pdf(x[:10])))


def test_degenerate_fit_hits_floor() -> None:
    fit = B.fit_bingham(np.tile([0.5, 0.5, 0.5, 0.5], (10, 1)))
    np.testing.assert_allclose(fit.Z, [B.Z_FLOOR] * 3 + [0.0])
    np.testing.assert_allclose(np.abs(fit.mode), [0.5] * 4, atol=1e-12)
    assert np.isfinite(fit.F)


def test_errors() -> None:
    with pytest.raises(ValueError, match="shape"):
        B.normalization_constant([1.0, 2.0])
    with pytest.raises(ValueError, match="z1 <= z2"):
        B.Bingham(M=np.eye(4), Z=np.array([-1.0, -2.0, -3.0, 0.0]))
    with pytest.raises(ValueError, match="zero-norm"):
        B.fit_bingham(np.zeros((3, 4)))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)
