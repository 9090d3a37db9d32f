"""``ambigrasp ablate-active``: the command line of the ActiveGrasp-v0 ablation."""

from __future__ import annotations

import argparse

from ambigrasp.cli_common import nonneg_int, pos_int, run_ablation_command


def _cmd_ablate_active(args: argparse.Namespace) -> int:
    from ambigrasp.policies.active_ablation import preset_config, run_active_ablation

    return run_ablation_command(
        args,
        "ablate-active",
        "ablation_active",
        lambda: preset_config(args.preset, seed=args.seed, episodes=args.episodes),
        run_active_ablation,
    )


def add_ablate_active(sub: argparse._SubParsersAction) -> None:
    """Register ``ablate-active`` on the ``ambigrasp`` parser's subcommands."""
    from ambigrasp.policies.active_ablation import PRESETS

    p = sub.add_parser(
        "ablate-active",
        help="(object, task) x perception x policy success rates and looks on ActiveGrasp-v0",
        description=(
            "Scripted commit / random-look / next-best-view policies on ActiveGrasp-v0 under "
            "oracle, single and multi perception; episodes whose first view hides what the "
            "task needs are reported separately."
        ),
    )
    p.add_argument("--preset", default="quick", choices=list(PRESETS))
    p.add_argument(
        "--seed", type=nonneg_int, default=0, help="ablation seed (sets the episode seeds)"
    )
    p.add_argument(
        "--episodes", type=pos_int, default=None, help="override the preset's episodes per cell"
    )
    p.add_argument(
        "--json", default=None, help="results JSON (default: <out>/ablation_active.json)"
    )
    p.add_argument("--out", default="runs/ablation_active", help="folder for the table and plot")
    p.add_argument("--resume", action="store_true", help="keep the rows already in --json")
    p.add_argument("--workers", type=int, default=1, help="local processes running cells")
    p.add_argument(
        "--ray",
        default=None,
        metavar="auto|ADDRESS",
        help="run each cell as a Ray task ('auto': attach to or start a local instance)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_ablate_active)
