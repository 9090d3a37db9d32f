"""The ``ambigrasp`` command line: each subcommand prints a human-readable summary and can
write machine-readable JSON (``--json PATH``, written atomically)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ambigrasp.cli_active import add_ablate_active
from ambigrasp.fileio import write_json_atomic

if TYPE_CHECKING:  # imported where used: the CLI starts without torch or MuJoCo
    from ambigrasp.envs.estimator_training import EstimatorRun
    from ambigrasp.perception.config import EstimatorConfig
    from ambigrasp.perception.train import EstimatorTrainConfig

__all__ = ["build_parser", "main", "parse_objects", "write_json_atomic"]


def parse_objects(text: str) -> list[str]:
    """Parse ``--objects`` ("all" or a comma list) and validate every name."""
    from ambigrasp.envs.objects import OBJECT_NAMES

    if text in ("all", "random"):
        return list(OBJECT_NAMES)
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in OBJECT_NAMES]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown object(s) {bad or [text]}; allowed: 'all' or a comma list of {list(OBJECT_NAMES)}"
        )
    return names


# ---------------------------------------------------------------- eval-policy
def _cmd_eval_policy(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the ids)
    from ambigrasp.policies.evaluate import evaluate_policy
    from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy, ScriptedGraspPolicy

    scripted = {"scripted": ScriptedGraspPolicy, "scripted-aware": AmbiguityAwareGraspPolicy}
    if args.policy not in scripted:
        from ambigrasp.policies.rl import load_policy_for_env

        def policy_for_env(env: gym.Env) -> Callable:
            return load_policy_for_env(args.policy, env)
    else:

        def policy_for_env(env: gym.Env) -> Callable:
            cls = scripted[args.policy]
            names = env.unwrapped.class_names  # type: ignore[attr-defined]
            return cls(names, action_frame=args.action_frame).predict

    def make_env(name: str) -> gym.Env:
        kwargs: dict[str, Any] = {"object": name, "perception": args.perception}
        if args.env.startswith("ambigrasp/Grasp"):
            kwargs["action_frame"] = args.action_frame
        if args.checkpoint:
            kwargs["checkpoint"] = args.checkpoint
        return gym.make(args.env, **kwargs)

    results = evaluate_policy(
        make_env, policy_for_env, args.objects, args.episodes, args.seed, progress=not args.quiet
    )
    print(f"{'object':<18} {'success':>8} {'95% CI':>16} {'episodes':>9}")
    for name, r in results.items():
        lo, hi = r.ci95
        print(f"{name:<18} {r.success_rate:>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>16} {r.episodes:>9}")
    payload = {
        "env": args.env,
        "policy": args.policy,
        "perception": args.perception,
        "action_frame": args.action_frame,
        "seed": args.seed,
        "per_object": {n: r.to_dict() for n, r in results.items()},
    }
    if args.json:
        write_json_atomic(args.json, payload)
        print(f"wrote {args.json}")
    return 0


def _add_eval_policy(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval-policy", help="success rate of a policy per object, with 95% Wilson intervals"
    )
    p.add_argument("--env", default="ambigrasp/Grasp-v0", help="environment id")
    p.add_argument(
        "--policy", default="scripted", help="'scripted' or a trained policy checkpoint (.zip)"
    )
    p.add_argument("--perception", default="oracle", choices=["oracle", "single", "multi"])
    p.add_argument(
        "--action-frame",
        default="world",
        choices=["world", "object"],
        help="Grasp-v0 action frame (a trained policy must match it)",
    )
    p.add_argument("--checkpoint", default=None, help="estimator checkpoint for single/multi")
    p.add_argument("--objects", type=parse_objects, default="all", help="'all' or a comma list")
    p.add_argument("--episodes", type=int, default=50, help="episodes per object")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    p.add_argument("--json", default=None, help="write results as JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_eval_policy)


# ------------------------------------------------------------- render-dataset
def _cmd_render_dataset(args: argparse.Namespace) -> int:
    from ambigrasp.envs.dataset import DatasetConfig, default_cache_dir, render_dataset

    out = (
        Path(args.out)
        if args.out
        else default_cache_dir() / f"dataset-seed{args.seed}" / args.split
    )
    cfg = DatasetConfig(
        objects=tuple(args.objects),
        image_size=args.image_size,
        max_objects=min(args.max_objects, len(args.objects)),
        ground_truth=args.ground_truth or args.split != "train",
    )
    result = render_dataset(
        out, args.split, args.num_images, args.seed, cfg, args.shard_size, progress=not args.quiet
    )
    print(f"rendered {args.num_images} {args.split} images (seed {args.seed}) into {out}")
    if args.json:
        write_json_atomic(args.json, result)
    return 0


def _add_render_dataset(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render-dataset", help="render estimator training/evaluation shards (outside the repo)"
    )
    p.add_argument("--split", default="train", choices=["train", "val", "test"])
    p.add_argument("--num-images", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0, help="dataset seed; splits never share a scene")
    p.add_argument("--objects", type=parse_objects, default="all", help="'all' or a comma list")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--max-objects", type=int, default=3, help="objects per scene: 1..this")
    p.add_argument("--shard-size", type=int, default=500)
    p.add_argument(
        "--ground-truth",
        action="store_true",
        help="add ambiguity labels/equivalent poses/masks (always on for val/test)",
    )
    p.add_argument("--out", default=None, help="default: $AMBIGRASP_CACHE/dataset-seed<S>/<split>")
    p.add_argument("--json", default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_render_dataset)


# ------------------------------------------------------------ train-estimator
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


def _add_train_estimator(sub: argparse._SubParsersAction) -> None:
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
        type=_int_list,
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


# ----------------------------------------------------------- train-pose-stage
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
    net, last = train_pose_stage(
        args.data, args.val, args.out, cfg, log=(lambda _m: None) if args.quiet else print
    )
    if "val" not in last:
        return 0  # a torchrun rank other than 0: rank 0 validates, exports and reports
    result: dict[str, Any] = {"out": args.out, "train_config": cfg.__dict__, **last}
    if args.export:
        command = "ambigrasp " + shlex.join(sys.argv[1:]) if "ambigrasp" in sys.argv[0] else None
        paths = export_with_pose_stage(
            resolve_checkpoint(args.detector),
            net,
            args.export,
            metrics={"pose_stage_val": last["val"], "pose_stage_train_config": cfg.__dict__},
            command=command,
        )
        result["exported"] = [str(p) for p in paths]
    overall = last["val"]["overall"]
    print(json.dumps({"step": last["step"], "overall": overall}, indent=2))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


def _add_train_pose_stage(sub: argparse._SubParsersAction) -> None:
    from ambigrasp.perception.train_pose_stage import PoseStageTrainConfig

    p = sub.add_parser(
        "train-pose-stage",
        help="train the object-centric crop pose stage (M hypotheses per class) and export it "
        "with a detector",
    )
    p.add_argument("--data", required=True, help="training shards (render-dataset)")
    p.add_argument("--val", required=True, help="validation shards with ground truth")
    p.add_argument("--out", default="runs/pose_stage", help="run folder (metrics, checkpoints)")
    p.add_argument(
        "--detector",
        default="multi",
        help="estimator whose detector (boxes, classes, projected centres) the export keeps",
    )
    p.add_argument("--export", default=None, help="write detector + pose stage to this stem")
    helps = PoseStageTrainConfig.field_help()
    choices = {"amp": ["auto", "off", "bf16", "fp16"]}
    for name, f in PoseStageTrainConfig.__dataclass_fields__.items():
        p.add_argument(
            "--" + name.replace("_", "-"),
            dest=name,
            type=type(f.default),
            default=None,
            choices=choices.get(name),
            help=f"{helps.get(name, '')} (default: {f.default})".replace("%", "%%"),
        )
    p.add_argument("--json", default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_train_pose_stage)


# -------------------------------------------------------- calibrate-estimator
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


def _add_calibrate_estimator(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-estimator",
        help="re-calibrate an exported estimator's Algorithm 1 settings on labelled renders",
    )
    p.add_argument("--checkpoint", required=True, help="multi, single or a checkpoint stem")
    p.add_argument("--val", required=True, help="validation shards with ground truth")
    p.add_argument(
        "--images", type=int, default=256, help="validation images used (train-estimator: 256)"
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
        type=int,
        default=40,
        help="validation views per object rendered for --ambiguity-test render",
    )
    p.add_argument("--json", default=None)
    p.set_defaults(func=_cmd_calibrate_estimator)


# ---------------------------------------------------------------------- bench
def _cmd_bench(args: argparse.Namespace) -> int:
    from ambigrasp.policies.benchmark import format_table, run_bench, write_csv

    result = run_bench(quick=args.quick)
    m = result["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}, mujoco {m['mujoco']}")
    print(format_table(result))
    if args.json:
        write_json_atomic(args.json, result)
    if args.csv:
        write_csv(args.csv, result)
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="CPU throughput of rendering, perception, envs and training")
    p.add_argument("--quick", action="store_true", help="fewer repeats (<= 5 minutes)")
    p.add_argument("--json", default=None, help='write {"figures": {...}, ...} here')
    p.add_argument("--csv", default=None, help="write figure,value,unit,settings,machine rows here")
    p.set_defaults(func=_cmd_bench)


# ------------------------------------------------------------- eval-estimator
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


def _add_eval_estimator(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--num-images", type=int, default=50, help="test scenes per object")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (test split)")
    p.add_argument(
        "--score-threshold",
        type=float,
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
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--views", action="store_true", help="also write every per-view record")
    p.add_argument("--json", default=None, help="write results as JSON here")
    p.add_argument("--markdown", default=None, help="write the table as markdown here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_eval_estimator)


# ----------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    from ambigrasp.policies.demo import run_demo

    return run_demo(
        out_dir=Path(args.out),
        objects=args.objects,
        perception=args.perception,
        seed=args.seed,
        json_path=args.json,
        mode_check=args.mode_check,
    )


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="perceive and grasp one scene per object; write pictures")
    p.add_argument("--objects", type=parse_objects, default="all", help="'all' or a comma list")
    p.add_argument(
        "--perception",
        default="auto",
        choices=["auto", "oracle", "single", "multi"],
        help="'auto': multi if the shipped checkpoint exists, else oracle",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="demo_output", help="folder for the PNG/GIF outputs")
    p.add_argument(
        "--mode-check",
        choices=("contour", "photometric"),
        default=None,
        help="single/multi: the mode check (default: the checkpoint's own calibrated one, for "
        "the shipped checkpoints the paper's contour check with the PCA test; photometric: "
        "renders compared with the image, with the render-equivalence ambiguity test)",
    )
    p.add_argument("--json", default=None, help="write the demo summary as JSON here")
    p.set_defaults(func=_cmd_demo)


# ------------------------------------------------------------- train-policy
_RAY_HELP = (
    "run the sweep on Ray, one task per {cell}: 'auto' attaches to the Ray instance Ray finds "
    "(RAY_ADDRESS, or a `ray start` on this machine) or starts a local one; ADDRESS "
    "(host:port, ray://host:port) connects to that cluster, whose nodes need ambigrasp and "
    "the same paths. Results are the same as the local run's. Default: the local processes "
    'of --workers. Needs the optional extra: pip install "ambigrasp[ray]"'
)


def _seed_list(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``."""
    try:
        seeds = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        seeds = ()
    if not seeds:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integer seeds (e.g. 0,1,2)"
        )
    return seeds


def _cmd_train_policy(args: argparse.Namespace) -> int:
    from ambigrasp.policies.sweep import RayNotInstalledError
    from ambigrasp.policies.train import PolicyTrainConfig, config_from_args, train

    try:
        cfg = config_from_args(args, PolicyTrainConfig)
        if args.seeds is None:
            if args.ray is not None or args.workers != 1:
                raise ValueError(
                    "--ray and --workers run several seeds: give them with --seeds S1,S2,... "
                    f"(got --ray {args.ray}, --workers {args.workers} without --seeds)"
                )
            result = train(cfg)
        elif cfg.seed != PolicyTrainConfig.seed:
            raise ValueError(
                f"--seeds {','.join(map(str, args.seeds))} replaces --seed; got --seed {cfg.seed} "
                "too: give the seeds in --seeds only"
            )
        else:
            return _train_policy_seeds(cfg, args.seeds, args.workers, args.ray)
    except (ValueError, RayNotInstalledError) as exc:
        print(f"train-policy: {exc}", file=sys.stderr)
        return 2
    print(f"run {result.run_dir}: {result.timesteps} steps in {result.train_seconds:.1f} s")
    print(f"policy {result.model_path}")
    if result.evaluation is not None:
        print(f"{'object':<18} {'success':>8} {'95% CI':>16} {'episodes':>9}")
        for name, r in result.evaluation["per_object"].items():
            lo, hi = r["ci95"]
            print(
                f"{name:<18} {r['success_rate']:>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>16} {r['episodes']:>9}"
            )
        if cfg.json:
            print(f"wrote {cfg.json}")
    return 0


def _train_policy_seeds(cfg: Any, seeds: Sequence[int], workers: int, ray: str | None) -> int:
    from ambigrasp.policies.train import SEEDS_SUMMARY_NAME, train_seeds

    results, summary = train_seeds(cfg, seeds, workers=workers, ray=ray)
    for r in results:
        print(f"run {r.run_dir}: {r.timesteps} steps in {r.train_seconds:.1f} s")
    if summary["per_object"]:
        print(f"pooled over seeds {summary['seeds']}:")
        print(f"{'object':<18} {'success':>8} {'95% CI':>16} {'seed std':>9} {'episodes':>9}")
        for name, r in summary["per_object"].items():
            lo, hi = r["ci95"]
            print(
                f"{name:<18} {r['success_rate']:>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>16} "
                f"{r['seed_std']:>9.3f} {r['episodes']:>9}"
            )
    written = [str(Path(cfg.out) / SEEDS_SUMMARY_NAME), *summary.get("curves", [])]
    print("wrote " + ", ".join(written + ([cfg.json] if cfg.json else [])))
    return 0


def _add_train_policy(sub: argparse._SubParsersAction) -> None:
    from ambigrasp.policies.train import PolicyTrainConfig, add_config_arguments

    p = sub.add_parser(
        "train-policy",
        help="train an SB3 grasp policy (PPO/SAC, HER on goal envs), then evaluate it",
        description=(
            "Train PPO or SAC (HER with --her on goal envs such as ambigrasp/Lift-v0) with the "
            "DeepSets pose-set extractor; TensorBoard logs (success rate and perception "
            "statistics of the recent episodes: episode/*, perception/*), checkpoints and "
            "--resume in <out>/<run name>/, a learning curve in curve.json with --eval-freq. "
            "Hyperparameters not given default to the RL Baselines3 Zoo file "
            "assets/zoo/<algo>.yml's entry for --env (what `python -m rl_zoo3.train "
            "--conf-file` trains with), else to the fallback each flag names. SB3 .zip "
            "checkpoints contain pickled data: load only your own."
        ),
    )
    add_config_arguments(p, PolicyTrainConfig)
    p.add_argument(
        "--seeds",
        type=_seed_list,
        default=None,
        help="train one run per seed (comma list, e.g. 0,1,2; replaces --seed) into "
        "<out>/seed_<S>/, then write <out>/seeds.json (every run and the success pooled over "
        "seeds; --json gets it too) and, with --eval-freq, the seeds' learning curves in "
        "<out>/rl_curves.{json,csv,png}",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="with --seeds: local processes training seeds in parallel (default: 1)",
    )
    p.add_argument(
        "--ray", default=None, metavar="auto|ADDRESS", help=_RAY_HELP.format(cell="seed")
    )
    p.set_defaults(func=_cmd_train_policy)


# ------------------------------------------------------------------- ablate
def _int_list(text: str) -> tuple[int, ...]:
    """``"256,256"`` -> ``(256, 256)``; ``"none"`` or ``""`` -> ``()``."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers (e.g. 256,256) or 'none'"
        ) from None


def _comma_list(allowed: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        if text == "all":
            return tuple(allowed)
        items = tuple(t.strip() for t in text.split(",") if t.strip())
        bad = [t for t in items if t not in allowed]
        if bad or not items:
            raise argparse.ArgumentTypeError(
                f"unknown value(s) {bad or [text]}; allowed: 'all' or a comma list of {list(allowed)}"
            )
        return items

    return parse


def _cmd_ablate(args: argparse.Namespace) -> int:
    from ambigrasp.policies.ablation import preset_config, run_ablation
    from ambigrasp.policies.sweep import RayNotInstalledError

    out = Path(args.out)
    json_path = Path(args.json) if args.json else out / "ablation.json"
    checkpoints = tuple(
        (mode, path)
        for mode, path in (("single", args.single_checkpoint), ("multi", args.multi_checkpoint))
        if path
    )
    try:
        cfg = preset_config(
            args.preset,
            seed=args.seed,
            n_seeds=args.seeds,
            objects=tuple(args.objects) if args.objects else None,
            perceptions=args.perception,
            action_frames=args.action_frames,
            policies=args.policies,
            episodes=args.episodes,
            ppo_steps=args.ppo_steps,
            ppo_n_steps=args.ppo_n_steps,
            ppo_bc_episodes=args.ppo_bc_episodes,
            checkpoints=checkpoints or None,
        )
        previous = []
        if args.resume and json_path.is_file():
            previous = json.loads(json_path.read_text()).get("results", [])
        payload = run_ablation(
            cfg,
            out,
            json_path,
            previous,
            progress=not args.quiet,
            workers=args.workers,
            ray=args.ray,
        )
    except (ValueError, RayNotInstalledError) as exc:
        print(f"ablate: {exc}", file=sys.stderr)
        return 2
    print((out / "ablation.md").read_text())
    print(f"{len(payload['results'])} results in {payload['elapsed_s']:.0f} s")
    print(f"wrote {json_path}, {out / 'ablation.md'}, {out / 'ablation.png'}")
    return 0


def _add_ablate(sub: argparse._SubParsersAction) -> None:
    from ambigrasp.policies.ablation import ACTION_FRAMES, PERCEPTIONS, POLICIES, PRESETS

    p = sub.add_parser(
        "ablate",
        help="objects x perception x action frame x policy x seeds success rates on Grasp-v0",
    )
    p.add_argument("--preset", default="quick", choices=list(PRESETS))
    p.add_argument("--seed", type=int, default=0, help="first ablation seed")
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (seed .. seed + n - 1)")
    p.add_argument("--json", default=None, help="results JSON (default: <out>/ablation.json)")
    p.add_argument("--out", default="runs/ablation", help="folder for the table, plot and PPO runs")
    p.add_argument("--objects", type=parse_objects, default=None, help="override the preset's")
    p.add_argument(
        "--perception", type=_comma_list(PERCEPTIONS), default=None, help="comma list or 'all'"
    )
    p.add_argument(
        "--action-frames", type=_comma_list(ACTION_FRAMES), default=None, help="comma list"
    )
    p.add_argument("--policies", type=_comma_list(POLICIES), default=None, help="comma list")
    p.add_argument("--episodes", type=int, default=None, help="episodes per cell and seed")
    p.add_argument("--ppo-steps", type=int, default=None, help="PPO training steps per arm")
    p.add_argument("--ppo-n-steps", type=int, default=None, help="PPO rollout length")
    p.add_argument(
        "--ppo-bc-episodes",
        type=int,
        default=None,
        help="episodes of the behaviour-cloning warm start of PPO (0: from scratch)",
    )
    p.add_argument("--single-checkpoint", default=None, help="M = 1 estimator (default: shipped)")
    p.add_argument("--multi-checkpoint", default=None, help="M = 30 estimator (default: shipped)")
    p.add_argument(
        "--resume", action="store_true", help="keep the rows already in --json, run the rest"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes running (perception, frame, seed) units in parallel",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="auto|ADDRESS",
        help=_RAY_HELP.format(cell="(perception, frame, seed) unit"),
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_ablate)


_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_demo,
    _add_render_dataset,
    _add_train_estimator,
    _add_train_pose_stage,
    _add_calibrate_estimator,
    _add_eval_estimator,
    _add_eval_policy,
    _add_bench,
    _add_train_policy,
    _add_ablate,
    add_ablate_active,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ambigrasp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if isinstance(getattr(args, "objects", None), str):
        args.objects = parse_objects(args.objects)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
