"""Multi-view fusion of world-frame pose sets: the poses consistent with every look.

A robot that looks at a static object from several viewpoints (``ambigrasp/ActiveGrasp-v0``)
gets one world-frame :class:`~.poseset.PoseSet` per look (``PoseSet.transformed(T_world_cam)``).
Each view is ambiguous in its own way: a cup seen with its handle hidden allows a whole arc of
turns about its axis, a second view from the side allows two poses a half turn apart. The pose
of the object is what every view allows: the product of the views' densities (Bayes with a
uniform prior and views that are independent given the pose), not the intersection of their
modes, which needs a tolerance per mode pair and fails on arcs, which have no modes.

Method (quaternions w-x-y-z, ``q ~ -q``; angles in radians):

1. **Per-view density.** The hypotheses ``q_vi`` of view ``v`` define a kernel mixture on SO(3)
   with a uniform floor, ``p_v(R) = (1 - eps) KDE_v(R) + eps`` in units where the uniform
   (Haar) density is 1. The kernel is ``k(R, q) = exp(-kappa sin^2(d / 2))`` with ``d`` the
   rotation angle between ``R`` and ``q``, i.e. ``exp(kappa (<R, q>^2 - 1))`` on quaternions:
   sign-invariant, one matmul for all pairs, no arccos, and a Gaussian in angle of standard
   deviation ``bandwidth_rad`` for small angles (``kappa = 1 / (2 sin^2(bandwidth / 2))``; the
   kernel is ``exp(-1/2)`` at ``d = bandwidth``). ``KDE_v`` is the mean kernel divided by its
   Haar mass (:func:`kernel_mass`), so each ``p_v`` integrates to 1 and ``eps`` is the
   probability that the view is garbage (a wrong detection): a view that contradicts the
   others multiplies their consensus by ``eps`` instead of by the kernel's far tail, which
   would otherwise annihilate it or pull it towards the outlier.
2. **Candidates** are the union of all views' hypotheses. Their weight is the product density
   ``prod_v p_v(c)`` divided by the density they were drawn from, the views' pooled mixture
   ``sum_v (M_v / N) p_v(c)`` (self-normalised importance sampling): the fused set then
   approximates the product itself, not the product times the proposal, and one view gives
   back exactly its own hypotheses (every weight is 1).
3. Candidates whose weight is below ``min_relative_weight`` times the best one were
   contradicted by some view and are dropped; ``num_hypotheses`` fused hypotheses are drawn
   from the rest by systematic resampling with the fixed offset 1/2 (deterministic, no
   random generator; a candidate with weight ``w`` is drawn ``floor`` or ``ceil`` of ``M w``
   times), kept in candidate order. A weighted-mean refinement of the candidates towards the
   product's modes was left out on purpose: it collapses every mode onto a point, so the
   spread that the confidence reports would say nothing; the per-mode geodesic median of the
   resampled candidates, which come from several views, already is the refined pose.
4. **Analysis**: the seed paper's Algorithm "Pose Inference" (Sec. 3.4) on the fused
   hypotheses in the world frame, the very code of :func:`~.poseset.analyze_hypotheses`
   (``poseset._analyze_rotations``): the PCA test with ``threshold``, mean-shift modes with
   ``mode_bandwidth_rad``, best mode = the heaviest mode (the most fused weight) or the
   ``mode_scorer``'s pick, confidence = RMS angle about the Karcher mean (Sec. 4.5).

Views that contradict each other outright (each allows only poses the others exclude) all
score ``~eps``; none is dropped and the fused set keeps every view's modes: it stays
ambiguous, which is the right signal for a robot that may look once more.

Translations: the object does not move between looks, and every view's translation error lies
mostly along its own viewing ray. Each fused hypothesis keeps the translation (and camera depth,
``depths_m``, of its own view: depths of different views are not comparable) of the candidate
it was drawn from, so the observations still show the per-view scatter; every mode and the
robust translation get the geometric median (Weiszfeld in R^3, rotation invariant; the midpoint
of two views) of the views' robust translations, which ignores one wrong view out of three.

Class: the most common ``class_id`` among the views with a detection wins (ties: the larger
summed score, then the smaller id); views of another class are ignored, as a detector that
names another object saw something else. ``score`` is the mean of the kept views' scores;
the pixel quantities (``box_xyxy``, ``center_px``) are those of the last kept view, the one
the robot looks from in a look-then-act loop.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .ambiguity import DEFAULT_AMBIGUITY_THRESHOLD
from .clustering import DEFAULT_BANDWIDTH_RAD
from .poseset import ModeScorer, PoseSet, _analyze_rotations, _check_analysis_args
from .rotations import FloatArray, _upper, validate_quaternion_set

DEFAULT_FUSION_BANDWIDTH_RAD = math.radians(12.0)
"""Kernel width of the per-view densities (Gaussian std in angle): wider than a trained
estimator's spread on an unambiguous view (~5 deg), and than half the 12 deg spacing of 30
hypotheses spread round a full turn, so arcs are smooth rather than beaded; far below the
90 deg between the modes of a 4-fold symmetric object."""
DEFAULT_FLOOR = 0.01
"""``eps``: the probability that a view is garbage. One contradicting view multiplies a pose's
weight by ``~eps / p_v``: ``~2e-5`` for a view with 30 hypotheses on one mode, ``~1e-4`` on an
arc; the consensus of the others then wins by that factor instead of vanishing."""
DEFAULT_MIN_RELATIVE_WEIGHT = 1e-3
"""Candidates below this fraction of the best candidate's weight are dropped (contradicted)."""

_WEISZFELD_ITERS = 100
_WEISZFELD_TOL_M = 1e-6  # a micrometre: far below any translation accuracy


def _kappa(bandwidth_rad: float) -> float:
    return 1.0 / (2.0 * math.sin(0.5 * bandwidth_rad) ** 2)


@functools.lru_cache(maxsize=64)
def kernel_mass(bandwidth_rad: float) -> float:
    """Haar mean of the fusion kernel ``exp(-kappa sin^2(d / 2))`` over SO(3).

    The rotation angle ``d`` of a uniform rotation has density ``(1 - cos d) / pi`` on
    ``[0, pi]``; with ``d = 2 phi`` the mean is ``(4 / pi) int_0^{pi/2} exp(-kappa sin^2 phi)
    sin^2 phi dphi``. The integrand is smooth, even about both ends and pi-periodic, so the
    trapezoidal rule converges exponentially; the node count grows with ``sqrt(kappa)``, the
    inverse width of the peak. 1.0 for ``kappa -> 0``; ``~ kappa^-3/2 / sqrt(pi)`` for large
    ``kappa``.
    """
    if not (math.isfinite(bandwidth_rad) and 0.0 < bandwidth_rad <= math.pi):
        raise ValueError(f"bandwidth_rad must be in (0, pi] radians, got {bandwidth_rad!r}")
    kappa = _kappa(bandwidth_rad)
    n = 257 + int(32.0 * math.sqrt(kappa))
    phi = np.linspace(0.0, 0.5 * math.pi, n)
    s2 = np.sin(phi) ** 2
    f = np.exp(-kappa * s2) * s2
    h = phi[1] - phi[0]
    return float((4.0 / math.pi) * h * (f.sum() - 0.5 * (f[0] + f[-1])))


def _check_density_args(bandwidth_rad: float, floor: float) -> None:
    if not (np.isfinite(bandwidth_rad) and 0.0 < bandwidth_rad <= np.pi):
        raise ValueError(f"bandwidth_rad must be in (0, pi] radians, got {bandwidth_rad!r}")
    if not (np.isfinite(floor) and 0.0 < floor < 1.0):
        raise ValueError(f"floor must be in (0, 1) (a probability of garbage), got {floor!r}")


def _view_densities(
    hyps: FloatArray, sizes: Sequence[int], candidates: FloatArray, bandwidth: float, floor: float
) -> FloatArray:
    """``(N, V)`` densities ``p_v(c)`` (Haar units) of the views whose hypotheses are stacked
    in ``hyps (H, 4)`` in blocks of ``sizes``, at ``candidates (N, 4)``."""
    dots = candidates @ hyps.T
    ker = np.exp(_kappa(bandwidth) * (dots * dots - 1.0))
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    kde = np.add.reduceat(ker, starts, axis=1) / (np.asarray(sizes) * kernel_mass(bandwidth))
    return (1.0 - floor) * kde + floor


def _stack_views(view_quats: Sequence[ArrayLike]) -> tuple[FloatArray, list[int]]:
    if isinstance(view_quats, np.ndarray) or len(view_quats) == 0:
        raise ValueError(
            "view_quats must be a non-empty sequence of (M_v, 4) quaternion arrays, one per view"
        )
    views = [validate_quaternion_set(v, f"view_quats[{i}]") for i, v in enumerate(view_quats)]
    return np.concatenate(views), [v.shape[0] for v in views]


def fused_log_density(
    view_quats: Sequence[ArrayLike],
    candidates: ArrayLike,
    *,
    bandwidth_rad: float = DEFAULT_FUSION_BANDWIDTH_RAD,
    floor: float = DEFAULT_FLOOR,
) -> FloatArray:
    """``(N,)`` log of the fused density ``prod_v p_v(c)`` at each candidate rotation.

    Args:
        view_quats: per view, ``(M_v, 4)`` w-x-y-z hypotheses (any signs), all in one frame.
        candidates: ``(N, 4)`` w-x-y-z rotations, same frame (any signs).
        bandwidth_rad: kernel width (Gaussian std in angle), in (0, pi].
        floor: ``eps`` of ``p_v = (1 - eps) KDE_v + eps``, in (0, 1).

    Each ``p_v`` is a density on SO(3) in units where the uniform density is 1 (it integrates
    to 1 under the Haar measure), so the result of one view is its log density.
    """
    _check_density_args(bandwidth_rad, floor)
    hyps, sizes = _stack_views(view_quats)
    cand = validate_quaternion_set(candidates, "candidates")
    dens = _view_densities(hyps, sizes, cand, float(bandwidth_rad), float(floor))
    return np.log(dens).sum(axis=1)


def fused_log_weights(
    view_quats: Sequence[ArrayLike],
    candidates: ArrayLike,
    *,
    bandwidth_rad: float = DEFAULT_FUSION_BANDWIDTH_RAD,
    floor: float = DEFAULT_FLOOR,
    importance: bool = True,
) -> FloatArray:
    """``(N,)`` normalised log-weights (``logsumexp == 0``) of candidate rotations.

    ``importance=True`` (for candidates that are the union of the views' hypotheses, as
    :func:`fuse_pose_sets` uses them): the fused density divided by the pooled density
    ``sum_v (M_v / N_all) p_v`` the candidates were drawn from. ``False`` (for candidates from
    elsewhere, e.g. a grid): the fused density alone. Arguments as :func:`fused_log_density`.
    """
    _check_density_args(bandwidth_rad, floor)
    hyps, sizes = _stack_views(view_quats)
    cand = validate_quaternion_set(candidates, "candidates")
    dens = _view_densities(hyps, sizes, cand, float(bandwidth_rad), float(floor))
    return _normalised_log_weights(dens, sizes, importance)


def _normalised_log_weights(dens: FloatArray, sizes: Sequence[int], importance: bool) -> FloatArray:
    logw = np.log(dens).sum(axis=1)
    if importance:
        share = np.asarray(sizes, dtype=np.float64) / float(sum(sizes))
        logw = logw - np.log(dens @ share)
    top = logw.max()
    return logw - (top + np.log(np.exp(logw - top).sum()))


def _geometric_median(points: FloatArray) -> FloatArray:
    """Geometric median of ``points (V, 3)``: a data point when it passes the vertex test
    (the unit vectors to the others sum to length <= 1), else Weiszfeld from the mean."""
    if points.shape[0] < 3:
        return points.mean(axis=0)  # one point, or every point between two: the midpoint
    diff = points[None, :, :] - points[:, None, :]  # [j, i] = p_i - p_j
    dist = np.sqrt(np.einsum("jik,jik->ji", diff, diff))
    unit = np.divide(diff, dist[..., None], out=np.zeros_like(diff), where=dist[..., None] > 0)
    pull = unit.sum(axis=1)
    at_vertex = np.einsum("jk,jk->j", pull, pull) <= 1.0
    if at_vertex.any():
        return points[int(np.argmax(at_vertex))].copy()
    est = points.mean(axis=0)
    for _ in range(_WEISZFELD_ITERS):
        off = points - est
        inv = 1.0 / np.maximum(np.sqrt(np.einsum("ik,ik->i", off, off)), 1e-12)
        new = (inv @ points) / inv.sum()
        step = new - est
        est = new
        if step @ step < _WEISZFELD_TOL_M**2:
            break
    return est


def _majority_class(views: list[PoseSet]) -> int:
    counts = Counter(v.class_id for v in views)
    score: dict[int, float] = {}
    for v in views:
        score[v.class_id] = score.get(v.class_id, 0.0) + v.score
    return min(counts, key=lambda c: (-counts[c], -score[c], c))


def _check_views(pose_sets: Sequence[PoseSet | None]) -> list[PoseSet]:
    if isinstance(pose_sets, PoseSet) or not isinstance(pose_sets, Sequence):
        raise ValueError(
            f"pose_sets must be a sequence of PoseSet or None (one per view), got "
            f"{type(pose_sets).__name__}"
        )
    if len(pose_sets) == 0:
        raise ValueError("pose_sets is empty; pass one PoseSet (or None) per view")
    views = []
    for i, ps in enumerate(pose_sets):
        if ps is None:
            continue
        if not isinstance(ps, PoseSet):
            raise ValueError(
                f"pose_sets[{i}] is a {type(ps).__name__}; allowed: PoseSet or None (no detection)"
            )
        if ps.frame != "world":
            raise ValueError(
                f"pose_sets[{i}].frame={ps.frame!r}; allowed: 'world' (bring each view into "
                "the world with PoseSet.transformed(T_world_cam))"
            )
        views.append(ps)
    return views


def fuse_pose_sets(
    pose_sets: Sequence[PoseSet | None],
    *,
    num_hypotheses: int | None = None,
    bandwidth_rad: float = DEFAULT_FUSION_BANDWIDTH_RAD,
    floor: float = DEFAULT_FLOOR,
    threshold: float = DEFAULT_AMBIGUITY_THRESHOLD,
    mode_bandwidth_rad: float = DEFAULT_BANDWIDTH_RAD,
    min_relative_weight: float = DEFAULT_MIN_RELATIVE_WEIGHT,
    mode_scorer: ModeScorer | None = None,
    cluster_unambiguous: bool = False,
) -> PoseSet | None:
    """Fuse the world-frame pose sets of several views of one static object (module docstring).

    Args:
        pose_sets: one world-frame ``PoseSet`` per view (``frame == "world"``), ``None`` for a
            view without detection (skipped).
        num_hypotheses: M of the fused set; default the largest M of the kept views.
        bandwidth_rad: kernel width of the per-view densities, (0, pi] radians.
        floor: uniform floor ``eps`` of each view's density, in (0, 1).
        threshold: PCA ambiguity threshold on the normalised ``sigma_2`` (the checkpoint's
            calibrated one), in [0, 1/sqrt(2)].
        mode_bandwidth_rad: mean-shift bandwidth of the fused modes, (0, pi] radians.
        min_relative_weight: candidates below this fraction of the best weight are dropped,
            in [0, 1).
        mode_scorer: optional ``(modes (K, 4), mode_translations_m (K, 3)) -> (K,)`` scores in
            the world frame, highest wins; default: the heaviest mode.
        cluster_unambiguous: as in ``analyze_hypotheses`` (the checkpoint's setting).

    Returns:
        A world-frame ``PoseSet`` of ``num_hypotheses`` hypotheses, or ``None`` when no view has
        a detection.

    Raises:
        ValueError: an empty sequence, an item that is neither ``PoseSet`` nor ``None``, a set
            not in the world frame, or a setting out of its range (each message names it).
    """
    views = _check_views(pose_sets)
    if num_hypotheses is not None and (
        isinstance(num_hypotheses, bool)
        or not isinstance(num_hypotheses, (int, np.integer))
        or num_hypotheses < 1
    ):
        raise ValueError(f"num_hypotheses={num_hypotheses!r}; allowed: an int >= 1 or None")
    _check_density_args(bandwidth_rad, floor)
    if not (np.isfinite(mode_bandwidth_rad) and 0.0 < mode_bandwidth_rad <= np.pi):
        raise ValueError(f"mode_bandwidth_rad={mode_bandwidth_rad!r}; allowed: (0, pi] radians")
    if not (np.isfinite(min_relative_weight) and 0.0 <= min_relative_weight < 1.0):
        raise ValueError(f"min_relative_weight={min_relative_weight!r}; allowed: [0, 1)")
    _check_analysis_args(threshold, mode_bandwidth_rad)
    if not views:
        return None
    class_id = _majority_class(views)
    views = [v for v in views if v.class_id == class_id]
    m_out = max(v.num_hypotheses for v in views) if num_hypotheses is None else int(num_hypotheses)

    sizes = [v.num_hypotheses for v in views]
    cand = np.concatenate([v.hypotheses for v in views])
    dens = _view_densities(cand, sizes, cand, float(bandwidth_rad), float(floor))
    logw = _normalised_log_weights(dens, sizes, importance=True)
    w = np.exp(logw - logw.max())
    if min_relative_weight > 0.0:
        w[w < min_relative_weight] = 0.0
    cdf = np.cumsum(w / w.sum())
    cdf[-1] = 1.0
    picks = np.searchsorted(cdf, (np.arange(m_out) + 0.5) / m_out, side="right")
    picks = np.minimum(picks, cand.shape[0] - 1)

    q = _upper(cand[picks])
    translations = np.concatenate([v.translations_m for v in views])[picks]
    depths = np.concatenate([v.depths_m for v in views])[picks]
    t_obj = _geometric_median(np.stack([v.translation_m for v in views]))

    def same_translation(labels: np.ndarray, counts: np.ndarray) -> FloatArray:
        # The object did not move: every mode is at the views' robust translation.
        return np.repeat(t_obj[None, :], counts.size, axis=0)

    res = _analyze_rotations(
        q,
        same_translation,
        threshold=threshold,
        bandwidth=mode_bandwidth_rad,
        mode_scorer=mode_scorer,
        cluster_unambiguous=cluster_unambiguous,
    )
    last = views[-1]
    return PoseSet(
        hypotheses=q,
        depths_m=depths,
        translations_m=translations,
        translation_m=t_obj,
        class_id=class_id,
        score=float(np.mean([v.score for v in views])),
        box_xyxy=last.box_xyxy,
        center_px=last.center_px,
        frame="world",
        **res._asdict(),
    )


__all__ = [
    "DEFAULT_FLOOR",
    "DEFAULT_FUSION_BANDWIDTH_RAD",
    "DEFAULT_MIN_RELATIVE_WEIGHT",
    "fuse_pose_sets",
    "fused_log_density",
    "fused_log_weights",
    "kernel_mass",
]
