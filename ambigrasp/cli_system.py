"""``ambigrasp demo`` and ``bench``: the end-to-end demo and the throughput benchmark."""

from __future__ import annotations

import argparse
from pathlib import Path

from ambigrasp.cli_common import nonneg_int, parse_objects
from ambigrasp.fileio import write_json_atomic


def _cmd_demo(args: argparse.Namespace) -> int:
    from ambigrasp.demo import run_demo

    return run_demo(
        out_dir=Path(args.out),
        objects=args.objects,
        perception=args.perception,
        seed=args.seed,
        json_path=args.json,
        mode_check=args.mode_check,
    )


def add_demo(sub: argparse._SubParsersAction) -> None:
    """Register ``demo`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser("demo", help="perceive and grasp one scene per object; write pictures")
    p.add_argument("--objects", type=parse_objects, default="all", help="'all' or a comma list")
    p.add_argument(
        "--perception",
        default="auto",
        choices=["auto", "oracle", "single", "multi"],
        help="'auto': multi if the shipped checkpoint exists, else oracle",
    )
    p.add_argument("--seed", type=nonneg_int, default=0)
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


def _cmd_bench(args: argparse.Namespace) -> int:
    from ambigrasp.bench import format_table, run_bench, write_csv

    result = run_bench(quick=args.quick)
    m = result["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}, mujoco {m['mujoco']}")
    print(format_table(result))
    if args.json:
        write_json_atomic(args.json, result)
    if args.csv:
        write_csv(args.csv, result)
    return 0


def add_bench(sub: argparse._SubParsersAction) -> None:
    """Register ``bench`` on the ``ambigrasp`` parser's subcommands."""
    p = sub.add_parser("bench", help="CPU throughput of rendering, perception, envs and training")
    p.add_argument("--quick", action="store_true", help="fewer repeats (<= 5 minutes)")
    p.add_argument("--json", default=None, help='write {"figures": {...}, ...} here')
    p.add_argument("--csv", default=None, help="write figure,value,unit,settings,machine rows here")
    p.set_defaults(func=_cmd_bench)
