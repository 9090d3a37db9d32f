"""Calibration of Algorithm 1's ambiguity test on labelled validation data, MuJoCo-free.

The seed paper picked its sigma threshold by hand; here the PCA test's threshold on the
hypotheses' second singular value is the one of best balanced accuracy on views with
ground-truth ambiguity labels, and ``cluster_unambiguous`` is switched on when the sets called
unambiguous do not collapse to one mode. The data is any indexable of samples (shards or
on-the-fly renders, see :mod:`ambigrasp.envs.estimator_training`, which re-exports these
names and adds the render-test calibration that needs the scene).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ambigrasp.perception.ambiguity import singular_values
from ambigrasp.perception.clustering import mean_shift
from ambigrasp.perception.config import EstimatorConfig

if TYPE_CHECKING:  # both import torch; calibration's own figures do not need it
    from ambigrasp.perception.data import SampleSequence
    from ambigrasp.perception.inference import Estimator, RawDetection

__all__ = [
    "DENSITY_CONCENTRATIONS",
    "DENSITY_UNIFORM_WEIGHTS",
    "SPLIT_LIMIT",
    "THRESHOLD_FLOOR",
    "DensityCalibration",
    "ambiguity_statistics",
    "calibrate",
    "calibrate_density",
    "calibrate_threshold",
    "density_log_likelihoods",
]


THRESHOLD_FLOOR = 0.05  # sigma_2 of a 3 deg spread; anything lower is noise
SPLIT_LIMIT = 0.1
"""Largest share of the validation sets the ambiguity test calls unambiguous that may still
fall into several mean-shift modes before the calibration sets ``cluster_unambiguous``."""


def calibrate_threshold(sigma2: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    """Threshold on the second singular value that maximises balanced accuracy.

    Returns (threshold, balanced accuracy). With one class only, returns the midpoint rule
    that classifies it all correctly.
    """
    s = np.asarray(sigma2, dtype=np.float64)
    y = np.asarray(labels, dtype=bool)
    if s.shape != y.shape or s.ndim != 1 or len(s) == 0:
        raise ValueError(
            f"sigma2 {s.shape} and labels {y.shape} must be equal non-empty 1-D arrays"
        )
    # Thresholds below THRESHOLD_FLOOR would separate numerical noise (one hypothesis has
    # sigma_2 ~ 1e-9), not spreads of hypotheses.
    cands = np.unique(np.concatenate([np.clip(s, THRESHOLD_FLOOR, 1.0), [THRESHOLD_FLOOR, 1.0]]))
    mids = (cands[:-1] + cands[1:]) / 2.0 if len(cands) > 1 else cands
    best_t, best_acc = float(mids[0]), -1.0
    for t in mids:
        pred = s > t
        tpr = (pred & y).sum() / max(y.sum(), 1) if y.any() else 1.0
        tnr = (~pred & ~y).sum() / max((~y).sum(), 1) if (~y).any() else 1.0
        acc = 0.5 * (tpr + tnr)
        if acc > best_acc + 1e-12:
            best_t, best_acc = float(t), float(acc)
    return best_t, best_acc


DENSITY_CONCENTRATIONS: tuple[float, ...] = (
    *(100.0 * 2.0**k for k in range(-6, 3)),  # 1.5625, 3.125, ..., 100, 200, 400
    900.0,
)
"""Candidates of ``AnalysisConfig.density_concentration``: a doubling grid of ``|z|`` from
1.5625 (nearly uniform: what a single hypothesis on a symmetric object deserves) through 100
(the fixed M = 1 value before calibration) to the fit's floor, 900 (about 2 deg of rotation
std per axis)."""

DENSITY_UNIFORM_WEIGHTS: tuple[float, ...] = (0.0, 1e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3)
"""Candidates of ``AnalysisConfig.density_uniform_weight`` (the uniform part of the density:
the estimator's miss rate), calibrated jointly with the concentration cap."""


def _matched_detections(
    estimator: Estimator, data: SampleSequence, limit: int
) -> Iterator[tuple[Mapping[str, Any], int, RawDetection]]:
    """``(sample, object index j, detection)`` for each ground-truth object of the first
    ``limit`` samples with a detection of its class at IoU >= 0.5 (the best-overlapping one)."""
    from ambigrasp.perception.metrics import iou  # scipy: imported when calibrating only

    for i in range(min(limit, len(data))):
        s = data[i]
        if "ambiguous" not in s:
            raise ValueError(
                "validation data lacks ground-truth ambiguity labels (render val/test splits)"
            )
        roi_size = getattr(estimator, "roi_size", 0)
        if roi_size:
            roi = getattr(data, "roi_renderer", None)
            if roi is None:
                raise ValueError(
                    f"this estimator's pose stage crops region-of-interest renders (roi_size="
                    f"{roi_size}), which shards cannot give; allowed: data whose scenes can be "
                    "drawn again (ambigrasp.envs.dataset.ReRenderedShards)"
                )
            dets = estimator.detect(s["image"], s.get("K"), roi_renderer=roi)[0]
        else:
            dets = estimator.detect(s["image"], s.get("K"))[0]
        for j in range(len(s["classes"])):
            same = [d for d in dets if d.class_id == int(s["classes"][j])]
            if not same:
                continue
            ious = [float(iou(np.asarray(d.box_xyxy), s["boxes"][j])) for d in same]
            k = int(np.argmax(ious))
            if ious[k] >= 0.5:
                yield s, j, same[k]


def density_log_likelihoods(
    estimator: Estimator,
    data: SampleSequence,
    limit: int,
    concentrations: Sequence[float] = DENSITY_CONCENTRATIONS,
    uniform_weights: Sequence[float] = DENSITY_UNIFORM_WEIGHTS,
) -> tuple[np.ndarray, np.ndarray]:
    """Class ids ``(N,)`` and log-likelihoods ``(N, len(concentrations),
    len(uniform_weights))``: for each matched detection (as in :func:`ambiguity_statistics`)
    analysed by the estimator (no mode check: the mixture's modes do not depend on it), the
    mean log-density on SO(3) of the object's equivalent true rotations under the pose set's
    density with each concentration cap and uniform weight
    (:func:`~.evaluation.mixture_log_likelihood_grid`)."""
    from ambigrasp.perception.evaluation import mixture_log_likelihood_grid

    classes, logs = [], []
    for s, j, det in _matched_detections(estimator, data, limit):
        if "equivalent_quaternions" not in s:
            raise ValueError(
                "validation data lacks the equivalent true rotations (render val/test splits "
                "with ground truth)"
            )
        a, b = (int(x) for x in s["equivalent_offsets"][j : j + 2])
        eq = np.asarray(s["equivalent_quaternions"][a:b], dtype=np.float64)
        eq = eq / np.linalg.norm(eq, axis=1, keepdims=True)
        pose_set = estimator.analyze(det, s["K"])
        classes.append(det.class_id)
        logs.append(
            mixture_log_likelihood_grid(pose_set, eq, list(concentrations), list(uniform_weights))
        )
    shape = (len(logs), len(concentrations), len(uniform_weights))
    return np.asarray(classes, dtype=np.int64), np.asarray(logs, dtype=np.float64).reshape(shape)


class DensityCalibration(NamedTuple):
    """What :func:`calibrate_density` chose, per class."""

    concentrations: tuple[float, ...]
    """``AnalysisConfig.density_concentration``."""
    uniform_weights: tuple[float, ...]
    """``AnalysisConfig.density_uniform_weight``."""
    best: list[float | None]
    """Each class's mean validation log-likelihood at its choice (None without views)."""


def calibrate_density(
    class_ids: np.ndarray,
    log_likelihoods: np.ndarray,
    num_classes: int,
    concentrations: Sequence[float] = DENSITY_CONCENTRATIONS,
    uniform_weights: Sequence[float] = DENSITY_UNIFORM_WEIGHTS,
    default: float = 900.0,
) -> DensityCalibration:
    """Per class, the concentration cap and uniform weight of best mean validation
    log-likelihood (a held-out bandwidth and miss-rate choice); ``default`` and no uniform
    part for a class without views. ``log_likelihoods`` is ``(N, len(concentrations),
    len(uniform_weights))`` (:func:`density_log_likelihoods`)."""
    ids = np.asarray(class_ids, dtype=np.int64)
    ll = np.asarray(log_likelihoods, dtype=np.float64)
    want = (len(ids), len(concentrations), len(uniform_weights))
    if ll.shape != want:
        raise ValueError(
            f"log_likelihoods has shape {ll.shape}; allowed: {want} (one row per class id, "
            "one column per concentration, one layer per uniform weight)"
        )
    caps: list[float] = []
    weights: list[float] = []
    best: list[float | None] = []
    for c in range(num_classes):
        rows = ll[ids == c]
        if not len(rows):
            caps.append(float(default))
            weights.append(0.0)
            best.append(None)
            continue
        mean = rows.mean(axis=0)
        # np.argmax takes the first maximum in C order: ties go to the wider cap, then to
        # the smaller uniform weight.
        k, u = (int(i) for i in np.unravel_index(int(np.argmax(mean)), mean.shape))
        caps.append(float(concentrations[k]))
        weights.append(float(uniform_weights[u]))
        best.append(float(mean[k, u]))
    return DensityCalibration(tuple(caps), tuple(weights), best)


def ambiguity_statistics(
    estimator: Estimator, data: SampleSequence, limit: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each ground-truth object's matched detection (IoU >= 0.5) in the first ``limit``
    samples: sigma_2 of its hypotheses, its true ambiguity label, and its number of
    mean-shift modes (the estimator's bandwidth)."""
    sig, lab, modes = [], [], []
    bandwidth = estimator.config.analysis.meanshift_bandwidth
    for s, j, det in _matched_detections(estimator, data, limit):
        sig.append(float(singular_values(det.quaternions)[1]))
        lab.append(bool(s["ambiguous"][j]))
        modes.append(len(mean_shift(det.quaternions, bandwidth)[0]))
    return np.asarray(sig), np.asarray(lab, dtype=bool), np.asarray(modes, dtype=np.int64)


def calibrate(
    estimator: Estimator, data: SampleSequence, limit: int
) -> tuple[EstimatorConfig, dict[str, Any]]:
    """Calibrate Algorithm 1 on labelled validation renders; returns the new config and the
    figures that set it (recorded in the checkpoint's metrics).

    - ``ambiguity_threshold``: the sigma_2 threshold of best balanced accuracy
      (:func:`calibrate_threshold`); kept for M = 1, which cannot express ambiguity (its
      balanced accuracy is then recorded as ``None``: JSON has no NaN).
    - ``cluster_unambiguous``: set when more than :data:`SPLIT_LIMIT` of the sets the
      threshold calls unambiguous still fall into several mean-shift modes, i.e. when the
      paper's assumption that such sets collapse (so that their geodesic median is the pose)
      does not hold for this estimator.
    - ``density_concentration`` and ``density_uniform_weight``: per class, the density's
      concentration cap and uniform part of best validation log-likelihood of the true
      rotations (:func:`calibrate_density`).
    """
    cfg = estimator.config
    sigma2, labels, modes = ambiguity_statistics(estimator, data, limit)
    bal_acc: float | None
    if len(sigma2) and estimator.num_hypotheses > 1:
        threshold, bal_acc = calibrate_threshold(sigma2, labels)
    else:
        threshold, bal_acc = cfg.analysis.ambiguity_threshold, None
    called_unambiguous = sigma2 <= threshold
    split = float(np.mean(modes[called_unambiguous] > 1)) if called_unambiguous.any() else 0.0
    cluster = bool(estimator.num_hypotheses > 1 and split > SPLIT_LIMIT)
    calibrated = cfg.with_analysis(ambiguity_threshold=threshold, cluster_unambiguous=cluster)
    # The density's concentration cap and uniform weight per class; the grid holds the uncalibrated defaults (the
    # fit's floor for M > 1, the fixed point Bingham's 100 for M = 1), reported beside it.
    from ambigrasp.perception.evaluation import SINGLE_HYPOTHESIS_CONCENTRATION

    default = 900.0 if estimator.num_hypotheses > 1 else SINGLE_HYPOTHESIS_CONCENTRATION
    ids, ll = density_log_likelihoods(
        estimator.replace(ambiguity_threshold=threshold, cluster_unambiguous=cluster), data, limit
    )
    density = calibrate_density(ids, ll, cfg.num_classes, default=default)
    calibrated = calibrated.with_analysis(
        density_concentration=density.concentrations,
        density_uniform_weight=density.uniform_weights,
    )
    column = DENSITY_CONCENTRATIONS.index(default)
    uncalibrated = [
        float(ll[ids == c, column, 0].mean()) if (ids == c).any() else None
        for c in range(cfg.num_classes)
    ]
    # The cap alone (DENSITY_UNIFORM_WEIGHTS[0] == 0: no uniform part), as calibrated before
    # the uniform part was added; reported beside the joint choice.
    cap_only = calibrate_density(
        ids, ll[:, :, :1], cfg.num_classes, uniform_weights=(0.0,), default=default
    )
    metrics = {
        "ambiguity_threshold": threshold,
        "ambiguity_balanced_accuracy_val": bal_acc,
        "ambiguity_calibration_objects": int(len(sigma2)),
        "unambiguous_sets_split_val": split,
        "cluster_unambiguous": cluster,
        "density_concentration": list(density.concentrations),
        "density_uniform_weight": list(density.uniform_weights),
        "density_log_likelihood_val": density.best,
        "density_log_likelihood_val_cap_only": cap_only.best,
        "density_log_likelihood_val_uncalibrated": uncalibrated,
    }
    return calibrated, metrics
