"""Bingham distribution on S^3 for quaternion hypotheses (seed paper, Sec. 4.1 and supplement).

Quaternions are w-x-y-z, unit norm; the density is antipodally symmetric (``p(q) = p(-q)``):

    p(x) = exp(sum_i z_i (m_i . x)^2) / F(Z),   z_1 <= z_2 <= z_3 <= z_4 = 0,

with ``M = [m_1 .. m_4]`` orthogonal (the last column is the mode) and the normalisation
constant ``F(Z) = integral over S^3 of exp(sum_i z_i x_i^2) dS`` (``F(0) = 2 pi^2``, the area
of S^3).

Normalisation constant: Wood's one-dimensional representation (Wood, *Simulation of the von
Mises Fisher distribution*, 1994, uses the same reduction of a sphere integral to one Bessel
integral). Writing ``x = (cos(phi) u, sin(phi) v)`` with ``u, v`` on circles and ``t = cos^2 phi``,

    F(Z) = 2 pi^2 * integral_0^1 e^{t (z1+z2)/2} I0(t (z1-z2)/2)
                                  e^{(1-t)(z3+z4)/2} I0((1-t)(z3-z4)/2) dt,

evaluated with exponentially scaled Bessel functions (``scipy.special.ive``) on a fixed
composite Gauss-Legendre rule whose panels are graded geometrically towards both ends, where
the integrand varies on the scale ``1/|z|``. Relative accuracy is ~1e-12 for Z in
``[-900, 0]^3`` (checked against adaptive ``scipy.integrate.quad`` in the tests) and the rule is
vectorised, which makes maximum-likelihood fitting fast. The gradient uses
``d/da [e^{(a+b)/2} I0((a-b)/2)] = e^{(a+b)/2} (I0 + I1)((a-b)/2) / 2``.

Fitting is maximum likelihood (Bingham 1974): ``M`` = eigenvectors of the scatter matrix
``(1/N) sum q q^T`` (ascending eigenvalues, so the mode is last), and ``Z`` solves the moment
equations ``dF/dz_i / F = lambda_i`` (i = 1..3), i.e. minimises the convex
``log F(Z) - sum_i z_i lambda_i`` over ``[Z_FLOOR, 0]^3``. Degenerate inputs (identical
hypotheses, eigenvalue 0) hit the documented floor ``Z_FLOOR = -900`` instead of ``-inf``.

Sampling: rejection from an angular central Gaussian envelope (Kent, Ganeiber & Mardia 2013,
*A new method to simulate the Bingham and related distributions*), exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy import optimize, special

from .rotations import FloatArray, validate_quaternion_set, validate_quaternions

Z_FLOOR = -900.0  # most concentrated Bingham we fit: ~2.7 deg of rotation std per axis
_S3_AREA = 2.0 * np.pi**2


def _graded_rule() -> tuple[FloatArray, FloatArray]:
    """Nodes and weights on [0, 1]: 16-point Gauss-Legendre panels, geometrically graded."""
    x, w = np.polynomial.legendre.leggauss(16)
    edges = np.concatenate(([0.0], np.geomspace(1e-7, 0.5, 25)))
    edges = np.concatenate((edges, 1.0 - edges[-2::-1]))
    a, b = edges[:-1, None], edges[1:, None]
    nodes = (0.5 * (b - a) * x + 0.5 * (b + a)).ravel()
    weights = (0.5 * (b - a) * w).ravel()
    return nodes, weights


_T, _W = _graded_rule()


def _as_z4(z: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Validate ``Z`` ``(..., 3)`` or ``(..., 4)``; return the full ``(..., 4)`` and the shift.

    A length-4 ``Z`` need not end in 0: ``F(Z + c) = e^c F(Z)`` because ``|x| = 1``, so the
    constant is computed for ``Z - max(Z)`` and rescaled.
    """
    arr = np.asarray(z, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] not in (3, 4):
        raise ValueError(f"Z must have shape (..., 3) or (..., 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Z must be finite, got {arr}")
    if arr.shape[-1] == 3:
        arr = np.concatenate((arr, np.zeros((*arr.shape[:-1], 1))), axis=-1)
    shift = arr.max(axis=-1)
    return arr - shift[..., None], shift


def _pair_terms(t: FloatArray, a: FloatArray, b: FloatArray) -> tuple[FloatArray, ...]:
    """``g = e^{t(a+b)/2} I0(t(a-b)/2)`` and its derivatives in a and b, for ``a, b <= 0``.

    ``t`` is ``(N,)``, ``a, b`` are ``(...,)``; results are ``(..., N)``.
    """
    a = a[..., None]
    b = b[..., None]
    y = t * (a - b) * 0.5
    # e^{t(a+b)/2} I0(y) = ive(0, y) e^{t(a+b)/2 + |y|} = ive(0, y) e^{t max(a, b)}.
    scale = np.exp(t * np.maximum(a, b))
    i0 = special.ive(0, y) * scale
    i1 = special.ive(1, y) * scale
    return i0, 0.5 * t * (i0 + i1), 0.5 * t * (i0 - i1)


def _f_and_grad(z4: FloatArray) -> tuple[FloatArray, FloatArray]:
    """F and dF/dz for validated, shifted ``z4 (..., 4)`` (max entry 0)."""
    g12, d1, d2 = _pair_terms(_T, z4[..., 0], z4[..., 1])
    g34, d3, d4 = _pair_terms(1.0 - _T, z4[..., 2], z4[..., 3])
    f = _S3_AREA * (g12 * g34) @ _W
    grad = _S3_AREA * np.stack(
        ((d1 * g34) @ _W, (d2 * g34) @ _W, (g12 * d3) @ _W, (g12 * d4) @ _W), axis=-1
    )
    return f, grad


def normalization_constant(z: ArrayLike) -> FloatArray | float:
    """Bingham normalisation constant ``F(Z) = integral_{S^3} exp(sum_i z_i x_i^2) dS``.

    Args:
        z: ``(..., 3)`` (``z_4 = 0`` implied) or ``(..., 4)``; any order, any finite values
            (accuracy ~1e-12 relative is verified for ``[-900, 0]^3``).

    Returns:
        ``F`` with the leading shape of ``z`` (a float for a single ``Z``).
    """
    z4, shift = _as_z4(z)
    f, _ = _f_and_grad(z4)
    out = f * np.exp(shift)
    return float(out) if np.ndim(out) == 0 else out


def normalization_constant_grad(z: ArrayLike) -> FloatArray:
    """Gradient ``dF/dz_i = integral_{S^3} x_i^2 exp(sum_j z_j x_j^2) dS``, shape ``(..., 4)``.

    For a length-3 ``z`` the 4th entry is the derivative with respect to the implied
    ``z_4 = 0``. ``sum_i dF/dz_i = F`` (since ``|x| = 1``).
    """
    z4, shift = _as_z4(z)
    _, grad = _f_and_grad(z4)
    return grad * np.exp(shift)[..., None]


@dataclass(frozen=True)
class Bingham:
    """A Bingham distribution on S^3 (w-x-y-z quaternions).

    Attributes:
        M: ``(4, 4)`` orthogonal; columns are the axes, the last column is the mode.
        Z: ``(4,)`` concentrations, ``z1 <= z2 <= z3 <= z4 = 0``.
        F: normalisation constant ``F(Z)``.
    """

    M: FloatArray
    Z: FloatArray
    F: float = field(default=float("nan"))

    def __post_init__(self) -> None:
        m = np.array(self.M, dtype=np.float64)
        z = np.array(self.Z, dtype=np.float64)
        if m.shape != (4, 4) or not np.allclose(m.T @ m, np.eye(4), atol=1e-8):
            raise ValueError(f"M must be a 4x4 orthogonal matrix, got shape {m.shape}")
        if z.shape != (4,) or not np.all(np.isfinite(z)):
            raise ValueError(f"Z must be 4 finite values, got {z}")
        if np.any(np.diff(z) < 0) or z[3] != 0.0:
            raise ValueError(f"Z must satisfy z1 <= z2 <= z3 <= z4 = 0, got {z}")
        m.setflags(write=False)
        z.setflags(write=False)
        object.__setattr__(self, "M", m)
        object.__setattr__(self, "Z", z)
        if not np.isfinite(self.F):
            object.__setattr__(self, "F", float(normalization_constant(z[:3])))

    @property
    def mode(self) -> FloatArray:
        """The most likely quaternion ``(4,)`` (last column of ``M``), upper hemisphere."""
        m = self.M[:, 3]
        return m * np.copysign(1.0, m[0]) if m[0] != 0 else m.copy()

    def log_pdf(self, q: ArrayLike) -> FloatArray:
        """Log density of quaternions ``q (..., 4)`` (w-x-y-z) with respect to the area on S^3."""
        x = validate_quaternions(q)
        proj = x @ self.M
        return (proj * proj) @ self.Z - np.log(self.F)

    def pdf(self, q: ArrayLike) -> FloatArray:
        """Density of quaternions ``q (..., 4)``; integrates to 1 over S^3."""
        return np.exp(self.log_pdf(q))

    def sample(self, n: int, rng: np.random.Generator) -> FloatArray:
        """Draw ``n`` exact samples ``(n, 4)`` (w-x-y-z, upper hemisphere).

        Kent, Ganeiber & Mardia (2013): with ``A = -diag(Z)`` in the ``M`` basis, propose from
        the angular central Gaussian with ``Omega = I + 2A/b`` (``b`` solves
        ``sum_i 1/(b + 2 a_i) = 1``) and accept with ``exp(-x'Ax) (x'Omega x)^2 / M*``,
        ``M* = exp(-(4 - b)/2) (4/b)^2``.
        """
        if not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        a = -self.Z
        b = optimize.brentq(lambda x: np.sum(1.0 / (x + 2.0 * a)) - 1.0, 1e-12, 4.0)
        omega = 1.0 + 2.0 * a / b
        log_bound = -0.5 * (4.0 - b) + 2.0 * np.log(4.0 / b)
        out = np.empty((0, 4))
        while out.shape[0] < n:
            batch = max(16, int(1.5 * (n - out.shape[0])) + 16)
            y = rng.standard_normal((batch, 4)) / np.sqrt(omega)
            x = y / np.linalg.norm(y, axis=1, keepdims=True)
            log_ratio = -(x * x) @ a + 2.0 * np.log((x * x) @ omega) - log_bound
            accept = np.log(rng.random(batch)) < log_ratio
            out = np.concatenate((out, x[accept]))
        q = out[:n] @ self.M.T
        return q * np.where(q[:, :1] < 0.0, -1.0, 1.0)


def fit_bingham(q: ArrayLike, weights: ArrayLike | None = None) -> Bingham:
    """Maximum-likelihood Bingham fit to quaternions ``q (N, 4)`` (w-x-y-z, any signs).

    ``M`` from the eigenvectors of the (weighted) scatter matrix, ascending eigenvalues, so the
    last column is the mode; ``Z`` by moment matching ``dF/dz_i / F = lambda_i`` (the ML
    equations), solved as a bounded convex minimisation. ``Z`` is clamped to
    ``[Z_FLOOR, 0] = [-900, 0]``, so identical or planar hypothesis sets give finite
    concentrations instead of ``-inf``.
    """
    arr = validate_quaternion_set(q)
    w = np.ones(arr.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (arr.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"weights must be ({arr.shape[0]},), finite, >= 0, positive sum")
    scatter = (arr * (w / w.sum())[:, None]).T @ arr
    vals, vecs = np.linalg.eigh(scatter)
    vals = np.clip(vals, 0.0, 1.0)
    lam = vals[:3]

    def objective(z3: FloatArray) -> tuple[float, FloatArray]:
        z4 = np.append(z3, 0.0)
        f, grad = _f_and_grad(z4)
        return float(np.log(f) - z3 @ lam), grad[:3] / f - lam

    # Start from the high-concentration asymptote z_i ~ -1 / (2 lambda_i).
    start = np.clip(-0.5 / np.maximum(lam, 1e-12), Z_FLOOR, -1e-3)
    res = optimize.minimize(
        objective,
        start,
        jac=True,
        method="L-BFGS-B",
        bounds=[(Z_FLOOR, 0.0)] * 3,
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 500},
    )
    z = np.append(np.sort(np.minimum(res.x, 0.0)), 0.0)
    return Bingham(M=vecs, Z=z)
