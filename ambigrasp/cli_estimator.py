"""``ambigrasp render-dataset``, ``train-estimator``, ``train-pose-stage``,
``calibrate-estimator`` and ``eval-estimator``: the command line of the pose estimator."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ambigrasp.cli_common import int_list, nonneg_int, parse_objects, pos_int, unit_interval
from ambigrasp.fileio import write_json_atomic

if TYPE_CHECKING:  # imported where used: the CLI starts without torch or MuJoCo
    from ambigrasp.envs.estimator_training import EstimatorRun
    from ambigrasp.perception.config import EstimatorConfig
    from ambigrasp.perception.train import EstimatorTrainConfig


def _cmd_render_dataset(args: argparse.Namespace) -> int:
    from ambigrasp.envs.dataset import DatasetConfig, default_cache_dir, render_dataset

    folder = (
        args.split
        + ("-pairs" if args.pair_turn_deg > 0 else "")
        + (f"-roi{args.roi_size}" if args.roi_size else "")
    )
    out = Path(args.out) if args.out else default_cache_dir() / f"dataset-seed{args.seed}" / folder
    try:
        cfg = DatasetConfig(
            objects=tuple(args.objects),
            image_size=args.image_size,
            max_objects=min(args.max_objects, len(args.objects)),
            ground_truth=args.ground_truth or args.split != "train",
            pair_turn_deg=args.pair_turn_deg,
            roi_size=args.roi_size,
            roi_context=args.roi_context,
            roi_margin=args.roi_margin,
        )
        result = render_dataset(
            out,
            args.split,
            args.num_images,
            args.seed,
            cfg,
            args.shard_size,
            progress=not args.quiet,
        )
    except ValueError as exc:
        print(f"render-dataset: {exc}", file=sys.stderr)
        return 2
    print(f"rendered {args.num_images} {args.split} images (seed {args.seed}) into {out}")
    if args.json:
        write_json_atomic(args.json, result)
    return 0


def add_render_dataset(sub: argparse._SubParsersAction) -> None:
    """Register ``render-dataset`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser(
        "render-dataset", help="render estimator training/evaluation shards (outside the repo)"
    )
    p.add_argument("--split", default="train", choices=["train", "val", "test"])
    p.add_argument("--num-images", type=pos_int, default=1000)
    p.add_argument(
        "--seed", type=nonneg_int, default=0, help="dataset seed; splits never share a scene"
    )
    p.add_argument("--objects", type=parse_objects, default="all", help="'all' or a comma list")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--max-objects", type=int, default=3, help="objects per scene: 1..this")
    p.add_argument("--shard-size", type=int, default=500)
    p.add_argument(
        "--ground-truth",
        action="store_true",
        help="add ambiguity labels/equivalent poses/masks (always on for val/test)",
    )
    p.add_argument(
        "--pair-turn-deg",
        type=float,
        default=0.0,
        help="render each scene twice, the objects turned about their vertical by up to this "
        "(degrees) the second time: pairs for train-pose-stage --consistency-weight "
        "(default: 0, no pairs)",
    )
    p.add_argument(
        "--roi-size",
        type=int,
        default=0,
        help="add a region-of-interest render of each object's window at this many px (the "
        "data of a pose stage trained with --roi-size; default: 0, none)",
    )
    p.add_argument(
        "--roi-context",
        type=float,
        default=1.25,
        help="with --roi-size: the pose stage's crop context (default: 1.25)",
    )
    p.add_argument(
        "--roi-margin",
        type=float,
        default=0.15,
        help="with --roi-size: the window's margin around the crop, a fraction of its side "
        "(>= box_jitter / 2 + box_jitter / context of train-pose-stage; default: 0.15, "
        "train-pose-stage's --roi-margin)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="default: $AMBIGRASP_CACHE/dataset-seed<S>/<split> (<split>-pairs with pairs, "
        "-roi<S> with --roi-size)",
    )
    p.add_argument("--json", default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_render_dataset)


def _check_device_args(command: str, device: str, amp: str) -> str | None:
    """The error of a --device/--amp pair on this machine, or None (checked before any data
    is loaded or rendered)."""
    from ambigrasp.perception.device import resolve_amp, resolve_device

    try:
        resolve_amp(amp, resolve_device(device))
    except ValueError as exc:
        return f"{command}: {exc}"
    return None


def _train_estimator_configs(
    args: argparse.Namespace,
) -> tuple[EstimatorTrainConfig, EstimatorConfig, EstimatorRun]:
    """The typed configs of ``train-estimator``'s flags: the training (``--preset`` with the
    given flags replaced), the architecture and the run's folders."""
    from ambigrasp.envs.estimator_training import EstimatorRun, scene_estimator_config
    from ambigrasp.perception.config import DEFAULT_POSE_HIDDEN
    from ambigrasp.perception.config_flags import config_from_args
    from ambigrasp.perception.train import EstimatorTrainConfig, preset

    train_cfg = config_from_args(args, EstimatorTrainConfig, base=preset(args.preset))
    pose_hidden = DEFAULT_POSE_HIDDEN if args.pose_hidden is None else args.pose_hidden
    est_cfg = scene_estimator_config(pose_hidden=pose_hidden)
    return train_cfg, est_cfg, config_from_args(args, EstimatorRun)


def _cmd_train_estimator(args: argparse.Namespace) -> int:
    import shlex

    from ambigrasp.envs.estimator_training import run_training

    try:
        train_cfg, est_cfg, run = _train_estimator_configs(args)
    except ValueError as exc:
        print(f"train-estimator: {exc}", file=sys.stderr)
        return 2
    error = _check_device_args("train-estimator", train_cfg.device, train_cfg.amp)
    if error is not None:
        print(error, file=sys.stderr)
        return 2
    command = (
        "ambigrasp " + shlex.join(sys.argv[1:]) if sys.argv and "ambigrasp" in sys.argv[0] else None
    )
    result = run_training(train_cfg, est_cfg, run, progress=not args.quiet, command=command)
    if result.get("rank", 0) != 0:
        return 0 if not result.get("interrupted") else 130  # rank 0 reports for the run
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, dict)}, indent=2))
    if args.json:
        write_json_atomic(args.json, result)
    return 0 if not result.get("interrupted") else 130


def add_train_estimator(sub: argparse._SubParsersAction) -> None:
    """Register ``train-estimator`` on the ``ambigrasp`` parser's subcommands."""
    from ambigrasp.envs.estimator_training import EstimatorRun
    from ambigrasp.perception.config_flags import add_config_arguments
    from ambigrasp.perception.train import PRESETS, EstimatorTrainConfig

    p = sub.add_parser(
        "train-estimator",
        help="train the multi-hypothesis detector/pose estimator",
        description="Train the estimator, calibrate Algorithm 1 on validation renders and "
        "export it. Every training flag is a field of EstimatorTrainConfig "
        "(ambigrasp.perception.train): --preset picks the values, the flags given replace them.",
    )
    p.add_argument(
        "--preset",
        default="default",
        choices=list(PRESETS),
        help="the training values the flags below replace (default: default)",
    )
    p.add_argument(
        "--pose-hidden",
        type=int_list,
        default=None,
        metavar="W1,W2",
        help="hidden layer widths of the pose branch's per-cell MLP (default: the shipped "
        "checkpoints', perception.model.DEFAULT_POSE_HIDDEN = 256,256; 'none' = a linear "
        "predictor)",
    )
    training = p.add_argument_group("training (EstimatorTrainConfig)")
    add_config_arguments(
        training,
        EstimatorTrainConfig,
        exclude=("preset",),
        aliases={"num_hypotheses": ["--hypotheses"]},
        base=PRESETS["default"],
        base_label="--preset default",
    )
    add_config_arguments(p.add_argument_group("data and outputs (EstimatorRun)"), EstimatorRun)
    p.add_argument("--json", default=None, help="also write the result as JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train_estimator)


def _cmd_train_pose_stage(args: argparse.Namespace) -> int:
    import shlex
    import sys

    from ambigrasp.envs.estimator_eval import resolve_checkpoint
    from ambigrasp.perception.checkpoint import export_with_pose_stage
    from ambigrasp.perception.train_pose_stage import PoseStageTrainConfig, train_pose_stage

    values = {
        name: getattr(args, name)
        for name in PoseStageTrainConfig.__dataclass_fields__
        if getattr(args, name) is not None
    }
    cfg = PoseStageTrainConfig(**values)
    error = _check_device_args("train-pose-stage", cfg.device, cfg.amp)
    if error is not None:
        print(error, file=sys.stderr)
        return 2
    # The export's detector is read after training: check it names a checkpoint first.
    detector = resolve_checkpoint(args.detector) if args.export else None
    net, last = train_pose_stage(
        args.data, args.val, args.out, cfg, log=(lambda _m: None) if args.quiet else print
    )
    if "val" not in last:
        return 0  # a torchrun rank other than 0: rank 0 validates, exports and reports
    result: dict[str, Any] = {"out": args.out, "train_config": cfg.__dict__, **last}
    if args.export:
        assert detector is not None  # resolved above whenever --export is given
        command = "ambigrasp " + shlex.join(sys.argv[1:]) if "ambigrasp" in sys.argv[0] else None
        paths = export_with_pose_stage(
            detector,
            net,
            args.export,
            metrics={
                "pose_stage_val": last["val"],
                "pose_stage_train_config": cfg.__dict__,
                "pose_stage_data": {
                    "train": (
                        _shard_summary(args.data[0])
                        if len(args.data) == 1
                        else [_shard_summary(d) for d in args.data]
                    ),
                    "val": _shard_summary(args.val),
                },
            },
            command=command,
        )
        result["exported"] = [str(p) for p in paths]
    overall = last["val"]["overall"]
    print(json.dumps({"step": last["step"], "overall": overall}, indent=2))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


_SHARD_SUMMARY_KEYS = (
    "split", "seed", "count", "first_index", "image_size", "max_objects", "ground_truth",
    "pair_turn_deg", "roi_size", "roi_context", "roi_margin",
)  # fmt: skip


def _shard_summary(directory: str) -> dict[str, Any]:
    """What a shard directory's ``meta.json`` says about its scenes (recorded in an export,
    so that a checkpoint names the data it was trained and validated on)."""
    from ambigrasp.perception.data import read_meta

    meta = read_meta(directory)
    return {"dir": str(directory), **{k: meta[k] for k in _SHARD_SUMMARY_KEYS if k in meta}}


def add_train_pose_stage(sub: argparse._SubParsersAction) -> None:
    """Register ``train-pose-stage`` on the ``ambigrasp`` parser's subcommands."""
    from ambigrasp.perception.config_flags import add_config_arguments
    from ambigrasp.perception.train_pose_stage import PoseStageTrainConfig

    p = sub.add_parser(
        "train-pose-stage",
        help="train the object-centric crop pose stage (M hypotheses per class) and export it "
        "with a detector",
    )
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        help="training shards (render-dataset): one directory, or several trained on as one "
        "set (the same classes and --roi-* settings)",
    )
    p.add_argument("--val", required=True, help="validation shards with ground truth")
    p.add_argument("--out", default="runs/pose_stage", help="run folder (metrics, checkpoints)")
    p.add_argument(
        "--detector",
        default="multi",
        help="estimator whose detector (boxes, classes, projected centres) the export keeps",
    )
    p.add_argument("--export", default=None, help="write detector + pose stage to this stem")
    add_config_arguments(
        p.add_argument_group("training (PoseStageTrainConfig)"), PoseStageTrainConfig
    )
    p.add_argument("--json", default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_train_pose_stage)


def _cmd_calibrate_estimator(args: argparse.Namespace) -> int:
    import shlex
    import sys

    from ambigrasp.envs.estimator_eval import resolve_checkpoint
    from ambigrasp.envs.estimator_training import calibrate_checkpoint
    from ambigrasp.perception.data import ShardDataset

    stem = resolve_checkpoint(args.checkpoint)
    command = "ambigrasp " + shlex.join(sys.argv[1:]) if "ambigrasp" in sys.argv[0] else None
    figures = calibrate_checkpoint(
        stem,
        ShardDataset(args.val),
        args.images,
        command=command,
        ambiguity_test=args.ambiguity_test,
        views_per_object=args.views,
    )
    print(json.dumps({"checkpoint": str(stem), **figures}, indent=2))
    if args.json:
        write_json_atomic(args.json, figures)
    return 0


def add_calibrate_estimator(sub: argparse._SubParsersAction) -> None:
    """Register ``calibrate-estimator`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser(
        "calibrate-estimator",
        help="re-calibrate an exported estimator's Algorithm 1 settings on labelled renders",
    )
    p.add_argument("--checkpoint", required=True, help="multi, single or a checkpoint stem")
    p.add_argument("--val", required=True, help="validation shards with ground truth")
    p.add_argument(
        "--images", type=pos_int, default=256, help="validation images used (train-estimator: 256)"
    )
    p.add_argument(
        "--ambiguity-test",
        choices=("pca", "render", "both"),
        default="pca",
        help="pca: the paper's test (contour mode check); render: the photometric mode check "
        "and the render-equivalence test, its threshold calibrated on validation views; both: "
        "calibrate both, keep pca (and the contour check) as the default",
    )
    p.add_argument(
        "--views",
        type=pos_int,
        default=40,
        help="validation views per object rendered for --ambiguity-test render",
    )
    p.add_argument("--json", default=None)
    p.set_defaults(func=_cmd_calibrate_estimator)


def _cmd_eval_estimator(args: argparse.Namespace) -> int:
    import torch

    from ambigrasp.envs.estimator_eval import (
        evaluate_estimator,
        load_for_evaluation,
        per_object_markdown,
    )
    from ambigrasp.fileio import write_text_atomic

    torch.set_num_threads(args.threads)
    try:
        estimator, stem = load_for_evaluation(
            args.checkpoint, args.score_threshold, args.mode_check, args.ambiguity_test
        )
    except (OSError, ValueError) as exc:
        print(
            f"ambigrasp eval-estimator: error: --checkpoint {args.checkpoint}: {exc}",
            file=sys.stderr,
        )
        return 2
    result = evaluate_estimator(
        estimator,
        args.objects,
        args.num_images,
        args.seed,
        str(stem),
        progress=not args.quiet,
        refine=args.refine,
    )
    payload = result.to_dict(include_views=args.views)
    table = per_object_markdown(payload["per_object"])
    print(f"checkpoint {stem} (M = {estimator.num_hypotheses}), seed {args.seed}, test split")
    print(table, end="")
    if args.json:
        write_json_atomic(args.json, payload)
        print(f"wrote {args.json}")
    if args.markdown:
        head = (
            f"Checkpoint `{stem}` (M = {estimator.num_hypotheses}), {args.num_images} test "
            f"images per object, seed {args.seed}.\n\n"
        )
        write_text_atomic(args.markdown, head + table)
        print(f"wrote {args.markdown}")
    return 0


def add_eval_estimator(sub: argparse._SubParsersAction) -> None:
    """Register ``eval-estimator`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser(
        "eval-estimator",
        help="pose/detection/ambiguity metrics of an estimator checkpoint on test renders",
    )
    p.add_argument(
        "--checkpoint",
        default="multi",
        help="'multi' or 'single' (the shipped checkpoints) or the stem of an export",
    )
    p.add_argument("--objects", type=parse_objects, default="all", help="'all' or a comma list")
    p.add_argument("--num-images", type=pos_int, default=50, help="test scenes per object")
    p.add_argument("--seed", type=nonneg_int, default=0, help="dataset seed (test split)")
    p.add_argument(
        "--score-threshold",
        type=unit_interval,
        default=None,
        help="override the checkpoint's detection confidence threshold",
    )
    p.add_argument(
        "--mode-check",
        choices=("contour", "photometric"),
        default=None,
        help="override the checkpoint's mode check (contour: the paper's; contour alone also "
        "selects the PCA ambiguity test)",
    )
    p.add_argument(
        "--ambiguity-test",
        choices=("pca", "render"),
        default=None,
        help="override the checkpoint's ambiguity test (render needs the photometric check)",
    )
    p.add_argument(
        "--refine",
        action="store_true",
        help="refine each chosen pose by render-and-compare (~90 renders per view)",
    )
    p.add_argument("--threads", type=pos_int, default=1, help="torch threads")
    p.add_argument("--views", action="store_true", help="also write every per-view record")
    p.add_argument("--json", default=None, help="write results as JSON here")
    p.add_argument("--markdown", default=None, help="write the table as markdown here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_eval_estimator)
