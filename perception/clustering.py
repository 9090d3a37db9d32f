"""Mean-shift clustering of rotation hypotheses (seed paper, Sec. 3.4 "Ambiguous Object Pose").

Quaternions are w-x-y-z, unit norm, ``(M, 4)``; ``q ~ -q``. Distances are rotation angles in
radians (``d = 2 acos |<q_a, q_b>|``), so the flat kernel "within ``bandwidth``" is the
sign-invariant test ``|<q_a, q_b>| >= cos(bandwidth / 2)``.

Algorithm (Comaniciu & Meer 2002, on the quaternion sphere):

1. every hypothesis seeds a mode search;
2. all seeds move at once to the normalised, sign-aligned mean of the hypotheses within the
   bandwidth (flat kernel, as scikit-learn's ``MeanShift`` which the paper used), until no
   neighbourhood changes; one ``(M, M)`` matmul per iteration, no Python loop over points;
3. converged seeds closer than the bandwidth are merged, transitively (connected components),
   so a connected arc of hypotheses becomes one cluster and unconnected groups stay apart, as
   the paper describes; each hypothesis belongs to the cluster its own seed converged into;
4. each cluster centre is the geodesic L1 median (Weiszfeld, Hartley et al. 2011) of its member
   hypotheses: the paper's "Weiszfeld algorithm to merge clusters", which is also the per-mode
   robust rotation of the pose set.

On well-separated modes this gives the same partition as scikit-learn's ``MeanShift`` run on
sign-aligned quaternions with the chordal bandwidth ``2 sin(bandwidth / 4)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .rotations import FloatArray, _upper, _weiszfeld, validate_quaternion_set

# Per-mode medians: 1e-8 rad (~6e-7 deg) is far below any pose accuracy.
_MEDIAN_MAX_ITER = 50
_MEDIAN_TOL_RAD = 1e-8
DEFAULT_BANDWIDTH_RAD = 0.5  # ~29 deg: far below the 90 deg between cube modes


def mean_shift(
    q: ArrayLike,
    bandwidth: float = DEFAULT_BANDWIDTH_RAD,
    *,
    max_iter: int = 300,
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Cluster rotation hypotheses by angular mean shift with Weiszfeld merging.

    Args:
        q: ``(M, 4)`` w-x-y-z quaternions (any signs, any hemisphere).
        bandwidth: flat-kernel radius in radians of rotation angle, in ``(0, pi]``.
        max_iter: cap on mean-shift iterations.

    Returns:
        ``centers (K, 4)``: per-cluster geodesic medians, upper hemisphere, ordered by cluster
        size (descending; ties by the smallest member index), and ``labels (M,)`` int64 in
        ``[0, K)``.
    """
    arr = _upper(validate_quaternion_set(q))
    if not (np.isfinite(bandwidth) and 0.0 < bandwidth <= np.pi):
        raise ValueError(f"bandwidth must be in (0, pi] radians, got {bandwidth!r}")
    return _mean_shift(arr, float(bandwidth), max_iter)


def _mean_shift(
    q: FloatArray, bandwidth: float, max_iter: int
) -> tuple[FloatArray, NDArray[np.int64]]:
    m = q.shape[0]
    cos_half = np.cos(0.5 * bandwidth) - 1e-12  # tolerance keeps points exactly at the rim
    seeds = q.copy()
    mask_prev: NDArray[np.bool_] | None = None
    for _ in range(max_iter):
        dots = seeds @ q.T
        mask = np.abs(dots) >= cos_half
        if mask_prev is not None and np.array_equal(mask, mask_prev):
            break  # same neighbourhoods -> same means: an exact fixed point
        # Sign-align every neighbour to its seed before averaging (q ~ -q).
        shifted = np.where(mask, np.copysign(1.0, dots), 0.0) @ q
        norms = np.sqrt(np.einsum("ij,ij->i", shifted, shifted))
        keep = norms > 1e-12  # antipodally cancelling neighbourhoods keep their seed
        seeds = np.where(keep[:, None], shifted / np.where(keep, norms, 1.0)[:, None], seeds)
        mask_prev = mask
    # Transitive merging of converged seeds within the bandwidth: reachability by squaring.
    adj = (np.abs(seeds @ seeds.T) >= cos_half).astype(np.float64)
    while True:
        grown = ((adj @ adj) > 0).astype(np.float64)
        if np.array_equal(grown, adj):
            break
        adj = grown
    component = np.argmax(adj > 0, axis=1)  # smallest index in each seed's component
    roots, labels = np.unique(component, return_inverse=True)
    counts = np.bincount(labels, minlength=roots.size)
    order = np.lexsort((roots, -counts))
    relabel = np.empty_like(order)
    relabel[order] = np.arange(order.size)
    labels = relabel[labels].astype(np.int64)
    members = (labels[None, :] == np.arange(order.size)[:, None]).astype(np.float64)
    # Start each median at the member seed with the densest neighbourhood (closest to the mode).
    density = mask_prev.sum(axis=1) if mask_prev is not None else np.ones(m)
    start = np.argmax(members * (density[None, :] + 1.0), axis=1)
    centers = _mode_medians(q, members, _upper(seeds[start]))
    return centers, labels


def _mode_medians(q: FloatArray, members: FloatArray, init: FloatArray) -> FloatArray:
    """Geodesic medians of 0/1-weighted member sets ``members (K, M)``, started at ``init``.

    One member: the member itself. Two: every point of the shortest arc between them is a
    median (the cost is constant along it), so the arc's midpoint — the normalised sum of the
    sign-aligned pair — is returned; Weiszfeld would wander along that flat valley to its
    iteration cap. Three or more: batched Weiszfeld.
    """
    sizes = members.sum(axis=1)
    if sizes.min() > 2:
        return _weiszfeld(q, members, init, _MEDIAN_MAX_ITER, _MEDIAN_TOL_RAD)
    centers = np.empty_like(init)
    one = sizes == 1
    centers[one] = q[np.argmax(members[one], axis=1)]
    two = np.flatnonzero(sizes == 2)
    if two.size:
        first = np.argmax(members[two], axis=1)
        second = members.shape[1] - 1 - np.argmax(members[two, ::-1], axis=1)
        a, b = q[first], q[second]
        mid = a + b * np.copysign(1.0, np.einsum("ki,ki->k", a, b))[:, None]
        centers[two] = mid / np.linalg.norm(mid, axis=1, keepdims=True)
    many = sizes > 2
    if many.any():
        centers[many] = _weiszfeld(q, members[many], init[many], _MEDIAN_MAX_ITER, _MEDIAN_TOL_RAD)
    return _upper(centers)
