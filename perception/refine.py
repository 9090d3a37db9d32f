"""Local refinement of a chosen pose by render-and-compare (ours; the seed paper stops at the
mode check).

The mode check picks a mode whose rotation is the median of its members and whose depth is
their median: a few degrees and millimetres off, which the VSS of compact objects does not
forgive (a 3 mm error on a 5 cm cube costs ~10% of mask IoU). :func:`refine_pose` improves
the pose by a coordinate pattern search on a caller-supplied score, typically the photometric
agreement of the camera image with a render of the scene at the candidate pose
(:func:`~.verify.appearance_agreement`); the envs and the evaluation supply the renders.

Parametrisation: ``x = (dx, dy, dz, wx, wy, wz)``, the pose ``q = exp(w) * q0`` (a rotation
vector left-multiplied, i.e. in the frame the pose is expressed in, the camera frame for
Algorithm 1) and ``t = t0 + (dx, dy, dz)``. The search (Hooke-Jeeves) tries +-step on each
coordinate in turn, keeps every improvement, then repeats the sweep's net move while that
improves; it sweeps until a sweep improves nothing (at most ``max_sweeps``), then moves to the
next, finer step of the schedule. Deterministic; no gradient needed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .rotations import FloatArray, _qmul, _upper, quat_exp, validate_quaternions

__all__ = ["DEFAULT_SCHEDULE", "REFINE_MARGIN_PX", "RefinedPose", "pattern_search", "refine_pose"]

DEFAULT_SCHEDULE: tuple[tuple[float, float, float, float], ...] = (
    (0.004, 0.004, 0.012, math.radians(4.0)),
    (0.0015, 0.0015, 0.004, math.radians(1.5)),
    (0.0005, 0.0005, 0.0015, math.radians(0.5)),
)
"""Steps per stage: (x, y, z) translation in metres (z, along the optical axis, is the least
well seen) and one rotation step in radians for all three axes. ~90 score evaluations on
median for the shipped estimator's test views."""


REFINE_MARGIN_PX = 8
"""Pixels added around the starting silhouette's box to make the region the renders are
compared on (``verify.box_region``), so that a pose that should move or grow is compared
where it goes."""


class RefinedPose(NamedTuple):
    """Result of :func:`refine_pose`."""

    rotation: FloatArray
    """(4,) unit quaternion w-x-y-z, upper hemisphere."""
    translation_m: FloatArray
    """(3,) translation."""
    score: float
    """Score at the refined pose (never below the score at the start)."""
    start_score: float
    """Score at the initial pose."""
    evaluations: int
    """Calls of the score function."""


def pattern_search(
    score: Callable[[FloatArray], float],
    x0: ArrayLike,
    steps: Sequence[ArrayLike],
    max_sweeps: int = 3,
) -> tuple[FloatArray, float, int]:
    """Maximise ``score`` from ``x0`` by coordinate pattern search.

    Args:
        score: ``x (D,) -> float``, higher is better; must be finite.
        x0: ``(D,)`` start.
        steps: per stage a ``(D,)`` vector of positive steps (coarse to fine).
        max_sweeps: sweeps over the D coordinates per stage at most (a stage ends early when
            a sweep improves nothing).

    Returns:
        ``(x, best_score, evaluations)``.
    """
    x = np.array(x0, dtype=np.float64)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be a finite 1-D vector, got {x0!r}")
    if not isinstance(max_sweeps, int) or max_sweeps < 1:
        raise ValueError(f"max_sweeps={max_sweeps!r}; allowed: an int >= 1")
    stages = [np.asarray(s, dtype=np.float64) for s in steps]
    for s in stages:
        if s.shape != x.shape or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"every step must be {x.shape} positive finite values, got {s!r}")

    def evaluate(c: FloatArray) -> float:
        v = float(score(c))
        if not math.isfinite(v):
            raise ValueError(f"score returned {v!r} at {c}; allowed: finite values")
        return v

    best, n = evaluate(x), 1
    for step in stages:
        for _ in range(max_sweeps):
            before = x
            for d in range(x.shape[0]):
                for sign in (-1.0, 1.0):
                    c = x.copy()
                    c[d] += sign * step[d]
                    v = evaluate(c)
                    n += 1
                    if v > best:
                        best, x = v, c
            if x is before:
                break
            # Hooke-Jeeves pattern move: keep going the way the sweep went while that helps
            # (coupled coordinates, e.g. a turn that needs a shift, move along the diagonal).
            move = x - before
            while True:
                c = x + move
                v = evaluate(c)
                n += 1
                if v <= best:
                    break
                best, x = v, c
    return x, best, n


def refine_pose(
    score_pose: Callable[[FloatArray, FloatArray], float],
    rotation: ArrayLike,
    translation_m: ArrayLike,
    schedule: Sequence[tuple[float, float, float, float]] = DEFAULT_SCHEDULE,
    max_sweeps: int = 3,
) -> RefinedPose:
    """Refine a pose by :func:`pattern_search` on ``score_pose(q (4,), t (3,)) -> float``.

    Args:
        score_pose: agreement of the observation with the pose, higher is better.
        rotation: ``(4,)`` start rotation (w-x-y-z).
        translation_m: ``(3,)`` start translation.
        schedule: per stage ``(step_x_m, step_y_m, step_z_m, step_rot_rad)``; see
            :data:`DEFAULT_SCHEDULE`.
        max_sweeps: see :func:`pattern_search`.
    """
    q0 = validate_quaternions(np.reshape(rotation, (4,)), "rotation")
    t0 = np.array(translation_m, dtype=np.float64)
    if t0.shape != (3,) or not np.all(np.isfinite(t0)):
        raise ValueError(f"translation_m must be 3 finite values, got {translation_m!r}")
    stages = []
    for stage in schedule:
        if len(stage) != 4:
            raise ValueError(
                f"schedule stage {stage!r}; allowed: (step_x_m, step_y_m, step_z_m, step_rot_rad)"
            )
        sx, sy, sz, sr = (float(v) for v in stage)
        stages.append(np.array([sx, sy, sz, sr, sr, sr]))

    def pose(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        q = _upper(_qmul(quat_exp(x[3:]), q0))
        return q, t0 + x[:3]

    start = float(score_pose(*pose(np.zeros(6))))
    x, best, n = pattern_search(lambda x: score_pose(*pose(x)), np.zeros(6), stages, max_sweeps)
    q, t = pose(x)
    return RefinedPose(q, t, best, start, n)
