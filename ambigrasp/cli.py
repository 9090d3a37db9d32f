"""The ``ambigrasp`` command line: each subcommand prints a human-readable summary and can
write machine-readable JSON (``--json PATH``, written atomically)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

# The subcommands live by subject in the cli_* modules; this one only assembles them. The
# names re-exported here are the ones scripts and tests import from ambigrasp.cli.
from ambigrasp.cli_active import add_ablate_active
from ambigrasp.cli_common import check_output_paths, parse_objects
from ambigrasp.cli_estimator import (
    _train_estimator_configs,  # noqa: F401  (re-exported: tests build the configs from flags)
    add_calibrate_estimator,
    add_eval_estimator,
    add_render_dataset,
    add_train_estimator,
    add_train_pose_stage,
)
from ambigrasp.cli_policy import (
    add_ablate,
    add_eval_policy,
    add_export_policy,
    add_train_policy,
)
from ambigrasp.cli_system import add_bench, add_demo
from ambigrasp.fileio import write_json_atomic

__all__ = ["build_parser", "main", "parse_objects", "write_json_atomic"]

_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    add_demo,
    add_render_dataset,
    add_train_estimator,
    add_train_pose_stage,
    add_calibrate_estimator,
    add_eval_estimator,
    add_eval_policy,
    add_export_policy,
    add_bench,
    add_train_policy,
    add_ablate,
    add_ablate_active,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ambigrasp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


# What a mistake in the input raises (the library's errors name the value and what is allowed).
_INPUT_ERRORS: tuple[type[Exception], ...] = (
    ValueError,
    FileNotFoundError,
    NotADirectoryError,
    FileExistsError,
)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; its exit status. A mistake in the input (a ValueError, a missing or
    unwritable path, a Gymnasium id or seed it refuses) is printed as ``ambigrasp <command>:
    <message>`` with status 2, not as a traceback; ``AMBIGRASP_TRACEBACK=1`` re-raises it."""
    import gymnasium

    args = build_parser().parse_args(argv)
    if isinstance(getattr(args, "objects", None), str):
        args.objects = parse_objects(args.objects)
    try:
        check_output_paths(args)
        return int(args.func(args) or 0)
    except _INPUT_ERRORS + (gymnasium.error.Error,) as exc:
        if os.environ.get("AMBIGRASP_TRACEBACK"):
            raise
        print(f"ambigrasp {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
