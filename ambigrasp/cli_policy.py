"""``ambigrasp eval-policy``, ``train-policy`` and ``ablate``: the command line of the grasp
policies on Grasp-v0 and the goal envs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ambigrasp.cli_common import (
    comma_list,
    nonneg_int,
    parse_objects,
    pos_int,
    run_ablation_command,
    seed_list,
)
from ambigrasp.fileio import write_json_atomic


def _cmd_eval_policy(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the ids)
    from ambigrasp.policies.evaluate import evaluate_policy
    from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy, ScriptedGraspPolicy

    scripted = {"scripted": ScriptedGraspPolicy, "scripted-aware": AmbiguityAwareGraspPolicy}
    if args.checkpoint and args.perception == "oracle":
        raise ValueError(
            f"--checkpoint {args.checkpoint} with --perception oracle, which uses none; allowed: "
            "--perception single or multi with --checkpoint, or no --checkpoint"
        )
    if args.policy not in scripted:
        from ambigrasp.policies.rl import load_policy_for_env

        def policy_for_env(env: gym.Env) -> Callable:
            return load_policy_for_env(args.policy, env)
    else:
        from ambigrasp.envs.base import PerceivedObjectEnv

        def policy_for_env(env: gym.Env) -> Callable:
            cls = scripted[args.policy]
            base = env.unwrapped
            if not isinstance(base, PerceivedObjectEnv):
                raise ValueError(
                    f"--policy {args.policy} needs an ambigrasp env (it reads the env's "
                    f"class_names); got --env {args.env}"
                )
            spaces = getattr(env.observation_space, "spaces", {})
            if "detection" not in spaces:
                raise ValueError(
                    f"--policy {args.policy} is the grasp planner of ambigrasp/Grasp-v0 and "
                    f"ActiveGrasp-v0 (it reads their 'detection' entry); --env {args.env} has "
                    "none; allowed there: a trained policy's checkpoint"
                )
            return cls(base.class_names, action_frame=args.action_frame).predict

    observation_kwargs: dict[str, Any] = {}
    if args.policy not in scripted and args.env.startswith("ambigrasp/Lift"):
        from ambigrasp.policies.export import exported_run_settings_of

        # A Lift policy observes object_axes_hand as its run did: an export records it, a
        # run's config.json says it (unset: the env's default; absent: a run from before the
        # key, which had none).
        settings = exported_run_settings_of(args.policy)
        axes = settings.get("hand_frame_axes", False if settings else None)
        if axes is not None:
            observation_kwargs["hand_frame_axes"] = bool(axes)

    def make_env(name: str) -> gym.Env:
        kwargs: dict[str, Any] = {
            "object": name,
            "perception": args.perception,
            **observation_kwargs,
        }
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


def add_eval_policy(sub: argparse._SubParsersAction) -> None:
    """Register ``eval-policy`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser(
        "eval-policy", help="success rate of a policy per object, with 95%% Wilson intervals"
    )
    p.add_argument("--env", default="ambigrasp/Grasp-v0", help="environment id")
    p.add_argument(
        "--policy",
        default="scripted",
        help="'scripted', 'scripted-aware', or a trained policy: an exported <stem>.json "
        "(safetensors + JSON, nothing unpickled; train-policy writes final_model.json) or an "
        "SB3 .zip of your own run (its pickled parts run when loaded)",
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
    p.add_argument("--episodes", type=pos_int, default=50, help="episodes per object")
    p.add_argument("--seed", type=nonneg_int, default=0, help="episode i is reset with seed + i")
    p.add_argument("--json", default=None, help="write results as JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_eval_policy)


def _cmd_export_policy(args: argparse.Namespace) -> int:
    from ambigrasp.policies.export import convert_zip

    written = convert_zip(args.policy, args.out)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def add_export_policy(sub: argparse._SubParsersAction) -> None:
    """Register ``export-policy`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser(
        "export-policy",
        help="convert an SB3 policy zip of your own run to safetensors + JSON (shareable)",
        description="Load an SB3 .zip written by train-policy (its pickled parts run: only "
        "your own runs) and write the policy as <stem>.safetensors + <stem>.json, with the "
        "observation statistics beside it for a normalised run; eval-policy --policy "
        "<stem>.json loads it without unpickling anything.",
    )
    p.add_argument("--policy", required=True, help="an SB3 .zip (final_model.zip, a checkpoint)")
    p.add_argument(
        "--out",
        default=None,
        help="stem of the exported files (default: the zip's path without .zip)",
    )
    p.set_defaults(func=_cmd_export_policy)


_RAY_HELP = (
    "run the sweep on Ray, one task per {cell}: 'auto' attaches to the Ray instance Ray finds "
    "(RAY_ADDRESS, or a `ray start` on this machine) or starts a local one; ADDRESS "
    "(host:port, ray://host:port) connects to that cluster, whose nodes need ambigrasp and "
    "the same paths. Results are the same as the local run's. Default: the local processes "
    'of --workers. Needs the optional extra: pip install "ambigrasp[ray]"'
)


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


def add_train_policy(sub: argparse._SubParsersAction) -> None:
    """Register ``train-policy`` on the ``ambigrasp`` parser's subcommands."""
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
        type=seed_list,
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


def _cmd_ablate(args: argparse.Namespace) -> int:
    from ambigrasp.policies.ablation import preset_config, run_ablation

    checkpoints = tuple(
        (mode, path)
        for mode, path in (("single", args.single_checkpoint), ("multi", args.multi_checkpoint))
        if path
    )
    return run_ablation_command(
        args,
        "ablate",
        "ablation",
        lambda: preset_config(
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
        ),
        run_ablation,
    )


def add_ablate(sub: argparse._SubParsersAction) -> None:
    """Register ``ablate`` on the ``ambigrasp`` parser's subcommands."""
    from ambigrasp.policies.ablation import ACTION_FRAMES, PERCEPTIONS, POLICIES, PRESETS

    p = sub.add_parser(
        "ablate",
        help="objects x perception x action frame x policy x seeds success rates on Grasp-v0",
    )
    p.add_argument("--preset", default="quick", choices=list(PRESETS))
    p.add_argument("--seed", type=nonneg_int, default=0, help="first ablation seed")
    p.add_argument(
        "--seeds", type=pos_int, default=3, help="number of seeds (seed .. seed + n - 1)"
    )
    p.add_argument("--json", default=None, help="results JSON (default: <out>/ablation.json)")
    p.add_argument("--out", default="runs/ablation", help="folder for the table, plot and PPO runs")
    p.add_argument("--objects", type=parse_objects, default=None, help="override the preset's")
    p.add_argument(
        "--perception", type=comma_list(PERCEPTIONS), default=None, help="comma list or 'all'"
    )
    p.add_argument(
        "--action-frames", type=comma_list(ACTION_FRAMES), default=None, help="comma list"
    )
    p.add_argument("--policies", type=comma_list(POLICIES), default=None, help="comma list")
    p.add_argument("--episodes", type=pos_int, default=None, help="episodes per cell and seed")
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
