"""Calibration of Algorithm 1's ambiguity test on labelled validation data, MuJoCo-free.

The seed paper picked its sigma threshold by hand; here the PCA test's threshold on the
hypotheses' second singular value is the one of best balanced accuracy on views with
ground-truth ambiguity labels, and ``cluster_unambiguous`` is switched on when the sets called
unambiguous do not collapse to one mode. The data is any indexable of samples (shards or
on-the-fly renders, see :mod:`ambigrasp.envs.estimator_training`, which re-exports these
names and adds the render-test calibration that needs the scene).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ambigrasp.perception.ambiguity import singular_values
from ambigrasp.perception.clustering import mean_shift
from ambigrasp.perception.config import EstimatorConfig

if TYPE_CHECKING:  # both import torch; calibration's own figures do not need it
    from ambigrasp.perception.data import SampleSequence
    from ambigrasp.perception.inference import Estimator

__all__ = [
    "SPLIT_LIMIT",
    "THRESHOLD_FLOOR",
    "ambiguity_statistics",
    "calibrate",
    "calibrate_threshold",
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


def ambiguity_statistics(
    estimator: Estimator, data: SampleSequence, limit: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each ground-truth object's matched detection (IoU >= 0.5) in the first ``limit``
    samples: sigma_2 of its hypotheses, its true ambiguity label, and its number of
    mean-shift modes (the estimator's bandwidth)."""
    from ambigrasp.perception.metrics import iou  # scipy: imported when calibrating only

    sig, lab, modes = [], [], []
    bandwidth = estimator.config.analysis.meanshift_bandwidth
    for i in range(min(limit, len(data))):
        s = data[i]
        if "ambiguous" not in s:
            raise ValueError(
                "validation data lacks ground-truth ambiguity labels (render val/test splits)"
            )
        dets = estimator.detect(s["image"], s.get("K"))[0]
        for j in range(len(s["classes"])):
            same = [d for d in dets if d.class_id == int(s["classes"][j])]
            if not same:
                continue
            ious = [float(iou(np.asarray(d.box_xyxy), s["boxes"][j])) for d in same]
            k = int(np.argmax(ious))
            if ious[k] < 0.5:
                continue
            sig.append(float(singular_values(same[k].quaternions)[1]))
            lab.append(bool(s["ambiguous"][j]))
            modes.append(len(mean_shift(same[k].quaternions, bandwidth)[0]))
    return np.asarray(sig), np.asarray(lab, dtype=bool), np.asarray(modes, dtype=np.int64)


def calibrate(
    estimator: Estimator, data: SampleSequence, limit: int
) -> tuple[EstimatorConfig, dict[str, Any]]:
    """Calibrate Algorithm 1 on labelled validation renders; returns the new config and the
    figures that set it (recorded in the checkpoint's metrics).

    - ``ambiguity_threshold``: the sigma_2 threshold of best balanced accuracy
      (:func:`calibrate_threshold`); kept for M = 1, which cannot express ambiguity.
    - ``cluster_unambiguous``: set when more than :data:`SPLIT_LIMIT` of the sets the
      threshold calls unambiguous still fall into several mean-shift modes, i.e. when the
      paper's assumption that such sets collapse (so that their geodesic median is the pose)
      does not hold for this estimator.
    """
    cfg = estimator.config
    sigma2, labels, modes = ambiguity_statistics(estimator, data, limit)
    if len(sigma2) and estimator.num_hypotheses > 1:
        threshold, bal_acc = calibrate_threshold(sigma2, labels)
    else:
        threshold, bal_acc = cfg.analysis.ambiguity_threshold, float("nan")
    called_unambiguous = sigma2 <= threshold
    split = float(np.mean(modes[called_unambiguous] > 1)) if called_unambiguous.any() else 0.0
    cluster = bool(estimator.num_hypotheses > 1 and split > SPLIT_LIMIT)
    calibrated = cfg.with_analysis(ambiguity_threshold=threshold, cluster_unambiguous=cluster)
    metrics = {
        "ambiguity_threshold": threshold,
        "ambiguity_balanced_accuracy_val": bal_acc,
        "ambiguity_calibration_objects": int(len(sigma2)),
        "unambiguous_sets_split_val": split,
        "cluster_unambiguous": cluster,
    }
    return calibrated, metrics
