"""Pure evaluation of pose estimates (the seed paper's Sec. 4 metrics), MuJoCo-free.

What ``ambigrasp eval-estimator`` computes once a view has been rendered and analysed: the
symmetry-aware rotation error (continuous symmetries refined in closed form), the Bingham
mixture over a pose set's modes and its log-likelihood of the true rotations (Implicit-PDF's
SYMSOL protocol), the per-view :class:`ViewRecord`, its aggregation (recalls, medians, F1,
ambiguity accuracy, the collapse measures), the reliability tables of Fig. 8, and the markdown
report. Rendering the views and scoring them against the scene's ground truth lives in
:mod:`ambigrasp.envs.estimator_eval`, which re-exports every public name here.

Frames: quaternions are w-x-y-z, object -> OpenCV camera; translations in metres; records
hold degrees and millimetres (report units).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ambigrasp.perception.bingham import Z_FLOOR, Bingham, fit_bingham, normalization_constant
from ambigrasp.perception.metrics import recall_at
from ambigrasp.perception.poseset import PoseSet
from ambigrasp.perception.rotations import _conj, _qmul

__all__ = [
    "ADD_THRESHOLD",
    "DETECTION_IOU",
    "SINGLE_HYPOTHESIS_CONCENTRATION",
    "ViewRecord",
    "aggregate",
    "ambiguity_summary",
    "axis_error_deg",
    "collapse_summary",
    "format_value",
    "markdown_table",
    "mixture_log_likelihood",
    "mixture_log_likelihood_grid",
    "mixture_log_likelihoods",
    "mode_mixture",
    "per_object_markdown",
    "reliability_bins",
    "reliability_table",
    "sigma2_roc_auc",
    "symmetric_rotation_errors",
]


ADD_THRESHOLD = 0.1  # ADD/ADI success below this fraction of the diameter (Hinterstoisser 2012)
DETECTION_IOU = 0.5  # a detection is a true positive at IoU >= this (seed paper, Tab. 3)
SINGLE_HYPOTHESIS_CONCENTRATION = 100.0
"""|z| of the fixed isotropic Bingham ``Z = (-c, -c, -c, 0)`` placed at an M = 1 estimate (one
hypothesis gives no spread to fit). At c = 100 a quaternion coordinate has std 1/sqrt(2c) =
0.07, i.e. ~8 deg of rotation per axis, about the single-hypothesis model's typical error."""
_LOG_SO3_FROM_S3 = math.log(2.0)
"""S^3 double-covers SO(3): a density on S^3 (area 2 pi^2) is half the density on SO(3) with
volume pi^2, Implicit-PDF's convention (uniform = -log(pi^2) = -2.29)."""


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


def mode_mixture(
    pose_set: PoseSet, max_concentration: float | None = None
) -> list[tuple[float, Bingham]]:
    """Bingham mixture over a pose set's modes: ``[(weight, Bingham)]``, weights summing to 1.

    Each mode's Bingham is the maximum-likelihood fit to its member hypotheses
    (:func:`~ambigrasp.perception.bingham.fit_bingham`, concentrations floored at -900; a
    one-member mode is that floor, built directly), its concentrations then clipped to
    ``[-max_concentration, 0]``: the fit describes the members' scatter, which for a few
    (possibly repeated, see ``pose_stage.resample_slots``) hypotheses is far sharper than the
    estimator's error, so the checkpoint calibrates this cap on validation views
    (``AnalysisConfig.density_concentration``, :func:`~.calibration.calibrate_density`).
    With a single hypothesis (M = 1) there is no spread to fit: an isotropic Bingham of
    concentration ``max_concentration`` (default :data:`SINGLE_HYPOTHESIS_CONCENTRATION`) sits
    at the robust rotation. ``None``: no cap (900) for M > 1.
    """
    if max_concentration is not None:
        _check_concentration(max_concentration)
    if pose_set.num_hypotheses == 1:
        c = SINGLE_HYPOTHESIS_CONCENTRATION if max_concentration is None else max_concentration
        return [(1.0, _point_bingham(pose_set.rotation, c))]
    cap = -Z_FLOOR if max_concentration is None else float(max_concentration)
    mixture = []
    for k in range(pose_set.num_modes):
        members = pose_set.hypotheses[pose_set.mode_labels == k]
        weight = float(pose_set.mode_weights[k])
        if len(members) == 1 or np.allclose(np.abs(members @ members[0]), 1.0, atol=1e-12):
            # One point (or one repeated): the ML fit hits the floor on every axis.
            mixture.append((weight, _point_bingham(members[0], cap)))
        else:
            mixture.append((weight, _capped(fit_bingham(members), cap)))
    return mixture


def _check_concentration(c: float) -> None:
    """ValueError unless ``c`` is a Bingham concentration ``|z|`` in [1, 900]."""
    if isinstance(c, bool) or not isinstance(c, (int, float, np.floating)) or not 1 <= c <= 900:
        raise ValueError(f"max_concentration={c!r}; allowed: a number in [1, {-Z_FLOOR:g}]")


def _capped(bingham: Bingham, max_concentration: float) -> Bingham:
    """``bingham`` with its concentrations clipped to ``[-max_concentration, 0]`` (same axes)."""
    z = np.maximum(bingham.Z, -float(max_concentration))
    if np.array_equal(z, bingham.Z):
        return bingham
    return Bingham(M=bingham.M, Z=z)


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


_LOG_UNIFORM_SO3 = -math.log(math.pi**2)
"""Log-density of the uniform distribution on SO(3) (volume pi^2): -2.29."""


def _check_uniform_weight(w: float) -> None:
    """ValueError unless ``w`` is a mixing weight in [0, 1)."""
    if isinstance(w, bool) or not isinstance(w, (int, float, np.floating)) or not 0 <= w < 1:
        raise ValueError(f"uniform_weight={w!r}; allowed: a number in [0, 1)")


def mixture_log_likelihood(
    pose_set: PoseSet,
    rotations: np.ndarray,
    max_concentration: float | None = None,
    uniform_weight: float = 0.0,
) -> float:
    """Mean log-density on SO(3) of ``rotations (G, 4)`` under the pose set's density: the
    mode mixture (:func:`mode_mixture` with ``max_concentration``, the checkpoint's calibrated
    ``AnalysisConfig.density_concentration`` of the class), mixed with weight
    ``uniform_weight`` (the class's calibrated ``density_uniform_weight``) with the uniform
    density on SO(3): ``p = (1 - w) p_modes + w / pi^2``.

    The uniform part is the estimator's calibrated miss rate: a true pose that no mode covers
    (one of the cube's 24 left out, a wrong side of the cylinder) scores ``log(w) - 2.29``
    instead of the tail of a sharp Bingham (often below -50), so a few misses no longer decide
    the mean, and the modes can be as sharp as the covered poses deserve.

    The density is :func:`mode_mixture` (on S^3) times 2, i.e. with respect to SO(3) of
    volume pi^2, so a uniform density scores -log(pi^2) = -2.29 (Implicit-PDF's convention).
    Pass all of a view's equivalent ground-truth rotations to score a density that should
    cover every one of them (Implicit-PDF's SYMSOL protocol), or the annotated pose alone.
    """
    grid = mixture_log_likelihood_grid(pose_set, rotations, [max_concentration], [uniform_weight])
    return float(grid[0, 0])


def mixture_log_likelihoods(
    pose_set: PoseSet, rotations: np.ndarray, concentrations: Sequence[float | None]
) -> np.ndarray:
    """:func:`mixture_log_likelihood` for each of ``concentrations`` without the uniform part,
    fitting the modes once; returns ``(len(concentrations),)``."""
    return mixture_log_likelihood_grid(pose_set, rotations, concentrations, [0.0])[:, 0]


def mixture_log_likelihood_grid(
    pose_set: PoseSet,
    rotations: np.ndarray,
    concentrations: Sequence[float | None],
    uniform_weights: Sequence[float],
) -> np.ndarray:
    """:func:`mixture_log_likelihood` for every ``(concentration, uniform weight)`` pair of
    the calibration's grid, fitting the modes once; returns
    ``(len(concentrations), len(uniform_weights))``."""
    g = np.asarray(rotations, dtype=np.float64).reshape(-1, 4)
    for c in concentrations:
        if c is not None:
            _check_concentration(c)
    for w in uniform_weights:
        _check_uniform_weight(w)
    if pose_set.num_hypotheses == 1:
        mixtures = [mode_mixture(pose_set, c) for c in concentrations]
    else:
        base = mode_mixture(pose_set)
        mixtures = [
            base if c is None else [(w, _capped(b, c)) for w, b in base] for c in concentrations
        ]
    out = np.empty((len(mixtures), len(uniform_weights)))
    for i, mixture in enumerate(mixtures):
        logs = [math.log(w) + b.log_pdf(g) for w, b in mixture if w > 0]
        stacked = np.stack(logs)
        top = stacked.max(axis=0)
        log_modes = top + np.log(np.exp(stacked - top).sum(axis=0)) + _LOG_SO3_FROM_S3
        for j, w in enumerate(uniform_weights):
            if w == 0:
                log_mix = log_modes
            else:
                log_mix = np.logaddexp(math.log1p(-w) + log_modes, math.log(w) + _LOG_UNIFORM_SO3)
            out[i, j] = float(np.mean(log_mix))
    return out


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
