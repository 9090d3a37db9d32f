"""Unit-quaternion rotations and robust rotation averaging (pure numpy).

Convention, everywhere in this module: quaternions are **w-x-y-z** (scalar first, MuJoCo order),
unit norm, shape ``(..., 4)``; ``q`` and ``-q`` are the same rotation. A quaternion ``q`` acts on
a vector by ``v' = q v q^-1``, products compose as matrices do (``quat_multiply(a, b)`` is "first
``b``, then ``a``"). Angles are radians; rotation vectors ("tangent vectors") are axis * angle.

The averaging functions follow Hartley, Trumpf, Dai & Li, *Rotation Averaging*, IJCV 2013, and
Hartley, Aftab & Trumpf, *L1 rotation averaging using the Weiszfeld algorithm*, CVPR 2011, as
the seed paper does (Manhardt et al. 2019, Sec. 3.4, Eq. 11): every iteration maps the inputs
into the tangent space at the current estimate, takes a Euclidean step there and maps back.
Signs are aligned to the current estimate before each log map, so sets that straddle the
``w = 0`` hemisphere boundary, or contain antipodal duplicates, are handled like any other.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import torch

FloatArray = NDArray[np.float64]
_Elementwise = TypeVar("_Elementwise", FloatArray, "torch.Tensor")
"""What :func:`rotation_matrix_entries` computes on: numpy arrays or torch tensors."""

_NORM_EPS = 1e-8  # below this norm a "quaternion" carries no direction: reject it
_TINY = 1e-15  # tangent-vector norm treated as zero (the estimate sits on a data point)


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


def validate_quaternions(q: ArrayLike, name: str = "q") -> FloatArray:
    """Check and normalise quaternions.

    Args:
        q: array-like of shape ``(..., 4)``, w-x-y-z.
        name: the argument name used in error messages.

    Returns:
        A new float64 array of the same shape, each quaternion scaled to unit norm.

    Raises:
        ValueError: if the last axis is not of length 4, if any value is NaN or infinite, or if a
            quaternion has (near-)zero norm (< 1e-8). The message names ``name`` and the problem.
    """
    arr = np.array(q, dtype=np.float64, copy=True)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(
            f"{name} must have shape (..., 4) (w, x, y, z quaternions), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr).all(axis=-1))
        raise ValueError(
            f"{name} contains non-finite values (NaN or inf) at index {tuple(bad[0])}; "
            "quaternions must be finite"
        )
    norms = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norms < _NORM_EPS):
        bad = np.argwhere(norms[..., 0] < _NORM_EPS)
        raise ValueError(
            f"{name} has a zero-norm quaternion (norm < {_NORM_EPS:g}) at index "
            f"{tuple(bad[0])}; a rotation needs a non-zero quaternion"
        )
    arr /= norms
    return arr


def validate_quaternion_set(q: ArrayLike, name: str = "q") -> FloatArray:
    """Validate a set of quaternions of shape ``(M, 4)`` with ``M >= 1`` (see ``validate_quaternions``)."""
    arr = validate_quaternions(q, name)
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ValueError(
            f"{name} must be a set of quaternions of shape (M, 4) with M >= 1, got shape {arr.shape}"
        )
    return arr


def validate_weights(weights: ArrayLike | None, m: int, name: str = "weights") -> FloatArray:
    """Return weights of shape ``(m,)``, all finite and >= 0 with a positive sum (ones if None)."""
    if weights is None:
        return np.ones(m)
    w = np.array(weights, dtype=np.float64, copy=True)
    if w.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},) (one per quaternion), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"{name} must be finite and non-negative, got {w}")
    if w.sum() <= 0:
        raise ValueError(f"{name} must have a positive sum, got all zeros")
    return w


# --------------------------------------------------------------------------------------------
# algebra (private versions skip validation; the public ones validate)
# --------------------------------------------------------------------------------------------


# L(q) = sum_c q_c * _LBASIS[c] is the matrix of left multiplication: L(q) @ p == q * p.
_LBASIS = np.array(
    [
        np.eye(4),
        [[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, -1], [0, 0, 1, 0]],
        [[0, 0, -1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, -1, 0, 0]],
        [[0, 0, 0, -1], [0, 0, -1, 0], [0, 1, 0, 0], [1, 0, 0, 0]],
    ],
    dtype=np.float64,
)
_LBASIS_FLAT = _LBASIS.reshape(4, 16)


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    # Two small matmuls (L(a) from the basis, then L(a) b) beat 16 elementwise products in numpy.
    left = (a @ _LBASIS_FLAT).reshape((*a.shape[:-1], 4, 4))
    return (left @ b[..., None])[..., 0]


def _conj(q: FloatArray) -> FloatArray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _left_matrix(q: FloatArray) -> FloatArray:
    """4x4 matrix L(q) with ``L(q) @ p == q * p`` for a single quaternion ``q`` (4,)."""
    return np.tensordot(q, _LBASIS, axes=1)


def _left_operand(q: FloatArray) -> FloatArray:
    """Precompute ``(4, M*4)`` so that ``(p @ out).reshape(K, M, 4)[k, m] == p_k * q_m``.

    Batched products with a fixed right factor then cost one matmul per iteration.
    """
    return np.einsum("cab,mb->cma", _LBASIS, q).reshape(4, -1)


def _exp(v: FloatArray) -> FloatArray:
    """Rotation vectors (..., 3) -> unit quaternions (..., 4) with w >= 0 for angles <= pi."""
    theta = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    half = 0.5 * theta
    # sin(theta/2)/theta: the clamp only matters at theta == 0, where it multiplies v == 0.
    s = np.sin(half) / np.maximum(theta, 1e-300)
    return np.concatenate((np.cos(half), s * v), axis=-1)


def _log(r: FloatArray) -> FloatArray:
    """Unit quaternions (..., 4) -> rotation vectors (..., 3) with angle in [0, pi].

    Uses ``2 atan2(|v|, |w|)`` (stable for tiny angles, unlike arccos) after flipping to w >= 0.
    """
    w = r[..., :1]
    v = r[..., 1:] * np.copysign(1.0, w)
    aw = np.abs(w)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    angle = 2.0 * np.arctan2(n, aw)
    # angle / n -> 2 / |w| as n -> 0; |w| is ~1 there, so the fallback never divides by zero.
    factor = np.divide(angle, n, out=2.0 / np.maximum(aw, 0.5), where=n > _TINY)
    return v * factor


def quat_multiply(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Hamilton product ``a * b`` of w-x-y-z unit quaternions, broadcasting over ``(..., 4)``.

    As rotations, the result applies ``b`` first and then ``a``.
    """
    return _qmul(validate_quaternions(a, "a"), validate_quaternions(b, "b"))


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate (= inverse, for unit quaternions) of w-x-y-z quaternions ``(..., 4)``."""
    return _conj(validate_quaternions(q))


def to_upper_hemisphere(q: ArrayLike) -> FloatArray:
    """Map quaternions ``(..., 4)`` (w-x-y-z) to the representative with ``w >= 0``.

    Ties (``w == 0`` exactly) are broken so that the first non-zero component of (x, y, z) is
    positive, which makes the map a deterministic function of the rotation.
    """
    arr = validate_quaternions(q)
    nonzero = arr != 0.0
    first = np.argmax(nonzero, axis=-1)
    lead = np.take_along_axis(arr, first[..., None], axis=-1)
    return arr * np.where(lead < 0.0, -1.0, 1.0)


def _upper(q: FloatArray) -> FloatArray:
    """Fast hemisphere map for already-validated quaternions (same tie rule as the public one)."""
    nonzero = q != 0.0
    first = np.argmax(nonzero, axis=-1)
    lead = np.take_along_axis(q, first[..., None], axis=-1)
    return q * np.where(lead < 0.0, -1.0, 1.0)


def geodesic_distance(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Rotation angle between w-x-y-z quaternions, in radians, in ``[0, pi]``.

    Antipodal-aware (``q`` and ``-q`` are the same rotation) and broadcasting over the leading
    dimensions of ``q1 (..., 4)`` and ``q2 (..., 4)``. Computed as
    ``2 atan2(|imag(q1^-1 q2)|, |real(q1^-1 q2)|)``, which is accurate for tiny angles.
    """
    a = validate_quaternions(q1, "q1")
    b = validate_quaternions(q2, "q2")
    return _geodesic(a, b)


def _geodesic(a: FloatArray, b: FloatArray) -> FloatArray:
    r = _qmul(_conj(a), b)
    v = r[..., 1:]
    return 2.0 * np.arctan2(np.sqrt(np.einsum("...i,...i->...", v, v)), np.abs(r[..., 0]))


# --------------------------------------------------------------------------------------------
# conversions
# --------------------------------------------------------------------------------------------


def rotation_matrix_entries(
    w: _Elementwise, x: _Elementwise, y: _Elementwise, z: _Elementwise
) -> tuple[_Elementwise, ...]:
    """The nine entries, row by row, of the rotation matrix of the unit quaternion with
    components ``w, x, y, z`` (w-x-y-z order). Plain arithmetic, so numpy arrays and torch
    tensors alike: :func:`quat_to_matrix` and ``policies.extractor.quat_to_matrix_torch``
    stack them."""
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` of w-x-y-z quaternions ``(..., 4)``."""
    arr = validate_quaternions(q)
    w, x, y, z = np.moveaxis(arr, -1, 0)
    m = np.stack(rotation_matrix_entries(w, x, y, z), axis=-1)
    return m.reshape((*arr.shape[:-1], 3, 3))


def matrix_to_quat(matrix: ArrayLike) -> FloatArray:
    """Unit w-x-y-z quaternions ``(..., 4)``, upper hemisphere, of rotation matrices ``(..., 3, 3)``.

    Shepperd's method (pick the largest of trace and diagonal entries), vectorised; a matrix
    that is not exactly orthonormal yields the quaternion of a nearby rotation.

    Raises:
        ValueError: wrong shape or non-finite entries.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("matrix contains non-finite values (NaN or inf)")
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack(
        (
            np.stack(
                (
                    1 + tr,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ),
                axis=-1,
            ),
            np.stack(
                (
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m00 - m11 - m22,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ),
                axis=-1,
            ),
            np.stack(
                (
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m00 + m11 - m22,
                    m[..., 1, 2] + m[..., 2, 1],
                ),
                axis=-1,
            ),
            np.stack(
                (
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m00 - m11 + m22,
                ),
                axis=-1,
            ),
        ),
        axis=-2,
    )
    choice = np.argmax(np.stack((tr, m00, m11, m22), axis=-1), axis=-1)
    q = np.take_along_axis(cand, choice[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return _upper(q)


def axis_angle_to_quat(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Quaternion (w-x-y-z) of a rotation by ``angle`` radians about ``axis``.

    Args:
        axis: ``(..., 3)``, any non-zero length (normalised here).
        angle: ``(...)`` radians, broadcast against the leading dimensions of ``axis``.

    Returns:
        ``(..., 4)`` unit quaternions ``(cos(angle/2), sin(angle/2) * axis)`` (not hemisphere-mapped,
        so that angles beyond pi keep their sign).
    """
    ax = np.asarray(axis, dtype=np.float64)
    ang = np.asarray(angle, dtype=np.float64)
    if ax.ndim == 0 or ax.shape[-1] != 3:
        raise ValueError(f"axis must have shape (..., 3), got {ax.shape}")
    if not (np.all(np.isfinite(ax)) and np.all(np.isfinite(ang))):
        raise ValueError("axis and angle must be finite")
    n = np.linalg.norm(ax, axis=-1, keepdims=True)
    if np.any(n < _NORM_EPS):
        raise ValueError(f"axis must be non-zero (norm >= {_NORM_EPS:g}), got {ax}")
    lead = np.broadcast_shapes(ax.shape[:-1], ang.shape)
    half = 0.5 * ang[..., None]
    w = np.broadcast_to(np.cos(half), (*lead, 1))
    v = np.broadcast_to(np.sin(half) * (ax / n), (*lead, 3))
    return np.concatenate((w, v), axis=-1)


def quat_log(q: ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in [0, pi]) of quaternions ``(..., 4)``."""
    return _log(validate_quaternions(q))


def quat_exp(rotvec: ArrayLike) -> FloatArray:
    """Unit quaternions ``(..., 4)`` (w-x-y-z) of rotation vectors ``(..., 3)`` (radians)."""
    v = np.asarray(rotvec, dtype=np.float64)
    if v.ndim == 0 or v.shape[-1] != 3 or not np.all(np.isfinite(v)):
        raise ValueError(f"rotvec must be finite with shape (..., 3), got shape {v.shape}")
    return _exp(v)


# --------------------------------------------------------------------------------------------
# averaging
# --------------------------------------------------------------------------------------------


def chordal_mean(q: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """Chordal L2 mean (Hartley 2013, Sec. 5.3): dominant eigenvector of ``sum w_i q_i q_i^T``.

    Sign-invariant, closed form; the initialisation of the iterative means. Returns ``(4,)``,
    upper hemisphere.
    """
    arr = validate_quaternion_set(q)
    w = validate_weights(weights, arr.shape[0])
    return _chordal(arr, w)


def _chordal(q: FloatArray, w: FloatArray) -> FloatArray:
    scatter = (q * w[:, None]).T @ q
    _, vecs = np.linalg.eigh(scatter)
    return _upper(vecs[:, -1])


def _weiszfeld(
    q: FloatArray, weights: FloatArray, init: FloatArray, max_iter: int, tol: float
) -> FloatArray:
    """Batched geodesic L1 medians: ``K`` weighted problems on the same ``M`` points at once.

    Args:
        q: ``(M, 4)`` unit quaternions.
        weights: ``(K, M)`` non-negative weights (0 excludes a point from problem k).
        init: ``(K, 4)`` starting estimates.
        max_iter: iteration cap; tol: a problem stops once its tangent step is below ``tol``
            radians (converged problems drop out of the batch).

    Each iteration maps the points into the tangent space at the current estimate (exact log
    map, so the gradient ``-sum_i w_i u_i`` of the geodesic cost is exact) and takes a step
    there (Hartley et al. 2011, Alg. 1). The step is the Weiszfeld step
    ``sum_i (w_i/d_i) v_i / sum_i (w_i/d_i)``, which provably decreases the cost, or, when it is
    better on the tangent-space cost, the Newton step of that cost (Hessian
    ``sum_i (w_i/d_i)(I - u_i u_i^T)``); the Newton candidate only speeds up the linear
    convergence of plain Weiszfeld, the fixed point (zero gradient) is the same. When the
    estimate coincides with a data point the Vardi & Zhang (2000) step is used instead: the
    Weiszfeld step over the other points shrunk by ``max(0, 1 - eta / r)`` (eta = weight at the
    estimate, r = norm of the pull of the others), which keeps identical inputs NaN-free and
    makes a data point that is the true median a fixed point. Those steps only approach a
    median on a data point linearly, so every third iteration, once an estimate is within
    0.01 rad of a data point, the data point nearest to each estimate is tested with the subgradient condition and, when it is the median, returned
    exactly.
    """
    est = init.copy()
    m = q.shape[0]
    operand = _left_operand(q)
    eye = np.eye(3)
    active = np.arange(est.shape[0])
    for it in range(max_iter):
        if active.size == 0:
            break
        full = active.size == est.shape[0]
        cur, w_act = (est, weights) if full else (est[active], weights[active])
        ka = active.size
        rel = (_conj(cur) @ operand).reshape(ka, m, 4)
        v = rel[..., 1:] * np.copysign(1.0, rel[..., :1])
        n = np.sqrt(np.einsum("kmi,kmi->km", v, v))
        angle = 2.0 * np.arctan2(n, np.abs(rel[..., 0]))
        if it % 3 == 2 and (np.where(w_act > 0, angle, np.inf).min() < 1e-2):
            snapped, nearest = _vertex_medians(q, operand, w_act, angle)
            if snapped.any():
                est[active[snapped]] = q[nearest[snapped]]
                keep = ~snapped
                active, cur, w_act = active[keep], cur[keep], w_act[keep]
                rel, v, n, angle = rel[keep], v[keep], n[keep], angle[keep]
                if active.size == 0:
                    break
        coincident = angle <= 1e-12
        if coincident.any():
            coef = np.divide(w_act, n, out=np.zeros_like(n), where=~coincident)
            pull = np.einsum("km,kmi->ki", coef, v)
            denom = np.divide(w_act, angle, out=np.zeros_like(n), where=~coincident).sum(axis=1)
            eta = (w_act * coincident).sum(axis=1)
            r = np.sqrt(np.einsum("ki,ki->k", pull, pull))
            shrink = 1.0 - np.divide(eta, r, out=np.ones_like(r), where=r > 0)
            scale = np.divide(np.maximum(shrink, 0.0), denom, out=np.zeros_like(r), where=denom > 0)
            step = pull * scale[:, None]
        else:
            u = v / n[..., None]
            inv = w_act / angle
            denom = inv.sum(axis=1)
            pull = (w_act[:, None, :] @ u)[:, 0]
            hess = (denom * (1.0 + 1e-9))[:, None, None] * eye - np.matmul(
                (u * inv[..., None]).transpose(0, 2, 1), u
            )
            newton = np.linalg.solve(hess, pull[..., None])[..., 0]
            # Keep the Newton step only where it lowers the tangent-space cost below its value
            # at the current estimate (sum w_i d_i); otherwise take the safe Weiszfeld step.
            diff = u * angle[..., None] - newton[:, None, :]
            cost = (w_act * np.sqrt(np.einsum("kmi,kmi->km", diff, diff))).sum(axis=1)
            better = cost < (w_act * angle).sum(axis=1)
            step = np.where(better[:, None], newton, pull / denom[:, None])
        moved = _qmul(cur, _exp(step))
        if active.size == est.shape[0]:
            est = moved
        else:
            est[active] = moved
        active = active[np.abs(step).max(axis=1) >= tol]
    est /= np.sqrt(np.einsum("ki,ki->k", est, est))[:, None]
    return _upper(est)


def _vertex_medians(
    q: FloatArray, operand: FloatArray, weights: FloatArray, angle: FloatArray
) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
    """``(is_median (K,), j (K,))``: for each problem, whether its member ``j`` nearest to the estimate (``angle (K, M)``, the
    current distances) is the geodesic median: ``|sum_{i not at q_j} w_i u_ji| <= eta_j``, with
    ``u_ji`` the unit tangent at ``q_j`` towards ``q_i`` and ``eta_j`` the weight of the points
    at ``q_j`` (duplicates included)."""
    k, m = weights.shape
    j = np.argmin(np.where(weights > 0, angle, np.inf), axis=1)
    rel = (_conj(q[j]) @ operand).reshape(k, m, 4)
    v = rel[..., 1:] * np.copysign(1.0, rel[..., :1])
    n = np.sqrt(np.einsum("kmi,kmi->km", v, v))
    same = n <= 1e-12
    coef = np.divide(weights, n, out=np.zeros_like(n), where=~same)
    pull = np.einsum("km,kmi->ki", coef, v)
    eta = (weights * same).sum(axis=1)
    return np.sqrt(np.einsum("ki,ki->k", pull, pull)) <= eta * (1.0 + 1e-12), j


def geodesic_median(
    q: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    max_iter: int = 200,
    tol: float = 1e-10,
) -> FloatArray:
    """Geodesic L1 median ``argmin_R sum_i w_i d_geo(q_i, R)`` (seed paper Eq. 11).

    Weiszfeld iterations in the tangent space at the current estimate (Hartley, Aftab & Trumpf,
    CVPR 2011), started at the chordal L2 mean, with the Vardi-Zhang fix for estimates that land
    on a data point.

    Args:
        q: ``(M, 4)`` w-x-y-z quaternions, any signs (``q ~ -q``), any hemisphere.
        weights: optional ``(M,)`` non-negative weights.
        max_iter: iteration cap.
        tol: stop when the tangent step is below this many radians.

    Returns:
        ``(4,)`` unit quaternion, upper hemisphere. One input (or identical inputs) is returned
        exactly, without NaN.
    """
    arr = validate_quaternion_set(q)
    w = validate_weights(weights, arr.shape[0])
    if arr.shape[0] == 1:
        return _upper(arr[0])
    return _weiszfeld(arr, w[None, :], _chordal(arr, w)[None, :], max_iter, tol)[0]


def _karcher(
    q: FloatArray, w: FloatArray, init: FloatArray, max_iter: int, tol: float
) -> FloatArray:
    """Karcher-mean iterations for validated ``q (M, 4)``, weights ``(M,)``, start ``(4,)``."""
    est = init
    wn = w / w.sum()
    operand = _left_operand(q)
    m = q.shape[0]
    for _ in range(max_iter):
        step = wn @ _log((_conj(est) @ operand).reshape(m, 4))
        est = _qmul(est, _exp(step))
        if np.abs(step).max() < tol:
            break
    return _upper(est / np.sqrt(est @ est))


def karcher_mean(
    q: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    max_iter: int = 100,
    tol: float = 1e-12,
) -> FloatArray:
    """Karcher (geodesic L2) mean ``argmin_R sum_i w_i d_geo(q_i, R)^2`` (Hartley 2013, Alg. 1).

    Gradient descent with unit step in the tangent space (the Riemannian Newton step for this
    cost on SO(3) when the data are concentrated), started at the chordal L2 mean.

    Args:
        q: ``(M, 4)`` w-x-y-z quaternions, any signs and hemispheres.
        weights: optional ``(M,)`` non-negative weights.

    Returns:
        ``(4,)`` unit quaternion, upper hemisphere.
    """
    arr = validate_quaternion_set(q)
    w = validate_weights(weights, arr.shape[0])
    if arr.shape[0] == 1:
        return _upper(arr[0])
    return _karcher(arr, w, _chordal(arr, w), max_iter, tol)


def rotation_std(q: ArrayLike, weights: ArrayLike | None = None) -> float:
    """Spread of a rotation set: RMS geodesic angle (radians) to its Karcher mean.

    The seed paper's reliability measure (Sec. 4.5: the variance of the hypotheses predicts the
    pose error). ``q`` is ``(M, 4)`` w-x-y-z; 0.0 for one or identical inputs.
    """
    arr = validate_quaternion_set(q)
    w = validate_weights(weights, arr.shape[0])
    if arr.shape[0] == 1:
        return 0.0
    return _rotation_std(arr, w)


def _rotation_std(q: FloatArray, w: FloatArray) -> float:
    # The RMS angle is stationary at the Karcher mean, so a 1e-9 rad mean is plenty.
    mean = _karcher(q, w, _chordal(q, w), 100, 1e-9)
    d = _geodesic(mean[None, :], q)
    return float(np.sqrt(np.sum(w * d * d) / w.sum()))
