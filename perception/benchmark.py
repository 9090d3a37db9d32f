"""Latency benchmark of the pose-set analysis for M = 30 hypotheses (not a test).

Medians after warm-up, in milliseconds, on whatever cores the caller allows (run with
``OMP_NUM_THREADS=1`` for the one-core targets: whole analysis <= 1 ms, mean shift >= 50x
faster than scikit-learn's ``MeanShift``, which the seed paper used).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .ambiguity import ambiguity_axis, singular_values
from .bingham import fit_bingham
from .clustering import DEFAULT_BANDWIDTH_RAD, mean_shift
from .poseset import analyze_hypotheses
from .rotations import axis_angle_to_quat, geodesic_median, karcher_mean, quat_exp, quat_multiply
from .verify import edge_score


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def run_analysis_benchmark(quick: bool = False, seed: int = 0) -> dict[str, float]:
    """Median latencies (ms) of each analysis step and of ``analyze_hypotheses`` for M = 30.

    Inputs: an unambiguous set (5 deg noise about one pose) and a two-mode set 180 deg apart
    (what the mean shift and the ambiguous path see). ``analysis_ms_m30`` is the ambiguous
    path (PCA + axis + mean shift + per-mode medians + std), the more expensive one.
    """
    from sklearn.cluster import MeanShift

    rng = np.random.default_rng(seed)
    n = 30 if quick else 300
    q0 = axis_angle_to_quat(np.array([0.3, 0.5, 0.8]), 0.7)
    noise = quat_exp(rng.normal(scale=0.045, size=(30, 3)))
    single = quat_multiply(noise, q0)
    modes = quat_multiply(axis_angle_to_quat(np.array([0.0, 0, 1]), np.array([0.0, np.pi])), q0)
    two = quat_multiply(noise, modes[np.arange(30) % 2])
    depths = 0.5 + rng.normal(scale=0.01, size=30)
    k = np.array([[120.0, 0, 64], [0, 120.0, 64], [0, 0, 1]])
    obs = rng.random((128, 128))
    ren = obs + 0.1 * rng.random((128, 128))
    chordal_bw = 2 * np.sin(DEFAULT_BANDWIDTH_RAD / 4)
    two_up = two * np.where(two[:, :1] < 0, -1.0, 1.0)
    fig = {
        "geodesic_median_ms": median_ms(lambda: geodesic_median(single), n),
        "karcher_mean_ms": median_ms(lambda: karcher_mean(single), n),
        "singular_values_ms": median_ms(lambda: singular_values(two), n),
        "ambiguity_axis_ms": median_ms(lambda: ambiguity_axis(two), n),
        "mean_shift_ms": median_ms(lambda: mean_shift(two, DEFAULT_BANDWIDTH_RAD), n),
        "sklearn_meanshift_ms": median_ms(
            lambda: MeanShift(bandwidth=chordal_bw).fit(two_up), 5 if quick else 20, warmup=1
        ),
        "fit_bingham_ms": median_ms(lambda: fit_bingham(single), 5 if quick else 30),
        "edge_score_128_ms": median_ms(lambda: edge_score(obs, ren), n),
        "analysis_unambiguous_ms_m30": median_ms(
            lambda: analyze_hypotheses(single, depths, [64.0, 64.0], k), n
        ),
        "analysis_ms_m30": median_ms(lambda: analyze_hypotheses(two, depths, [64.0, 64.0], k), n),
    }
    fig["meanshift_speedup_vs_sklearn"] = fig["sklearn_meanshift_ms"] / fig["mean_shift_ms"]
    return fig
