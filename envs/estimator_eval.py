"""``ambigrasp eval-estimator``: the seed paper's evaluation (Sec. 4) on rendered test scenes.

Per object, ``num_images`` single-object scenes of the ``test`` split are rendered on the fly
(:class:`~ambigrasp.envs.dataset.SceneSampler`, deterministic in ``(seed, "test", index)``, so
they never coincide with training or validation scenes). Each image goes through the estimator
and Algorithm 1 exactly as in the envs: the top-scoring detection of the object's class is
analysed, and the best mode of an ambiguous detection is the one whose render agrees best with
the image's edges (:func:`ambigrasp.perception.verify.edge_score`). Then, per view:

* ADD / ADI (Hinterstoisser 2012) of the robust pose, a success when below 0.1 diameter; a
  missed detection is a failure;
* VSS (Sec. 4.1: VSD with tau = inf): IoU of the object's masks rendered alone at the
  estimated and at the ground-truth pose (0 for a missed detection);
* rotation error, symmetry-aware: the angle to the nearest of the view's equivalent
  ground-truth poses (continuous symmetries refined exactly, see
  :func:`symmetric_rotation_errors`); translation error in mm;
* 2-D detection counts at IoU 0.5 over every detection of the image (F1 as Tab. 3);
* the ambiguity flag against the ground-truth label, and the ambiguity axis against the
  ground-truth axis (sign-invariant angle, on views that are ambiguous with a single axis);
* distribution quality as Implicit-PDF on SYMSOL: the spread (mean angle from a hypothesis to
  the nearest equivalent ground-truth pose), the best hypothesis' error, and the
  log-likelihood of the equivalent ground-truth rotations under a Bingham mixture over the
  modes (:func:`mixture_log_likelihood`).

Frames: every quaternion here is w-x-y-z, object -> OpenCV camera (x right, y down, z
forward); translations are the object origin in that camera frame, metres. Reports use
degrees and millimetres. Medians and means of pose errors run over the views with a detection;
recalls and VSS run over all views.

The CNN runs one image at a time: the render-based mode check and the VSS renders need the
scene state (camera jitter, lights, colours) of that very sample, which the next sample
overwrites, and the network's ~5 ms per image is small next to the renders.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ambigrasp.envs.camera import CameraPose
from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
from ambigrasp.envs.ground_truth import CANDIDATE_STEP_RAD
from ambigrasp.envs.objects import OBJECT_NAMES, ObjectModel, load_object
from ambigrasp.perception.ambiguity import singular_values
from ambigrasp.perception.bingham import Z_FLOOR, Bingham, fit_bingham, normalization_constant
from ambigrasp.perception.collapse import VALID_TOLERANCE_DEG, collapse_stats
from ambigrasp.perception.inference import Estimator, RawDetection
from ambigrasp.perception.metrics import add, adi, detection_f1, recall_at, vss
from ambigrasp.perception.model import MODE_CHECKS
from ambigrasp.perception.poseset import ModeCheck, ModeScorer, PoseSet, backproject
from ambigrasp.perception.refine import REFINE_MARGIN_PX, refine_pose
from ambigrasp.perception.rotations import _conj, _qmul, matrix_to_quat, quat_to_matrix
from ambigrasp.perception.verify import (
    ContourVerifier,
    appearance_agreement,
    box_region,
    photometric_check,
)

ADD_THRESHOLD = 0.1  # ADD/ADI success below this fraction of the diameter (Hinterstoisser 2012)
DETECTION_IOU = 0.5  # a detection is a true positive at IoU >= this (seed paper, Tab. 3)
SINGLE_HYPOTHESIS_CONCENTRATION = 100.0
"""|z| of the fixed isotropic Bingham ``Z = (-c, -c, -c, 0)`` placed at an M = 1 estimate (one
hypothesis gives no spread to fit). At c = 100 a quaternion coordinate has std 1/sqrt(2c) =
0.07, i.e. ~8 deg of rotation per axis, about the single-hypothesis model's typical error."""
_LOG_SO3_FROM_S3 = math.log(2.0)
"""S^3 double-covers SO(3): a density on S^3 (area 2 pi^2) is half the density on SO(3) with
volume pi^2, Implicit-PDF's convention (uniform = -log(pi^2) = -2.29)."""

SHIPPED_CHECKPOINTS = ("multi", "single")


# ------------------------------------------------------------------------------ pure metrics
def symmetric_rotation_errors(
    quats: np.ndarray,
    equivalents: np.ndarray,
    axis_cam: np.ndarray | None = None,
    half_window_rad: float = 0.0,
) -> np.ndarray:
    """Angle (radians) from each rotation to the nearest equivalent ground-truth rotation.

    Args:
        quats: ``(N, 4)`` w-x-y-z rotations object -> camera.
        equivalents: ``(E, 4)`` equivalent ground-truth rotations, same frames.
        axis_cam: unit camera-frame axis of a continuous symmetry, or None. The ground truth
            lists continuous symmetries at a finite step (``CANDIDATE_STEP_RAD``); with an axis,
            every member ``q_e`` stands for the arc ``r(phi, axis) q_e`` with
            ``|phi| <= half_window_rad``, and the minimum over that arc is found in closed form
            (``phi* = 2 atan2(axis . v, w)`` for ``q q_e^-1 = (w, v)``, clamped to the window).
        half_window_rad: half width of that arc (0: the discrete set as listed).

    Returns:
        ``(N,)`` angles in ``[0, pi]``.
    """
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    e = np.asarray(equivalents, dtype=np.float64).reshape(-1, 4)
    if q.shape[0] == 0 or e.shape[0] == 0:
        raise ValueError(f"need >= 1 rotation and >= 1 equivalent, got {q.shape} and {e.shape}")
    d = _qmul(q[:, None, :], _conj(e)[None, :, :])  # (N, E, 4): q q_e^-1
    d = d * np.where(d[..., :1] < 0.0, -1.0, 1.0)
    w = np.clip(d[..., 0], 0.0, 1.0)
    if axis_cam is None or half_window_rad <= 0.0:
        best_w = w
    else:
        a = np.asarray(axis_cam, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
            raise ValueError(f"axis_cam must be a finite non-zero 3-vector, got {a}")
        s = d[..., 1:] @ (a / np.linalg.norm(a))
        h = float(half_window_rad)
        phi = np.stack(
            [np.clip(2.0 * np.arctan2(s, w), -h, h), np.full_like(s, -h), np.full_like(s, h)], -1
        )
        # The real part of r(-phi) (q q_e^-1): cos(phi/2) w + sin(phi/2) (axis . v).
        best_w = np.abs(np.cos(phi / 2) * w[..., None] + np.sin(phi / 2) * s[..., None]).max(-1)
    best_w = np.clip(best_w, 0.0, 1.0)
    angles = 2.0 * np.arctan2(np.sqrt(np.maximum(0.0, 1.0 - best_w**2)), best_w)
    return angles.min(axis=1)


def continuous_axis_cam(
    obj: ObjectModel, q_gt_cam: np.ndarray, ambiguous: bool
) -> np.ndarray | None:
    """Camera-frame axis of the continuous symmetry behind a view's equivalent set, if any.

    Feature-less objects (cylinder) use their visual continuous axis; objects with a feature
    (cup, marked cylinder) use their shape axis, and only while the view is ambiguous (the
    feature hidden). Discrete-only sets (cube, box, parts) have none.
    """
    if not obj.feature_parts:
        axes = obj.continuous_axes
    else:
        axes = obj.shape_continuous_axes if ambiguous else ()
    if not axes:
        return None
    return quat_to_matrix(np.asarray(q_gt_cam, dtype=np.float64)) @ np.asarray(axes[0])


def mode_mixture(pose_set: PoseSet) -> list[tuple[float, Bingham]]:
    """Bingham mixture over a pose set's modes: ``[(weight, Bingham)]``, weights summing to 1.

    Each mode's Bingham is the maximum-likelihood fit to its member hypotheses
    (:func:`~ambigrasp.perception.bingham.fit_bingham`, concentrations floored at -900; a
    one-member mode is that floor, built directly). With a
    single hypothesis (M = 1) there is no spread to fit: a fixed isotropic Bingham of
    concentration :data:`SINGLE_HYPOTHESIS_CONCENTRATION` sits at the robust rotation.
    """
    if pose_set.num_hypotheses == 1:
        return [(1.0, _point_bingham(pose_set.rotation, SINGLE_HYPOTHESIS_CONCENTRATION))]
    mixture = []
    for k in range(pose_set.num_modes):
        members = pose_set.hypotheses[pose_set.mode_labels == k]
        if len(members) == 1:
            # The ML fit of one point hits the floor on every axis; skip the optimiser.
            mixture.append((float(pose_set.mode_weights[k]), _point_bingham(members[0], -Z_FLOOR)))
        else:
            mixture.append((float(pose_set.mode_weights[k]), fit_bingham(members)))
    return mixture


@functools.cache
def _isotropic_constant(concentration: float) -> float:
    return float(normalization_constant([-concentration] * 3))


def _point_bingham(q: np.ndarray, concentration: float) -> Bingham:
    """Isotropic Bingham ``Z = (-c, -c, -c, 0)`` with mode ``q`` (4,)."""
    q = np.asarray(q, dtype=np.float64)
    basis = np.linalg.svd(np.eye(4) - np.outer(q, q))[0][:, :3]
    c = float(concentration)
    return Bingham(
        M=np.column_stack([basis, q]), Z=np.array([-c, -c, -c, 0.0]), F=_isotropic_constant(c)
    )


def mixture_log_likelihood(pose_set: PoseSet, rotations: np.ndarray) -> float:
    """Mean log-density on SO(3) of ``rotations (G, 4)`` under the pose set's mode mixture.

    The density is :func:`mode_mixture` (on S^3) times 2, i.e. with respect to SO(3) of
    volume pi^2, so a uniform density scores -log(pi^2) = -2.29 (Implicit-PDF's convention).
    Pass all of a view's equivalent ground-truth rotations to score a density that should
    cover every one of them (Implicit-PDF's SYMSOL protocol), or the annotated pose alone.
    """
    g = np.asarray(rotations, dtype=np.float64).reshape(-1, 4)
    logs = []
    for weight, bing in mode_mixture(pose_set):
        if weight > 0:
            logs.append(math.log(weight) + bing.log_pdf(g))
    stacked = np.stack(logs)
    top = stacked.max(axis=0)
    log_mix = top + np.log(np.exp(stacked - top).sum(axis=0))
    return float(np.mean(log_mix) + _LOG_SO3_FROM_S3)


def axis_error_deg(axis_pred: np.ndarray, axis_gt: np.ndarray) -> float:
    """Sign-invariant angle between two axes, degrees in [0, 90]."""
    a = np.asarray(axis_pred, dtype=np.float64)
    b = np.asarray(axis_gt, dtype=np.float64)
    c = abs(float(a @ b)) / float(np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, c)))


# -------------------------------------------------------------------------------- per view
@dataclass(frozen=True)
class ViewRecord:
    """Every metric of one test view (one object, one image). Pose fields are NaN (errors
    ``inf`` for ADD/ADI) when the object's class was not detected.

    Attributes:
        object, index: object name and test-split sample index.
        detected: a detection of the object's class exists (the top-scoring one is used).
        tp, fp, fn: 2-D detection counts of the image at IoU >= 0.5, all classes.
        score: confidence of the used detection.
        adi_m, add_m: ADI / ADD of the robust pose, metres.
        diameter_m: the object's diameter (ADD/ADI threshold = 0.1 of it).
        vss: mask IoU of renders at the estimated and the true pose (0 when missed).
        rot_err_deg: symmetry-aware rotation error of the robust pose.
        trans_err_mm: translation error of the robust pose.
        gt_ambiguous: ground-truth ambiguity label of the view.
        pred_ambiguous: the ambiguity flag (None when missed).
        axis_err_deg: predicted vs ground-truth axis (NaN unless ambiguous with a single axis).
        best_hyp_rot_err_deg: symmetry-aware error of the best of the M hypotheses.
        spread_deg: mean over hypotheses of the angle to the nearest equivalent true pose.
        log_likelihood: mean log-density (SO(3), see ``mixture_log_likelihood``) of the
            view's equivalent true rotations under the Bingham mixture over the modes.
        rotation_std_deg: the hypotheses' RMS angle about their Karcher mean (Sec. 4.5).
        num_modes: mean-shift modes of the detection.
        mode_score: the mode check's score of the chosen mode (its agreement with the image;
            NaN when missed or unchecked, and in records written before the field).
        pred_ambiguous: the flag of the estimator's ambiguity test (PCA or render).
        valid_fraction: share of the M hypotheses within 15 deg of an equivalent true pose
            (``perception.collapse``; the paper's collapse claim: ~1 on unambiguous views).
        covered_fraction: share of the equivalent true poses with a hypothesis within 15 deg.
        sigma2: normalised second singular value of the hypotheses (the PCA test's statistic).
    """

    object: str
    index: int
    detected: bool
    tp: int
    fp: int
    fn: int
    score: float
    adi_m: float
    add_m: float
    diameter_m: float
    vss: float
    rot_err_deg: float
    trans_err_mm: float
    gt_ambiguous: bool
    pred_ambiguous: bool | None
    axis_err_deg: float
    best_hyp_rot_err_deg: float
    spread_deg: float
    log_likelihood: float
    rotation_std_deg: float
    num_modes: int
    mode_score: float = math.nan
    valid_fraction: float = math.nan
    covered_fraction: float = math.nan
    sigma2: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN and inf become None."""
        return {k: _finite_or_none(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> ViewRecord:
        """Inverse of :meth:`to_dict` (None -> inf for ADD/ADI, NaN for other floats)."""
        values = dict(doc)
        for key in ("adi_m", "add_m"):
            values[key] = math.inf if values[key] is None else float(values[key])
        for key, kind in cls.__annotations__.items():
            if kind == "float" and key in values and values[key] is None:
                values[key] = float("nan")
        return cls(**values)


def score_view(
    obj: ObjectModel,
    sample: Mapping[str, Any],
    detections: Sequence[RawDetection],
    pose_set: PoseSet | None,
    class_id: int,
    index: int = 0,
    masks: tuple[np.ndarray, np.ndarray] | None = None,
) -> ViewRecord:
    """Metrics of one single-object view.

    Args:
        obj: the object model (points, diameter, symmetry axes).
        sample: a ground-truth sample of :class:`SceneSampler` (``ground_truth=True``) holding
            exactly this object: ``K``, ``boxes``, ``classes``, ``quaternions``, ``depths_m``,
            ``centers_px``, ``ambiguous``, ``axes``, ``equivalent_quaternions``.
        detections: every detection of the image (for the 2-D counts).
        pose_set: the analysed top-scoring detection of ``class_id`` (camera frame), or None.
        class_id: the object's class id in the estimator.
        index: the sample index (recorded).
        masks: ``(mask_estimated, mask_true)`` boolean ``(H, W)`` renders for VSS; None while
            ``pose_set`` is None (VSS 0) or to skip VSS (NaN).
    """
    j = _single_gt_index(sample, class_id)
    boxes = np.array([d.box_xyxy for d in detections]).reshape(-1, 4)
    counts = detection_f1(
        boxes,
        np.asarray(sample["boxes"], dtype=np.float64)[j],
        pred_scores=[d.score for d in detections],
        pred_labels=[d.class_id for d in detections],
        gt_labels=[class_id],
        iou_threshold=DETECTION_IOU,
    )
    tp, fp, fn = int(counts["tp"]), int(counts["fp"]), int(counts["fn"])
    gt_amb = bool(sample["ambiguous"][j])
    common = dict(object=obj.name, index=index, tp=tp, fp=fp, fn=fn, diameter_m=obj.diameter_m)
    nan = float("nan")
    if pose_set is None:
        return ViewRecord(
            **common,
            detected=False,
            score=nan,
            adi_m=math.inf,
            add_m=math.inf,
            vss=0.0,
            rot_err_deg=nan,
            trans_err_mm=nan,
            gt_ambiguous=gt_amb,
            pred_ambiguous=None,
            axis_err_deg=nan,
            best_hyp_rot_err_deg=nan,
            spread_deg=nan,
            log_likelihood=nan,
            rotation_std_deg=nan,
            num_modes=0,
        )
    q_gt = np.asarray(sample["quaternions"][j], dtype=np.float64)
    q_gt = q_gt / np.linalg.norm(q_gt)
    t_gt = backproject(sample["centers_px"][j], float(sample["depths_m"][j]), sample["K"])
    start, stop = (int(x) for x in sample["equivalent_offsets"][j : j + 2])
    eq = np.asarray(sample["equivalent_quaternions"][start:stop], dtype=np.float64)
    eq = eq / np.linalg.norm(eq, axis=1, keepdims=True)
    axis = continuous_axis_cam(obj, q_gt, gt_amb)
    half = 0.5 * CANDIDATE_STEP_RAD if axis is not None else 0.0
    R_est, t_est = quat_to_matrix(pose_set.rotation), np.asarray(pose_set.translation_m)
    R_gt = quat_to_matrix(q_gt)
    pts = obj.points_m
    rot = symmetric_rotation_errors(pose_set.rotation[None], eq, axis, half)[0]
    hyp = symmetric_rotation_errors(pose_set.hypotheses, eq, axis, half)
    gt_axis = np.asarray(sample["axes"][j], dtype=np.float64)
    axis_err = (
        axis_error_deg(pose_set.axis, gt_axis) if gt_amb and np.all(np.isfinite(gt_axis)) else nan
    )
    return ViewRecord(
        **common,
        detected=True,
        score=float(pose_set.score),
        adi_m=adi(R_est, t_est, R_gt, t_gt, pts),
        add_m=add(R_est, t_est, R_gt, t_gt, pts),
        vss=nan if masks is None else vss(masks[0], masks[1]),
        rot_err_deg=math.degrees(rot),
        trans_err_mm=1000.0 * float(np.linalg.norm(t_est - t_gt)),
        gt_ambiguous=gt_amb,
        pred_ambiguous=bool(pose_set.ambiguous),
        axis_err_deg=axis_err,
        best_hyp_rot_err_deg=math.degrees(float(hyp.min())),
        spread_deg=math.degrees(float(hyp.mean())),
        log_likelihood=mixture_log_likelihood(pose_set, eq),
        rotation_std_deg=math.degrees(pose_set.rotation_std_rad),
        num_modes=pose_set.num_modes,
        mode_score=float(pose_set.mode_scores[pose_set.best_mode]),
        valid_fraction=float(np.mean(np.degrees(hyp) <= VALID_TOLERANCE_DEG)),
        covered_fraction=collapse_stats(pose_set.hypotheses, eq).covered_fraction,
        sigma2=float(singular_values(pose_set.hypotheses)[1]) if len(hyp) > 1 else 0.0,
    )


def _single_gt_index(sample: Mapping[str, Any], class_id: int) -> int:
    hits = np.flatnonzero(np.asarray(sample["classes"]) == class_id)
    if len(hits) != 1:
        raise ValueError(
            f"sample holds {len(hits)} objects of class {class_id}; allowed: exactly one "
            "(single-object test scenes)"
        )
    return int(hits[0])


# ---------------------------------------------------------------------------- aggregation
def aggregate(records: Sequence[ViewRecord]) -> dict[str, Any]:
    """The ``per_object`` entry of ``eval-estimator`` for records of one object (or a pool).

    Recalls and VSS are over all views (a miss fails); medians/means of pose errors, the
    ambiguity accuracy and the distribution metrics are over views with a detection; None where
    no view qualifies. F1 pools the 2-D counts of every image.
    """
    if not records:
        raise ValueError("aggregate needs at least one ViewRecord")
    det = [r for r in records if r.detected]
    diam = np.array([r.diameter_m for r in records])
    tp, fp, fn = (sum(getattr(r, k) for r in records) for k in ("tp", "fp", "fn"))
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    axes = [r.axis_err_deg for r in det if math.isfinite(r.axis_err_deg)]

    def stat(fn_: Callable[[np.ndarray], float], key: str) -> float | None:
        vals = np.array([getattr(r, key) for r in det], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        return float(fn_(vals)) if len(vals) else None

    vss_vals = [r.vss for r in records if not math.isnan(r.vss)]
    return {
        "adi": float(recall_at(np.array([r.adi_m for r in records]) / diam, ADD_THRESHOLD)),
        "vss": float(np.mean(vss_vals)) if vss_vals else None,
        "add": float(recall_at(np.array([r.add_m for r in records]) / diam, ADD_THRESHOLD)),
        "rot_err_deg": stat(np.median, "rot_err_deg"),
        "trans_err_mm": stat(np.median, "trans_err_mm"),
        "f1": f1,
        "ambiguity_accuracy": (
            float(np.mean([r.pred_ambiguous == r.gt_ambiguous for r in det])) if det else None
        ),
        "axis_err_deg": float(np.mean(axes)) if axes else None,
        "best_hyp_rot_err_deg": stat(np.median, "best_hyp_rot_err_deg"),
        "spread_deg": stat(np.mean, "spread_deg"),
        "log_likelihood": stat(np.mean, "log_likelihood"),
        "images": len(records),
        "detected": len(det),
        "detection_precision": precision,
        "detection_recall": recall,
        "gt_ambiguous_fraction": float(np.mean([r.gt_ambiguous for r in records])),
        "log_likelihood_median": stat(np.median, "log_likelihood"),
        "valid_fraction": stat(np.median, "valid_fraction"),
        "covered_fraction": stat(np.median, "covered_fraction"),
        "sigma2_median": stat(np.median, "sigma2"),
        "spread_deg_median": stat(np.median, "spread_deg"),
        "collapse": collapse_summary(records),
    }


def collapse_summary(records: Sequence[ViewRecord]) -> dict[str, Any]:
    """Issue 15's collapse measures, medians over detected views per ground-truth ambiguity
    class (``"ambiguous"``, ``"unambiguous"``, ``"all"``): ``valid_fraction``,
    ``covered_fraction``, ``spread_deg`` (per view the mean angle of the hypotheses to the
    nearest equivalent true pose), ``rotation_std_deg`` and ``sigma2_median``."""
    det = [r for r in records if r.detected and math.isfinite(r.valid_fraction)]
    out: dict[str, Any] = {}
    for name, keep in (
        ("all", lambda r: True),
        ("ambiguous", lambda r: r.gt_ambiguous),
        ("unambiguous", lambda r: not r.gt_ambiguous),
    ):
        sel = [r for r in det if keep(r)]
        if not sel:
            continue

        def med(key: str, sel: list[ViewRecord] = sel) -> float:
            return float(np.median([getattr(r, key) for r in sel]))

        out[name] = {
            "views": len(sel),
            "valid_fraction": med("valid_fraction"),
            "covered_fraction": med("covered_fraction"),
            "spread_deg": med("spread_deg"),
            "rotation_std_deg": med("rotation_std_deg"),
            "sigma2_median": med("sigma2"),
        }
    return out


def ambiguity_summary(records: Sequence[ViewRecord]) -> dict[str, Any]:
    """Ambiguity detection split by the ground-truth label (the paper reports > 99% on
    unambiguous and 82% on ambiguous views, 24 deg mean axis deviation): accuracies over
    detected views of each label, and the mean axis error."""
    det = [r for r in records if r.detected]
    amb = [r for r in det if r.gt_ambiguous]
    una = [r for r in det if not r.gt_ambiguous]
    axes = [r.axis_err_deg for r in amb if math.isfinite(r.axis_err_deg)]
    return {
        "views": len(det),
        "ambiguous_views": len(amb),
        "unambiguous_views": len(una),
        "accuracy": float(np.mean([r.pred_ambiguous == r.gt_ambiguous for r in det]))
        if det
        else None,
        "accuracy_ambiguous": float(np.mean([bool(r.pred_ambiguous) for r in amb]))
        if amb
        else None,
        "accuracy_unambiguous": (
            float(np.mean([not r.pred_ambiguous for r in una])) if una else None
        ),
        "axis_err_deg": float(np.mean(axes)) if axes else None,
        "axis_views": len(axes),
        "sigma2_roc_auc": sigma2_roc_auc(det),
    }


def sigma2_roc_auc(records: Sequence[ViewRecord]) -> float | None:
    """How well the hypotheses' sigma_2 alone separates ground-truth ambiguous from
    unambiguous views (ROC AUC; 0.5 = chance), over records that hold both labels."""
    pairs = [(r.sigma2, r.gt_ambiguous) for r in records if math.isfinite(r.sigma2)]
    labels = [lab for _, lab in pairs]
    if not pairs or all(labels) or not any(labels):
        return None
    from sklearn.metrics import roc_auc_score

    return float(roc_auc_score(labels, [s for s, _ in pairs]))


def reliability_table(
    records: Sequence[ViewRecord], thresholds_deg: Sequence[float]
) -> list[dict[str, Any]]:
    """The paper's reliability table (Fig. 8): metrics of the views whose hypotheses' spread
    (``rotation_std_deg``) is at most each threshold, and the share rejected.

    Runs over views with a detection; ``inf`` as a threshold keeps them all.
    """
    det = [r for r in records if r.detected]
    rows = []
    for thr in thresholds_deg:
        kept = [r for r in det if r.rotation_std_deg <= thr]
        row: dict[str, Any] = {
            "std_at_most_deg": _finite_or_none(float(thr)),
            "views": len(kept),
            "rejects": 1.0 - len(kept) / len(det) if det else None,
        }
        row.update(_pose_summary(kept))
        rows.append(row)
    return rows


def reliability_bins(
    records: Sequence[ViewRecord], bins: int = 4, key: str = "rotation_std_deg"
) -> list[dict[str, Any]]:
    """Views with a detection binned by quantiles of ``key`` (``bins`` equal-count bins, in
    increasing order): ``"rotation_std_deg"``, the hypotheses' spread (the paper's Fig. 8), or
    ``"mode_score"``, the mode check's agreement of the chosen mode with the image (views
    without a finite score are left out). Each row gives the bin's ``min``/``max`` of the key
    (also as ``std_min_deg``/``std_max_deg`` for the spread)."""
    if key not in ("rotation_std_deg", "mode_score"):
        raise ValueError(f"key={key!r}; allowed: 'rotation_std_deg', 'mode_score'")
    usable = (r for r in records if r.detected and math.isfinite(getattr(r, key)))
    det = sorted(usable, key=lambda r: getattr(r, key))
    rows = []
    for b, chunk in enumerate(np.array_split(np.arange(len(det)), bins)):
        kept = [det[i] for i in chunk]
        if not kept:
            continue
        lo, hi = getattr(kept[0], key), getattr(kept[-1], key)
        row: dict[str, Any] = {"bin": b + 1, "min": lo, "max": hi, "views": len(kept)}
        if key == "rotation_std_deg":
            row.update(std_min_deg=lo, std_max_deg=hi)
        row.update(_pose_summary(kept))
        rows.append(row)
    return rows


def _pose_summary(kept: Sequence[ViewRecord]) -> dict[str, Any]:
    if not kept:
        return {k: None for k in ("rot_err_deg", "trans_err_mm", "vss", "add", "adi")}
    rel = lambda key: np.array([getattr(r, key) / r.diameter_m for r in kept])  # noqa: E731
    vss_vals = [r.vss for r in kept if not math.isnan(r.vss)]
    return {
        "rot_err_deg": float(np.median([r.rot_err_deg for r in kept])),
        "trans_err_mm": float(np.median([r.trans_err_mm for r in kept])),
        "vss": float(np.mean(vss_vals)) if vss_vals else None,
        "add": float(recall_at(rel("add_m"), ADD_THRESHOLD)),
        "adi": float(recall_at(rel("adi_m"), ADD_THRESHOLD)),
    }


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ------------------------------------------------------------------------- rendering views
class PoseRenderer:
    """Renders one object alone at camera-frame poses in the sampler's current scene.

    The approach of :meth:`EstimatorPerceiver.render_scores`: a scratch ``MjData`` copies the
    scene state (so camera jitter, lights and colours are the sample's), the object is moved to
    the pose, and the sampler's renderer draws it. The scene itself is never touched.
    """

    def __init__(self, sampler: SceneSampler):
        from ambigrasp.envs.estimator_perception import movable_geom_groups

        self.scene = sampler.scene
        self.renderer = sampler.renderer
        self._data = mujoco.MjData(self.scene.model)
        # The contour check's silhouettes are drawn as the envs draw them (without the table).
        self._silhouette_groups = movable_geom_groups(self.scene.model, self.renderer.option)

    def _place(self, name: str, q_cam: np.ndarray, t_cam: np.ndarray, cam: CameraPose) -> None:
        sc, d, m = self.scene, self._data, self.scene.model
        mujoco.mj_resetData(m, d)
        d.qpos[:] = sc.data.qpos
        d.mocap_pos[:] = sc.data.mocap_pos
        d.mocap_quat[:] = sc.data.mocap_quat
        h = sc.handles[name]
        d.qpos[h.qpos_adr : h.qpos_adr + 3] = cam.R_world_cam @ np.asarray(t_cam) + cam.t_world_cam
        R_w = cam.R_world_cam @ quat_to_matrix(np.asarray(q_cam, dtype=np.float64))
        d.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = matrix_to_quat(R_w)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def mask(self, name: str, q_cam: np.ndarray, t_cam: np.ndarray, cam: CameraPose) -> np.ndarray:
        """Boolean ``(H, W)`` silhouette of ``name`` (visible parts) at the pose."""
        self._place(name, q_cam, t_cam, cam)
        ids = list(self.scene.handles[name].visual_geom_ids.values())
        return np.isin(self.renderer.segmentation(self._data), ids)

    def edge_scores(
        self, image: np.ndarray, cam: CameraPose, name: str, quats: np.ndarray, ts: np.ndarray
    ) -> np.ndarray:
        """Edge agreement of ``image`` with the silhouette at each pose: the envs' contour
        check, ``edge_score(image, mask, mask)`` (``perception.verify.ContourVerifier``)."""
        ids = list(self.scene.handles[name].visual_geom_ids.values())
        verifier = ContourVerifier(image)
        scores = np.zeros(len(quats))
        for k, (q, t) in enumerate(zip(quats, ts, strict=True)):
            self._place(name, q, t, cam)
            mask = self.renderer.silhouette(self._data, ids, self._silhouette_groups)
            scores[k] = verifier.score(mask)
        return scores

    def photometric_check(
        self, image: np.ndarray, cam: CameraPose, name: str, quats: np.ndarray, ts: np.ndarray
    ) -> ModeCheck:
        """The photometric mode check (:func:`~ambigrasp.perception.verify.photometric_check`):
        the scene rendered with the object at each pose, scored against ``image``, and the
        renders' agreement with each other (the render-equivalence ambiguity test)."""
        ids = list(self.scene.handles[name].visual_geom_ids.values())
        renders, masks = [], []
        for q, t in zip(quats, ts, strict=True):
            self._place(name, q, t, cam)
            renders.append(self.renderer.rgb(self._data))
            masks.append(np.isin(self.renderer.segmentation(self._data), ids))
        scores, similarity = photometric_check(image, np.stack(renders), np.stack(masks))
        return ModeCheck(scores, similarity)

    def refine(self, image: np.ndarray, cam: CameraPose, name: str, pose_set: PoseSet) -> PoseSet:
        """``pose_set`` (camera frame) with its robust pose refined by render-and-compare
        (:func:`~ambigrasp.perception.refine.refine_pose`): the photometric agreement of
        ``image`` with the scene rendered at each candidate pose, over the box around the
        starting pose's silhouette grown by ``perception.refine.REFINE_MARGIN_PX``."""
        ids = list(self.scene.handles[name].visual_geom_ids.values())
        self._place(name, pose_set.rotation, pose_set.translation_m, cam)
        start = np.isin(self.renderer.segmentation(self._data), ids)
        if not start.any():
            return pose_set  # the pose is out of view: nothing to compare
        region = box_region(start[None], REFINE_MARGIN_PX)

        def score(q: np.ndarray, t: np.ndarray) -> float:
            self._place(name, q, t, cam)
            return appearance_agreement(image, self.renderer.rgb(self._data), region)

        out = refine_pose(score, pose_set.rotation, pose_set.translation_m)
        return pose_set.refined(out.rotation, out.translation_m)

    def scorer(self, image: np.ndarray, cam: CameraPose, name: str, kind: str) -> ModeScorer:
        """The mode check ``kind`` (``EstimatorConfig.mode_check``) of ``name`` in ``image``."""
        if kind == "photometric":
            return functools.partial(self.photometric_check, image, cam, name)
        if kind == "contour":
            return functools.partial(self.edge_scores, image, cam, name)
        raise ValueError(f"mode_check={kind!r}; allowed: {list(MODE_CHECKS)}")


@dataclass(frozen=True, eq=False)
class AnalysedView:
    """One test view after Algorithm 1 (kept for figures): the sample, all detections, the
    analysed top detection of the object's class (camera frame) or None, and its record."""

    sample: dict[str, Any]
    detections: list[RawDetection]
    pose_set: PoseSet | None
    record: ViewRecord


def iterate_views(
    estimator: Estimator,
    name: str,
    indices: Sequence[int],
    seed: int,
    verify_modes: bool = True,
    split: str = "test",
    scorer_hook: Callable[[ModeScorer], ModeScorer] | None = None,
    refine: bool = False,
) -> Any:
    """Yield an :class:`AnalysedView` for each index of ``split`` (the test split unless told;
    calibration uses ``"val"``) of single-object scenes of ``name`` (renders on the fly;
    deterministic in ``(seed, split, index)``). ``scorer_hook`` wraps each view's mode check
    (e.g. to record what it returns); ``refine`` refines each chosen pose by render-and-compare
    (:meth:`PoseRenderer.refine`)."""
    if name not in estimator.class_names:
        raise ValueError(
            f"the estimator does not know object {name!r}; its classes: {list(estimator.class_names)}"
        )
    obj = load_object(name)
    class_id = estimator.class_names.index(name)
    cfg = estimator.config
    sampler = SceneSampler(
        DatasetConfig(objects=(name,), image_size=cfg.image_size, max_objects=1, ground_truth=True)
    )
    try:
        view = PoseRenderer(sampler)
        for i in indices:
            s = sampler.sample(seed, split, int(i))
            image = s["image"]
            cam = sampler.renderer.camera_pose(sampler.scene.data)
            dets = estimator.detect(image, s["K"])[0]
            own = [d for d in dets if d.class_id == class_id]
            ps, masks = None, None
            if own:
                d = max(own, key=lambda det: det.score)

                scorer = view.scorer(image, cam, name, cfg.mode_check)
                if scorer_hook is not None:
                    scorer = scorer_hook(scorer)
                ps = estimator.analyze(d, s["K"], scorer if verify_modes else None)
                if refine:
                    ps = view.refine(image, cam, name, ps)
                j = _single_gt_index(s, class_id)
                t_gt = backproject(s["centers_px"][j], float(s["depths_m"][j]), s["K"])
                masks = (
                    view.mask(name, ps.rotation, ps.translation_m, cam),
                    view.mask(name, s["quaternions"][j], t_gt, cam),
                )
            rec = score_view(obj, s, dets, ps, class_id, int(i), masks)
            yield AnalysedView(s, dets, ps, rec)
    finally:
        sampler.close()


@dataclass(frozen=True)
class EvaluationResult:
    """Records and aggregates of one checkpoint."""

    checkpoint: str
    num_hypotheses: int
    seed: int
    records: dict[str, list[ViewRecord]]
    settings: dict[str, Any] = field(default_factory=dict)
    """The Algorithm 1 settings the records were made with (:func:`evaluation_settings`)."""

    def per_object(self) -> dict[str, dict[str, Any]]:
        return {name: aggregate(recs) for name, recs in self.records.items()}

    def to_dict(self, include_views: bool = False) -> dict[str, Any]:
        """The ``eval-estimator`` JSON document."""
        doc: dict[str, Any] = {
            "checkpoint": self.checkpoint,
            "num_hypotheses": self.num_hypotheses,
            "seed": self.seed,
            "split": "test",
            "settings": self.settings,
            "per_object": self.per_object(),
            "collapse": collapse_summary([r for rs in self.records.values() for r in rs]),
        }
        if include_views:
            doc["views"] = {n: [r.to_dict() for r in rs] for n, rs in self.records.items()}
        return doc

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> EvaluationResult:
        """Rebuild from ``to_dict(include_views=True)``."""
        if "views" not in doc:
            raise ValueError("the document has no 'views' (write it with include_views=True)")
        records = {n: [ViewRecord.from_dict(r) for r in rs] for n, rs in doc["views"].items()}
        return cls(
            str(doc["checkpoint"]),
            int(doc["num_hypotheses"]),
            int(doc["seed"]),
            records,
            dict(doc.get("settings", {})),
        )


def evaluate_estimator(
    estimator: Estimator,
    objects: Sequence[str],
    num_images: int,
    seed: int,
    checkpoint: str = "",
    progress: bool = True,
    refine: bool = False,
) -> EvaluationResult:
    """Evaluate ``estimator`` on ``num_images`` single-object test scenes per object
    (``refine``: each chosen pose refined by render-and-compare, see ``iterate_views``)."""
    from tqdm import tqdm

    if num_images < 1:
        raise ValueError(f"num_images must be >= 1, got {num_images}")
    bad = [o for o in objects if o not in OBJECT_NAMES]
    if bad or not objects:
        raise ValueError(f"unknown objects {bad or list(objects)}; allowed: {list(OBJECT_NAMES)}")
    records: dict[str, list[ViewRecord]] = {}
    bar = tqdm(total=num_images * len(objects), disable=not progress, desc="eval", unit="img")
    for name in objects:
        bar.set_postfix_str(name)
        records[name] = []
        for v in iterate_views(estimator, name, range(num_images), seed, refine=refine):
            records[name].append(v.record)
            bar.update(1)
    bar.close()
    return EvaluationResult(
        checkpoint, estimator.num_hypotheses, seed, records, evaluation_settings(estimator, refine)
    )


def evaluation_settings(estimator: Estimator, refine: bool = False) -> dict[str, Any]:
    """The settings an evaluation ran with, recorded in its JSON: the pose source, the mode
    check, the ambiguity test and its threshold, and the detection rule."""
    cfg = estimator.config
    return {
        "pose_source": "crop pose stage" if estimator.pose_stage is not None else "SSD pose branch",
        "num_hypotheses": estimator.num_hypotheses,
        "mode_check": cfg.mode_check,
        "ambiguity_test": cfg.ambiguity_test,
        "ambiguity_threshold": cfg.ambiguity_threshold,
        "equivalence_threshold": cfg.equivalence_threshold,
        "cluster_unambiguous": cfg.cluster_unambiguous,
        "detection": f"top-scoring detection of the true class at score >= {cfg.score_threshold}",
        "refine": refine,
        # Where the envs' perceiver (EstimatorPerceiver) does otherwise; the hypotheses, the
        # analysis and the mode scorers are the same.
        "differs_from_envs": [
            "detection: the envs take the top detection of any class, down to score 0.1",
            "placement: the envs rest the poses of an object at rest on the table (support_plane)",
            "mode check: the envs render the 4 heaviest modes; the evaluation every mode",
        ],
    }


# ----------------------------------------------------------------------------- reporting
_TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("adi", "ADI [%]", "pct"),
    ("vss", "VSS [%]", "pct"),
    ("add", "ADD [%]", "pct"),
    ("rot_err_deg", "Rot. [deg]", "f1"),
    ("trans_err_mm", "Trans. [mm]", "f1"),
    ("f1", "F1 [%]", "pct"),
    ("ambiguity_accuracy", "Amb. acc. [%]", "pct"),
    ("axis_err_deg", "Axis [deg]", "f1"),
    ("best_hyp_rot_err_deg", "Best hyp. [deg]", "f1"),
    ("spread_deg", "Spread [deg]", "f1"),
    ("log_likelihood", "Log-lik.", "f2"),
    ("images", "Images", "int"),
)


def format_value(value: Any, kind: str) -> str:
    """Table cell: ``pct`` (fraction -> percent, 1 decimal), ``f1``/``f2`` decimals, ``int``;
    None is an en dash."""
    if value is None:
        return "–"
    if kind == "pct":
        return f"{100.0 * value:.1f}"
    if kind == "int":
        return str(int(value))
    return f"{value:.{int(kind[1])}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def per_object_markdown(per_object: Mapping[str, Mapping[str, Any]]) -> str:
    """The ``eval-estimator`` markdown table: one row per object."""
    header = ["Object", *(label for _, label, _ in _TABLE_COLUMNS)]
    rows = [
        [name, *(format_value(m.get(key), kind) for key, _, kind in _TABLE_COLUMNS)]
        for name, m in per_object.items()
    ]
    return markdown_table(header, rows)


# ------------------------------------------------------------------------------ checkpoints
def resolve_checkpoint(spec: str) -> Path:
    """``multi``/``single`` -> the shipped stem; anything else is a path stem (or a
    ``.safetensors``/``.json`` file). Raises FileNotFoundError naming the missing file."""
    from ambigrasp.envs.estimator_perception import CHECKPOINT_DIR

    if spec in SHIPPED_CHECKPOINTS:
        stem = CHECKPOINT_DIR / spec
    else:
        p = Path(spec)
        stem = p.with_suffix("") if p.suffix in (".safetensors", ".json") else p
    for f in (stem.with_suffix(".safetensors"), stem.with_suffix(".json")):
        if not f.is_file():
            what = f"the shipped {spec!r} checkpoint" if spec in SHIPPED_CHECKPOINTS else spec
            raise FileNotFoundError(
                f"checkpoint file {f} does not exist ({what}); allowed: 'multi', 'single' or the "
                "stem of a train-estimator export (<stem>.safetensors + <stem>.json)"
            )
    return stem


def load_for_evaluation(
    spec: str,
    score_threshold: float | None = None,
    mode_check: str | None = None,
    ambiguity_test: str | None = None,
) -> tuple[Estimator, Path]:
    """Load a checkpoint for evaluation, optionally overriding its detection threshold, its
    mode check and its ambiguity test (``mode_check="contour"`` alone also selects the PCA
    test: the render test needs the photometric check's renders)."""
    from ambigrasp.perception.checkpoint import load_estimator

    stem = resolve_checkpoint(spec)
    est = load_estimator(stem)
    changes: dict[str, Any] = {}
    if score_threshold is not None:
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {score_threshold!r}")
        changes["score_threshold"] = float(score_threshold)
    if mode_check is not None:
        changes["mode_check"] = mode_check
        if mode_check == "contour" and ambiguity_test is None:
            changes["ambiguity_test"] = "pca"
    if ambiguity_test is not None:
        changes["ambiguity_test"] = ambiguity_test
    if changes:
        est = est.replace(**changes)
    return est, stem


# -------------------------------------------------------------------------------- figures
def write_figures(
    estimator: Estimator,
    objects: Sequence[str],
    out_dir: str | Path,
    seed: int = 0,
    views_per_object: int = 2,
    single: Estimator | None = None,
    search: int = 12,
) -> list[Path]:
    """Bingham plots and hypothesis overlays of a few test views per object (PNG).

    For each object, up to ``views_per_object`` views among the first ``search`` test indices
    with a detection, preferring one ambiguous and one unambiguous view where both occur:
    ``<object>_<index>_bingham.png`` (:func:`~ambigrasp.perception.plotting.plot_bingham`: the
    hypotheses, the equivalent true rotations as green stars, and the M = 1 estimate of
    ``single`` as a red cross) and ``<object>_<index>_overlay.png``
    (:func:`~ambigrasp.envs.overlay.draw_pose_set`; the camera frame is passed as the world
    with an identity camera pose; the true pose is the white triad).
    """
    from PIL import Image

    from ambigrasp.envs.overlay import draw_pose_set
    from ambigrasp.perception.plotting import plot_bingham

    out = Path(out_dir)
    identity = CameraPose(np.eye(3), np.zeros(3))
    written: list[Path] = []
    for name in objects:
        found = [v for v in iterate_views(estimator, name, range(search), seed) if v.pose_set]
        firsts: dict[bool, AnalysedView] = {}
        for v in found:
            firsts.setdefault(v.record.gt_ambiguous, v)
        chosen = list(firsts.values())[:views_per_object]
        taken = {id(v) for v in chosen}
        chosen += [v for v in found if id(v) not in taken][: views_per_object - len(chosen)]
        chosen.sort(key=lambda v: v.record.index)
        sh: dict[int, PoseSet | None] = {}
        if single is not None:
            wanted = [c.record.index for c in chosen]
            sh = {v.record.index: v.pose_set for v in iterate_views(single, name, wanted, seed)}
        for v in chosen:
            s, ps, rec = v.sample, v.pose_set, v.record
            if ps is None:
                continue
            j = _single_gt_index(s, estimator.class_names.index(name))
            lo, hi = (int(x) for x in s["equivalent_offsets"][j : j + 2])
            single_ps = sh.get(rec.index)
            tag = "ambiguous" if rec.gt_ambiguous else "unambiguous"
            written.append(
                plot_bingham(
                    ps.hypotheses,
                    ground_truth=s["equivalent_quaternions"][lo:hi],
                    single=None if single_ps is None else single_ps.rotation,
                    path=out / f"{name}_{rec.index}_bingham.png",
                    title=(
                        f"{name} (test view {rec.index}, {tag}): M = {ps.num_hypotheses}, "
                        f"{ps.num_modes} mode(s), rot. err. {rec.rot_err_deg:.1f} deg"
                    ),
                )
            )
            t_gt = backproject(s["centers_px"][j], float(s["depths_m"][j]), s["K"])
            img = draw_pose_set(s["image"], ps, s["K"], identity, truth=(t_gt, s["quaternions"][j]))
            path = out / f"{name}_{rec.index}_overlay.png"
            _save_png_atomic(Image.fromarray(img), path)
            written.append(path)
    return written


def _save_png_atomic(image: Any, path: Path) -> None:
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        image.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
