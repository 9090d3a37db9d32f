"""What the ``ambigrasp`` subcommands share: argument parsers (``type=`` callables that raise
argparse.ArgumentTypeError naming the bad value and what is allowed) and the run-and-report
step of the two ablations (``ablate``, ``ablate-active``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["comma_list", "int_list", "parse_objects", "run_ablation_command", "seed_list"]

C = TypeVar("C")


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


def int_list(text: str) -> tuple[int, ...]:
    """``"256,256"`` -> ``(256, 256)``; ``"none"`` or ``""`` -> ``()``."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers (e.g. 256,256) or 'none'"
        ) from None


def comma_list(allowed: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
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


def seed_list(text: str) -> tuple[int, ...]:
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


def run_ablation_command(
    args: argparse.Namespace,
    command: str,
    stem: str,
    make_config: Callable[[], C],
    run: Callable[..., dict[str, Any]],
) -> int:
    """Run an ablation from its parsed flags and report it; the exit status.

    ``make_config()`` builds the ablation's config; ``run(cfg, out, json_path, previous,
    progress=, workers=, ray=)`` runs it (``policies.ablation.run_ablation`` or
    ``policies.active_ablation.run_active_ablation``). The JSON is ``--json`` or
    ``<out>/<stem>.json``; with ``--resume`` the rows already in it are kept. A ValueError
    (or a missing Ray) is printed as ``<command>: <message>`` with exit status 2; else the
    markdown table, the count of rows and the files written are printed."""
    from ambigrasp.policies.sweep import RayNotInstalledError

    out = Path(args.out)
    json_path = Path(args.json) if args.json else out / f"{stem}.json"
    try:
        cfg = make_config()
        previous = []
        if args.resume and json_path.is_file():
            previous = json.loads(json_path.read_text()).get("results", [])
        payload = run(
            cfg,
            out,
            json_path,
            previous,
            progress=not args.quiet,
            workers=args.workers,
            ray=args.ray,
        )
    except (ValueError, RayNotInstalledError) as exc:
        print(f"{command}: {exc}", file=sys.stderr)
        return 2
    table = out / f"{stem}.md"
    print(table.read_text())
    print(f"{len(payload['results'])} results in {payload['elapsed_s']:.0f} s")
    print(f"wrote {json_path}, {table}, {out / f'{stem}.png'}")
    return 0
