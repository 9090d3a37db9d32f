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

import numpy as np
from numpy.typing import ArrayLike

from .rotations import FloatArray, _conj, _qmul, _upper, validate_quaternion_set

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


def ambiguity_axis(q: ArrayLike) -> FloatArray:
    """Unit axis ``(3,)`` about which the hypotheses ``q (M, 4)`` differ.

    Expressed in the frame the quaternions are expressed in: if ``q_i = r(theta_i, s) * q_0``
    (left multiplication, any angles ``theta_i``: a continuous arc, or discrete modes such as two
    poses 180 deg apart), the result is ``+-s``. The sign is fixed so that the largest component
    is positive.

    Method (the seed paper's Sec. 3.4 formulation made precise): take the reference ``q_ref``
    = the dominant eigenvector of the scatter matrix (the chordal mean; for such a family every
    point of this eigen-plane lies on the great circle ``{r(theta, s) q_0}``); the relative
    rotations ``r_i = q_i * q_ref^-1`` are then all rotations about ``s``, so their imaginary
    parts ``v_i = sin(alpha_i / 2) s`` are parallel to ``s``. ``s`` is the dominant eigenvector of
    ``sum_i v_i v_i^T`` (a sign-invariant SVD of the stacked ``v_i``), i.e. the ``s`` that
    minimises ``sum_i |v_i x s|^2``. The paper instead stacks the *absolute* rotation axes
    ``a_i`` and solves ``min ||A^T s||_2`` (``s`` orthogonal to every ``a_i``); that holds only
    for its camera-orbit scenario, whereas the relative rotations make the statement exact for
    any ``q_0``. For noisy or unambiguous sets this returns the main direction of spread; with
    no spread at all (identical hypotheses) it returns ``(0, 0, 1)``.
    """
    arr = validate_quaternion_set(q)
    _, vecs = scatter_eigh(arr)
    return axis_from_reference(arr, vecs[:, 0])


def axis_from_reference(q: FloatArray, ref: FloatArray) -> FloatArray:
    """The ``ambiguity_axis`` computation for validated ``q (M, 4)`` and reference ``ref (4,)``."""
    rel = _qmul(q, _conj(ref)[None, :])
    v = rel[:, 1:]
    scatter = v.T @ v
    if np.trace(scatter) <= 1e-24:
        return _DEGENERATE_AXIS.copy()
    _, vecs = np.linalg.eigh(scatter)
    axis = vecs[:, -1]
    return axis * np.copysign(1.0, axis[np.argmax(np.abs(axis))])


def upper_hemisphere_set(q: ArrayLike) -> FloatArray:
    """Validated ``(M, 4)`` hypothesis set mapped to ``w >= 0`` (the paper's first step, Sec. 3.4)."""
    return _upper(validate_quaternion_set(q))


HALF_TURN_RAD = np.deg2rad(150.0)
"""``equivalence_axis``: relative rotations at least this large count as half turns (flips)."""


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
    poses = np.concatenate([ref, eq])
    i, j = np.triu_indices(len(poses), k=1)
    rel = _qmul(poses[j], _conj(poses[i]))
    v = rel[:, 1:]
    norm = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(norm, np.abs(rel[:, 0]))
    keep = norm > 1e-9
    if not keep.any():
        return _DEGENERATE_AXIS.copy()
    turns = keep & (angle < HALF_TURN_RAD)
    if turns.any():
        keep = turns
    a = v[keep] / norm[keep, None]
    _, vecs = np.linalg.eigh(a.T @ a)
    axis = vecs[:, -1]
    return axis * np.copysign(1.0, axis[np.argmax(np.abs(axis))])
