"""``ambigrasp train-estimator``: train on rendered shards or on the fly, calibrate, export.

Training itself is :func:`ambigrasp.perception.train.train` (MuJoCo-free); this module feeds it
renders of the tabletop scene and, after training, calibrates the ambiguity threshold of
Algorithm 1 on validation renders with ground-truth ambiguity labels (the paper picked its
sigma threshold by hand) and records it in the exported checkpoint's config.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np

from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
from ambigrasp.envs.objects import OBJECT_NAMES

# The MuJoCo-free threshold calibration lives in perception.calibration; every name of it
# stays importable here (the noqa'd ones are only re-exported).
from ambigrasp.perception.calibration import (
    SPLIT_LIMIT,  # noqa: F401
    THRESHOLD_FLOOR,  # noqa: F401
    ambiguity_statistics,  # noqa: F401
    calibrate,
    calibrate_threshold,
)
from ambigrasp.perception.checkpoint import load_estimator, save_estimator
from ambigrasp.perception.config import DEFAULT_POSE_HIDDEN, EstimatorConfig
from ambigrasp.perception.data import OnTheFlyDataset, ShardDataset
from ambigrasp.perception.train import EstimatorTrainConfig, train

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ambigrasp.perception.data import SampleSequence
    from ambigrasp.perception.inference import Estimator
    from ambigrasp.perception.poseset import ModeScorer

VAL_SEED_OFFSET = 1_000_003  # on-the-fly validation scenes never coincide with training ones

CalibrationTest = Literal["pca", "render", "both"]
"""What :func:`calibrate_checkpoint` calibrates: the paper's PCA test, the render test (with
the photometric mode check), or both (the PCA test and contour check staying the default)."""
CALIBRATION_TESTS: tuple[str, ...] = get_args(CalibrationTest)


@dataclass(frozen=True)
class EstimatorRun:
    """Where ``train-estimator`` reads its data and writes its run (the field docstrings are
    its ``--help``); the training itself is an
    :class:`~ambigrasp.perception.train.EstimatorTrainConfig`."""

    data: str | None = None
    """Training shards (render-dataset); None: render scenes on the fly."""
    val: str | None = None
    """Validation shards with ground truth (they calibrate the ambiguity threshold); None:
    render them on the fly."""
    on_the_fly_images: int = 20000
    """Distinct scenes cycled through when training on the fly."""
    out: str = "runs/estimator"
    """Run folder (metrics, checkpoints, the export ``estimator.*``)."""
    export: str | None = None
    """Also write the final estimator to this stem."""
    resume: bool = False
    """Continue from the run folder's last checkpoint."""

    def __post_init__(self) -> None:
        if (
            isinstance(self.on_the_fly_images, bool)
            or not isinstance(self.on_the_fly_images, int)
            or self.on_the_fly_images < 1
        ):
            raise ValueError(
                f"on_the_fly_images={self.on_the_fly_images!r}; allowed: an integer >= 1"
            )
        if not isinstance(self.out, str) or not self.out:
            raise ValueError(f"out={self.out!r}; allowed: a non-empty folder path")
        if not isinstance(self.resume, bool):
            raise ValueError(f"resume={self.resume!r}; allowed: True or False")


def scene_estimator_config(
    num_hypotheses: int | None = None, pose_hidden: tuple[int, ...] = DEFAULT_POSE_HIDDEN
) -> EstimatorConfig:
    """The architecture ``train-estimator`` trains: one class per object of the scene library
    (:data:`~ambigrasp.envs.objects.OBJECT_NAMES`), the default analysis settings (calibrated
    after training); ``num_hypotheses`` None keeps :class:`EstimatorConfig`'s M."""
    kwargs: dict[str, Any] = {} if num_hypotheses is None else {"num_hypotheses": num_hypotheses}
    return EstimatorConfig(
        num_classes=len(OBJECT_NAMES),
        class_names=OBJECT_NAMES,
        pose_hidden=tuple(pose_hidden),
        **kwargs,
    )


def render_equivalence_statistics(
    estimator: Estimator, views_per_object: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The render-equivalence statistic (``poseset.equivalence_statistic``) of the top
    detection in ``views_per_object`` validation-split views of each object the estimator
    knows (single-object scenes rendered on the fly, never the test split), with the
    photometric mode check; returns the statistics, the true ambiguity labels and the
    object names."""
    from ambigrasp.envs.estimator_eval import _single_gt_index, iterate_views
    from ambigrasp.perception.poseset import ModeCheck, equivalence_statistic

    est = estimator.replace(mode_check="photometric", ambiguity_test="render")
    stats, labels, names = [], [], []
    for name in est.class_names:
        if name not in OBJECT_NAMES:
            continue
        seen: list[object] = []

        def hook(scorer: ModeScorer, seen: list[object] = seen) -> ModeScorer:
            def recorded(modes: np.ndarray, translations: np.ndarray) -> ArrayLike | ModeCheck:
                out = scorer(modes, translations)
                seen.append(out)
                return out

            return recorded

        cid = est.class_names.index(name)
        views = iterate_views(
            est, name, range(views_per_object), seed, split="val", scorer_hook=hook
        )
        for view in views:
            ps = view.pose_set
            if ps is None:
                continue
            check = seen[-1]
            assert isinstance(check, ModeCheck) and check.similarity is not None
            stats.append(equivalence_statistic(ps.modes, ps.best_mode, check.similarity))
            labels.append(bool(view.sample["ambiguous"][_single_gt_index(view.sample, cid)]))
            names.append(name)
    return np.asarray(stats), np.asarray(labels, dtype=bool), np.asarray(names)


def calibrate_render_test(
    estimator: Estimator, views_per_object: int, seed: int = 0
) -> tuple[EstimatorConfig, dict[str, Any]]:
    """Switch an estimator to the photometric mode check and the render-equivalence
    ambiguity test, with ``equivalence_threshold`` set to the value of best balanced accuracy
    on validation views (:func:`render_equivalence_statistics`); returns the new config and
    the figures that set it. Needs M > 1 (one hypothesis gives one mode)."""
    if estimator.num_hypotheses < 2:
        raise ValueError(
            f"the render test compares modes; this estimator has M = {estimator.num_hypotheses}, "
            "allowed: M >= 2"
        )
    if not isinstance(views_per_object, int) or views_per_object < 1:
        raise ValueError(f"views_per_object={views_per_object!r}; allowed: an int >= 1")
    stats, labels, names = render_equivalence_statistics(estimator, views_per_object, seed)
    if len(stats) == 0:
        raise ValueError("no validation view had a detection; cannot calibrate the render test")
    threshold, bal_acc = calibrate_threshold(stats, labels)
    pred = stats > threshold
    calibrated = estimator.config.with_analysis(
        mode_check="photometric", ambiguity_test="render", equivalence_threshold=threshold
    )
    metrics = {
        "equivalence_threshold": threshold,
        "equivalence_balanced_accuracy_val": bal_acc,
        "equivalence_accuracy_unambiguous_val": float(np.mean(~pred[~labels]))
        if (~labels).any()
        else None,
        "equivalence_accuracy_ambiguous_val": float(np.mean(pred[labels]))
        if labels.any()
        else None,
        "equivalence_accuracy_per_object_val": {
            str(n): float(np.mean(pred[names == n] == labels[names == n]))
            for n in dict.fromkeys(names.tolist())
        },
        "equivalence_calibration_views": int(len(stats)),
        "equivalence_calibration_seed": int(seed),
    }
    return calibrated, metrics


def calibrate_checkpoint(
    stem: str | Path,
    data: SampleSequence,
    limit: int,
    command: str | None = None,
    ambiguity_test: CalibrationTest = "pca",
    views_per_object: int = 40,
) -> dict[str, Any]:
    """Re-run :func:`calibrate` on an exported estimator and rewrite it in place (atomically;
    the same weights, the new config). With ``ambiguity_test="render"`` the render test is
    then calibrated on ``views_per_object`` validation views per object
    (:func:`calibrate_render_test`); the PCA threshold stays calibrated as well. ``"both"``
    calibrates both and keeps the paper's contour check and PCA test as the default.
    ``command`` is recorded as ``calibration_command``."""
    if not isinstance(limit, int) or limit < 1:
        raise ValueError(f"limit must be an int >= 1 (validation images), got {limit!r}")
    if ambiguity_test not in CALIBRATION_TESTS:
        raise ValueError(f"ambiguity_test={ambiguity_test!r}; allowed: {list(CALIBRATION_TESTS)}")
    est = load_estimator(stem)
    if est.roi_size:
        from ambigrasp.envs.dataset import ReRenderedShards

        data = ReRenderedShards(data, est.roi_size)
    calibrated, figures = calibrate(est, data, limit)
    if ambiguity_test in ("render", "both"):
        pca_only = calibrated.with_analysis(mode_check="contour", ambiguity_test="pca")
        from ambigrasp.perception.inference import Estimator

        calibrated, render_figures = calibrate_render_test(
            Estimator(est.model, pca_only, pose_stage=est.pose_stage), views_per_object
        )
        figures = {**figures, **render_figures}
        if ambiguity_test == "both":
            # Both thresholds calibrated; the paper's contour check and PCA test stay the
            # checkpoint's default, the render test one override away (mode_check=photometric).
            calibrated = calibrated.with_analysis(mode_check="contour", ambiguity_test="pca")
    else:
        calibrated = calibrated.with_analysis(mode_check="contour", ambiguity_test="pca")
    meta = Path(stem).with_suffix(".json")
    doc = json.loads(meta.read_text())
    metrics = {**doc.get("metrics", {}), **figures}
    if command is not None:
        metrics["calibration_command"] = command
    kept = {k: doc[k] for k in ("detector_command", "detector_metrics") if k in doc}
    save_estimator(
        est, calibrated, Path(stem), metrics=metrics, command=doc.get("command"), extra=kept
    )
    return figures


def run_training(
    train_cfg: EstimatorTrainConfig,
    est_cfg: EstimatorConfig | None = None,
    run: EstimatorRun | None = None,
    *,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """``train-estimator``: train on ``run``'s shards (or scenes rendered on the fly), then
    calibrate Algorithm 1 on the validation data (:func:`calibrate`) and export.

    Args:
        train_cfg: the training settings (e.g. :func:`~ambigrasp.perception.train.preset`).
        est_cfg: the architecture; default :func:`scene_estimator_config` (its M replaced by
            ``train_cfg.num_hypotheses`` when that is set).
        run: data and output folders; default :class:`EstimatorRun`'s.
        progress: show a progress bar.
        command: the command line recorded in the export (None: this process's ``sys.argv``).

    Returns:
        :func:`~ambigrasp.perception.train.train`'s result with the calibration figures; under
        torchrun rank 0 alone calibrates and exports.
    """
    est_cfg = scene_estimator_config() if est_cfg is None else est_cfg
    run = EstimatorRun() if run is None else run
    samplers: list[SceneSampler] = []
    if run.data:
        train_data: ShardDataset | OnTheFlyDataset = ShardDataset(run.data)
    else:
        sampler = SceneSampler(DatasetConfig(image_size=est_cfg.image_size))
        samplers.append(sampler)
        train_data = OnTheFlyDataset(sampler, run.on_the_fly_images, train_cfg.seed)
    if run.val:
        val_data: ShardDataset | OnTheFlyDataset = ShardDataset(run.val)
    else:
        vsampler = SceneSampler(DatasetConfig(image_size=est_cfg.image_size, ground_truth=True))
        samplers.append(vsampler)
        val_data = OnTheFlyDataset(
            vsampler, max(train_cfg.val_images, 32), train_cfg.seed + VAL_SEED_OFFSET
        )
    try:
        result = train(
            train_cfg,
            est_cfg,
            train_data,
            val_data,
            run.out,
            resume=run.resume,
            progress=progress,
            command=command,
        )
        if result.get("interrupted") or result.get("rank", 0) != 0:
            return result  # under torchrun rank 0 alone calibrates and exports
        out = Path(run.out)
        est = load_estimator(out / "estimator")
        calibrated, figures = calibrate(est, val_data, train_cfg.val_images)
        doc = json.loads((out / "estimator.json").read_text())
        metrics = {**doc.get("metrics", {}), **figures}
        targets = [out / "estimator"] + ([Path(run.export)] if run.export else [])
        for stem in targets:
            save_estimator(est, calibrated, stem, metrics=metrics, command=doc.get("command"))
        result.update(figures)
        return result
    finally:
        for s in samplers:
            s.close()
