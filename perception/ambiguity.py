"""Ambiguity detection and the ambiguity axis (seed paper, Sec. 3.4).

Quaternions are w-x-y-z, unit norm, shape ``(M, 4)``; ``q`` and ``-q`` are the same rotation.

Normalisation of the singular values (the paper's 0.8 threshold only means something under a
stated one; ours is this): ``singular_values(q)`` are the singular values of the data matrix
``Q / sqrt(M)`` (rows = unit quaternions, *not* mean-centred), i.e. the square roots of the
eigenvalues of the sign-invariant scatter matrix ``S = (1/M) sum_i q_i q_i^T``. Hence

- ``sum_k sigma_k^2 = trace S = 1`` for any set, independent of M;
- they are invariant to flipping the sign of any quaternion, so a tight cluster straddling the
  ``w = 0`` hemisphere boundary has ``sigma = (1, ~0, ~0, ~0)`` like any other tight cluster
  (mean-centred PCA of hemisphere-mapped quaternions would call it hugely ambiguous);
- they are invariant to rotating every hypothesis (left or right multiplication is an orthogonal
  map of R^4);
- ``sigma_2`` is the RMS component of the hypotheses orthogonal to the dominant direction
  (the chordal mean): for a cluster with per-axis rotation spread ``s`` radians,
  ``sigma_2 ~ sin(s / 2)``; two equally weighted modes 180 deg apart give ``sigma = (1/sqrt 2,
  1/sqrt 2, 0, 0)``; a uniform arc of total rotation angle ``Phi`` about one axis gives
  ``sigma_2^2 = 1/2 - sin(Phi/2) / Phi`` (0.22 for 90 deg, 0.43 for 180 deg, 0.71 for 360 deg).

Default threshold: ``DEFAULT_AMBIGUITY_THRESHOLD = 0.2`` on ``sigma_2``, i.e. a spread
orthogonal to the main direction equivalent to ~23 deg of rotation (``2 asin 0.2``), or a
uniform arc of ~85 deg. Hypotheses of a trained estimator on an unambiguous view sit well below
that (a 5 deg spread gives ~0.04); the value is re-calibrated on labelled renders by the
estimator's training and stored in its checkpoint config, so it is always a parameter.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .rotations import _LBASIS_FLAT, FloatArray, _conj, _upper, validate_quaternion_set

DEFAULT_AMBIGUITY_THRESHOLD = 0.2  # on sigma_2; see the module docstring for its meaning

_DEGENERATE_AXIS = np.array([0.0, 0.0, 1.0])  # returned when the set has no spread at all


def scatter_eigh(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigen-decomposition of ``S = (1/M) sum q_i q_i^T`` for validated ``q (M, 4)``.

    Returns eigenvalues ``(4,)`` in **descending** order (clipped at 0) and the matching
    eigenvectors as the columns of a ``(4, 4)`` matrix.
    """
    scatter = (q.T @ q) / q.shape[0]
    vals, vecs = np.linalg.eigh(scatter)
    return np.maximum(vals[::-1], 0.0), vecs[:, ::-1]


def singular_values(q: ArrayLike) -> FloatArray:
    """Normalised singular values ``(4,)`` (descending) of a hypothesis set ``q (M, 4)``.

    ``sigma_k = sqrt(lambda_k(S))`` with ``S = (1/M) sum q_i q_i^T``; ``sum sigma_k^2 = 1``.
    Sign-flip, hemisphere and rotation invariant; see the module docstring.
    """
    arr = validate_quaternion_set(q)
    vals, _ = scatter_eigh(arr)
    return np.sqrt(vals)


def is_ambiguous(q: ArrayLike, threshold: float = DEFAULT_AMBIGUITY_THRESHOLD) -> bool:
    """Whether the hypotheses ``q (M, 4)`` disagree: ``sigma_2 > threshold`` (seed paper Sec. 3.4).

    ``threshold`` is on the normalised ``sigma_2`` of ``singular_values`` and must lie in
    ``[0, 1/sqrt 2]`` (``sigma_2`` can never exceed ``1/sqrt 2``).
    """
    if not (np.isfinite(threshold) and 0.0 <= threshold <= np.sqrt(0.5)):
        raise ValueError(
            f"threshold must be in [0, 1/sqrt(2) ~ 0.707] (it is compared to the normalised "
            f"sigma_2), got {threshold!r}"
        )
    return bool(singular_values(q)[1] > threshold)


HALF_TURN_RAD = np.deg2rad(150.0)
"""``ambiguity_axis`` and ``equivalence_axis``: relative rotations at least this large count as
half turns (flips)."""

ARC_MIN_RAD = np.deg2rad(20.0)
"""``ambiguity_axis``: turns between hypotheses must spread at least this much about one axis
(the median turn pair's ``sin^2(angle / 2)`` along it at least ``sin^2(10 deg)``) to count as
an arc; below it they are estimation noise, and the half turns carry the ambiguity (two-fold
sets). The median, not the mean: one hypothesis off both modes of a two-fold set makes M - 1
large turns about its own, arbitrary, direction, which outweighed the many small ones in the
mean (part_two_sym's axis error 24.9 -> 12.1 deg on one checkpoint's validation views)."""


def ambiguity_axis(q: ArrayLike) -> FloatArray:
    """Unit axis ``(3,)`` about which the hypotheses ``q (M, 4)`` differ.

    Expressed in the frame the quaternions are expressed in: if ``q_i = r(theta_i, s) * q_0``
    (left multiplication, any angles ``theta_i``: a continuous arc, or discrete modes such as two
    poses 180 deg apart), the result is ``+-s``, also when the object may in addition be turned
    end over end (a plain cylinder: a second arc ``r(theta, s) f q_0`` with ``f`` a half turn
    about an axis orthogonal to ``s``). The sign is fixed so that the largest component is
    positive; with no spread at all (identical hypotheses, or ``M = 1``) it returns
    ``(0, 0, 1)``.

    Method (the seed paper's Sec. 3.4 formulation made precise): any two hypotheses differ by a
    relative rotation ``r_ij = q_j q_i^-1`` whose imaginary part is ``v_ij = sin(alpha_ij / 2)
    a_ij``. Within an arc about ``s`` every ``a_ij`` is ``s``; between the arc and its flipped
    copy ``r_ij`` is a half turn about an axis orthogonal to ``s``. So the pairs are split at
    :data:`HALF_TURN_RAD`: if the turns (smaller relative rotations) spread along one direction
    by at least :data:`ARC_MIN_RAD` (the dominant eigenvector of the mean ``v v^T`` over turns,
    and the median turn's ``(v . axis)^2`` along it), that direction is the axis (``v``
    unnormalised, so that pairs of near-identical hypotheses, whose axes are noise, weigh
    ``sin^2`` of their small angle); otherwise the ambiguity is a set of
    half turns (two modes 180 deg apart) and the axis is the dominant direction of their unit
    axes. The paper instead stacks the *absolute* rotation axes and solves ``min ||A^T s||``,
    which holds only for its camera-orbit scenario. Measuring relative to one reference (the
    scatter's dominant eigenvector) is exact for one arc but fails on the flipped pair: its
    two arcs span orthogonal planes of R^4, the scatter is isotropic, the reference arbitrary
    and the flips' axes dominate (57.6 deg mean axis error on the shipped ``multi``'s cylinder
    test views, 3.4 deg with the pairs).
    """
    return axis_from_pairs(validate_quaternion_set(q))


@functools.cache
def _upper_pairs(m: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    return np.triu_indices(m, k=1)


def _pairwise_relative(poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Imaginary parts ``(P, 3)`` and angles ``(P,)`` of ``q_j q_i^-1`` over pairs ``i < j``."""
    # Every product at once: (q_j * conj(q_i))_a = sum_b L(q_j)_ab conj(q_i)_b.
    left = (poses @ _LBASIS_FLAT).reshape(len(poses), 4, 4)
    i, j = _upper_pairs(len(poses))
    rel = np.einsum("jab,ib->jia", left, _conj(poses))[j, i]
    v = rel[:, 1:]
    angle = 2.0 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(rel[:, 0]))
    return v, angle


def _dominant_axis(scatter: FloatArray) -> FloatArray:
    """Dominant eigenvector of a ``(3, 3)`` scatter, largest component positive."""
    _, vecs = np.linalg.eigh(scatter)
    axis = vecs[:, -1]
    return axis * np.copysign(1.0, axis[np.argmax(np.abs(axis))])


def axis_from_pairs(q: FloatArray) -> FloatArray:
    """The ``ambiguity_axis`` computation for a validated ``q (M, 4)``."""
    if q.shape[0] < 2:
        return _DEGENERATE_AXIS.copy()
    v, angle = _pairwise_relative(q)
    turns = angle < HALF_TURN_RAD
    halves = ~turns & (angle > 0.0)
    if turns.any():
        scatter = v[turns].T @ v[turns] / int(turns.sum())
        _, vecs = np.linalg.eigh(scatter)
        axis = vecs[:, -1]
        along = float(np.median((v[turns] @ axis) ** 2))
        if along >= np.sin(ARC_MIN_RAD / 2.0) ** 2 or not halves.any():
            if np.trace(scatter) <= 1e-24:
                return _DEGENERATE_AXIS.copy()
            return axis * np.copysign(1.0, axis[np.argmax(np.abs(axis))])
    a = v[halves] / np.linalg.norm(v[halves], axis=1, keepdims=True)
    return _dominant_axis(a.T @ a)


def upper_hemisphere_set(q: ArrayLike) -> FloatArray:
    """Validated ``(M, 4)`` hypothesis set mapped to ``w >= 0`` (the paper's first step, Sec. 3.4)."""
    return _upper(validate_quaternion_set(q))


def equivalence_axis(reference: ArrayLike, equivalents: ArrayLike) -> FloatArray:
    """Unit ambiguity axis ``(3,)`` from poses that give the same image as ``reference``.

    ``reference (4,)`` is the chosen pose and ``equivalents (E, 4)`` the poses found to look
    the same (the render-equivalence test's modes). Any two of these poses differ by a
    symmetry of the view, ``q_j = r_ij * q_i``: for a continuous symmetry about an axis ``s``
    (in the quaternions' frame) ``r_ij`` is a turn about ``s`` or, for an object that may also
    be turned end over end (a cylinder), a half turn about an axis orthogonal to ``s``; for a
    two-fold symmetry it is the half turn about ``s`` itself. So the axes of all pairwise
    ``r_ij`` are collected (two flips about different axes compose to a turn about ``s``);
    when some of them are turns smaller than :data:`HALF_TURN_RAD` only those are kept,
    otherwise the half turns are. The result is the dominant eigenvector of ``sum a a^T`` over
    the kept *unit* axes ``a`` (a small turn weighs as much as a flip), its sign fixed so that
    the largest component is positive; ``(0, 0, 1)`` when every pose equals the reference.
    """
    ref = validate_quaternion_set(np.reshape(reference, (1, 4)), "reference")
    eq = validate_quaternion_set(equivalents, "equivalents")
    v, angle = _pairwise_relative(np.concatenate([ref, eq]))
    norm = np.linalg.norm(v, axis=1)
    keep = norm > 1e-9
    if not keep.any():
        return _DEGENERATE_AXIS.copy()
    turns = keep & (angle < HALF_TURN_RAD)
    if turns.any():
        keep = turns
    a = v[keep] / norm[keep, None]
    return _dominant_axis(a.T @ a)
