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

The metrics, the records and their aggregation are MuJoCo-free and live in
:mod:`ambigrasp.perception.evaluation`; this module renders the views, scores them against the
scene's ground truth (:func:`score_view`) and re-exports every public name of that module.

The CNN runs one image at a time: the render-based mode check and the VSS renders need the
scene state (camera jitter, lights, colours) of that very sample, which the next sample
overwrites, and the network's ~5 ms per image is small next to the renders.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambigrasp.envs.camera import CameraPose
from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
from ambigrasp.envs.ground_truth import CANDIDATE_STEP_RAD
from ambigrasp.envs.objects import OBJECT_NAMES, ObjectModel, load_object
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.perception.ambiguity import singular_values
from ambigrasp.perception.collapse import VALID_TOLERANCE_DEG, collapse_stats

# The pure evaluation (records, aggregation, reliability, rotation errors, mixture
# likelihood, markdown) lives in perception.evaluation; its public names stay importable here.
from ambigrasp.perception.evaluation import (
    ADD_THRESHOLD,
    DETECTION_IOU,
    SINGLE_HYPOTHESIS_CONCENTRATION,
    ViewRecord,
    aggregate,
    ambiguity_summary,
    axis_error_deg,
    collapse_summary,
    format_value,
    markdown_table,
    mixture_log_likelihood,
    mode_mixture,
    per_object_markdown,
    reliability_bins,
    reliability_table,
    sigma2_roc_auc,
    symmetric_rotation_errors,
)
from ambigrasp.perception.inference import Estimator, RawDetection
from ambigrasp.perception.metrics import add, adi, detection_f1, vss
from ambigrasp.perception.model import MODE_CHECKS
from ambigrasp.perception.poseset import ModeCheck, ModeScorer, PoseSet, backproject
from ambigrasp.perception.rotations import quat_to_matrix
from ambigrasp.perception.verify import ContourVerifier

if TYPE_CHECKING:
    from ambigrasp.perception.data import Sample

__all__ = [
    "ADD_THRESHOLD",
    "DETECTION_IOU",
    "SHIPPED_CHECKPOINTS",
    "SINGLE_HYPOTHESIS_CONCENTRATION",
    "AnalysedView",
    "EvaluationResult",
    "PoseRenderer",
    "ViewRecord",
    "aggregate",
    "ambiguity_summary",
    "axis_error_deg",
    "collapse_summary",
    "continuous_axis_cam",
    "evaluate_estimator",
    "evaluation_settings",
    "format_value",
    "iterate_views",
    "load_for_evaluation",
    "markdown_table",
    "mixture_log_likelihood",
    "mode_mixture",
    "per_object_markdown",
    "reliability_bins",
    "reliability_table",
    "resolve_checkpoint",
    "score_view",
    "sigma2_roc_auc",
    "symmetric_rotation_errors",
    "write_figures",
]

SHIPPED_CHECKPOINTS = ("multi", "single")


# ------------------------------------------------------------------- ground-truth scoring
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


def score_view(
    obj: ObjectModel,
    sample: Mapping[str, Any],
    detections: Sequence[RawDetection],
    pose_set: PoseSet | None,
    class_id: int,
    index: int = 0,
    masks: tuple[np.ndarray, np.ndarray] | None = None,
    density_concentration: float | None = None,
    density_uniform_weight: float = 0.0,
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
        density_concentration: the mixture density's concentration cap for the log-likelihood
            (the checkpoint's ``AnalysisConfig.density_concentration_of(class_id)``; None:
            uncalibrated, see :func:`mode_mixture`).
        density_uniform_weight: the density's uniform part (the checkpoint's
            ``AnalysisConfig.density_uniform_weight_of(class_id)``; see
            :func:`mixture_log_likelihood`).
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
    record = functools.partial(
        ViewRecord, object=obj.name, index=index, tp=tp, fp=fp, fn=fn, diameter_m=obj.diameter_m
    )
    nan = float("nan")
    if pose_set is None:
        return record(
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
    mode_scores = pose_set.mode_scores
    assert mode_scores is not None  # PoseSet fills it on construction (NaN: not checked)
    return record(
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
        log_likelihood=mixture_log_likelihood(
            pose_set, eq, density_concentration, density_uniform_weight
        ),
        rotation_std_deg=math.degrees(pose_set.rotation_std_rad),
        num_modes=pose_set.num_modes,
        mode_score=float(mode_scores[pose_set.best_mode]),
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


# ------------------------------------------------------------------------- rendering views
class PoseRenderer:
    """Renders one object at camera-frame poses in the sampler's current scene.

    Placement, renders and refinement are the envs' own (:class:`ScenePoser`, which
    :class:`~ambigrasp.envs.estimator_perception.EstimatorPerceiver` uses too): a scratch
    ``MjData`` copies the scene state (so camera jitter, lights and colours are the sample's),
    the object is moved to the pose, and the sampler's renderer draws it. The scene itself is
    never touched.
    """

    def __init__(self, sampler: SceneSampler):
        self.scene = sampler.scene
        self.renderer = sampler.renderer
        self.poser = ScenePoser(self.scene, self.renderer)

    def mask(self, name: str, q_cam: np.ndarray, t_cam: np.ndarray, cam: CameraPose) -> np.ndarray:
        """Boolean ``(H, W)`` silhouette of ``name`` (visible parts) at the pose."""
        return self.poser.silhouette(name, self.poser.place_in_camera(name, q_cam, t_cam, cam))

    def edge_scores(
        self, image: np.ndarray, cam: CameraPose, name: str, quats: np.ndarray, ts: np.ndarray
    ) -> np.ndarray:
        """Edge agreement of ``image`` with the silhouette at each pose: the envs' contour
        check, ``edge_score(image, mask, mask)`` (``perception.verify.ContourVerifier``), on
        silhouettes drawn as the envs draw them (without the table), full-image."""
        q_world, t_world = self.poser.world_poses(cam, quats, ts)
        verifier = ContourVerifier(image)
        scores = np.zeros(len(quats))
        for k, (q, t) in enumerate(zip(q_world, t_world, strict=True)):
            state = self.poser.place(name, q, t)
            scores[k] = verifier.score(self.poser.silhouette(name, state, movable_only=True))
        return scores

    def photometric_check(
        self, image: np.ndarray, cam: CameraPose, name: str, quats: np.ndarray, ts: np.ndarray
    ) -> ModeCheck:
        """The photometric mode check (:meth:`ScenePoser.photometric_check`): the scene
        rendered with the object at each pose, scored against ``image``, and the renders'
        agreement with each other (the render-equivalence ambiguity test)."""
        return self.poser.photometric_check(image, name, *self.poser.world_poses(cam, quats, ts))

    def refine(self, image: np.ndarray, cam: CameraPose, name: str, pose_set: PoseSet) -> PoseSet:
        """``pose_set`` (camera frame) with its robust pose refined by render-and-compare
        (:meth:`ScenePoser.refine`, the envs' refinement)."""
        return self.poser.refine(image, cam, name, pose_set)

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

    sample: Sample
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
) -> Iterator[AnalysedView]:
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
    density_conc = cfg.analysis.density_concentration_of(class_id)
    density_uniform = cfg.analysis.density_uniform_weight_of(class_id)
    sampler = SceneSampler(
        DatasetConfig(objects=(name,), image_size=cfg.image_size, max_objects=1, ground_truth=True)
    )
    try:
        view = PoseRenderer(sampler)
        for i in indices:
            s = sampler.sample(seed, split, int(i))
            image = s["image"]
            cam = sampler.renderer.camera_pose(sampler.scene.data)
            roi = sampler.roi_renderer if estimator.roi_size else None
            dets = estimator.detect(image, s["K"], roi_renderer=roi)[0]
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
            rec = score_view(
                obj, s, dets, ps, class_id, int(i), masks, density_conc, density_uniform
            )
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


def _pose_source(estimator: Estimator) -> str:
    """Where the hypotheses come from: the SSD's pose branch, or the pose stage on crops of the
    perception image or on native renders of each detection's window."""
    if estimator.pose_stage is None:
        return "SSD pose branch"
    if estimator.roi_size:
        return f"window pose stage ({estimator.roi_size} px window renders)"
    return "crop pose stage (crops of the perception image)"


def evaluation_settings(estimator: Estimator, refine: bool = False) -> dict[str, Any]:
    """The settings an evaluation ran with, recorded in its JSON: the pose source, the mode
    check, the ambiguity test and its threshold, the density's calibrated concentration cap
    and uniform weight per class (None: uncalibrated), and the detection rule."""
    cfg = estimator.config
    return {
        "pose_source": _pose_source(estimator),
        "num_hypotheses": estimator.num_hypotheses,
        "mode_check": cfg.mode_check,
        "ambiguity_test": cfg.ambiguity_test,
        "ambiguity_threshold": cfg.ambiguity_threshold,
        "equivalence_threshold": cfg.equivalence_threshold,
        "cluster_unambiguous": cfg.cluster_unambiguous,
        "density_concentration": dict(
            zip(cfg.class_names, cfg.analysis.density_concentration, strict=True)
        )
        if cfg.analysis.density_concentration
        else None,
        "density_uniform_weight": dict(
            zip(cfg.class_names, cfg.analysis.density_uniform_weight, strict=True)
        )
        if cfg.analysis.density_uniform_weight
        else None,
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
    import io

    from ambigrasp.fileio import write_bytes_atomic

    buf = io.BytesIO()
    image.save(buf, format="PNG")
    write_bytes_atomic(path, buf.getvalue())
