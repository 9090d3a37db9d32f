"""Argument parsers shared by the ``ambigrasp`` subcommands (``type=`` callables that raise
argparse.ArgumentTypeError naming the bad value and what is allowed)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

__all__ = ["comma_list", "int_list", "parse_objects", "seed_list"]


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
