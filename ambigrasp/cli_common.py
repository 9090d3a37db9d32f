"""What the ``ambigrasp`` subcommands share: argument parsers (``type=`` callables that raise
argparse.ArgumentTypeError naming the bad value and what is allowed) and the run-and-report
step of the two ablations (``ablate``, ``ablate-active``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "check_output_paths",
    "comma_list",
    "int_list",
    "nonneg_int",
    "parse_objects",
    "pos_int",
    "resumable_rows",
    "run_ablation_command",
    "seed_list",
    "unit_interval",
]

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


def _int_at_least(low: int, what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"{text!r}; allowed: {what}")
        return value

    return parse


nonneg_int = _int_at_least(0, "an integer >= 0")
"""``type=`` for seeds (Gymnasium and NumPy refuse negative ones)."""
pos_int = _int_at_least(1, "an integer >= 1")
"""``type=`` for counts (images, episodes, steps, threads)."""


def unit_interval(text: str) -> float:
    """``type=`` for a probability or score threshold: a float in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: a number in [0, 1]")
    return value


# Flags that name a file the command writes, and those that name a folder it writes into.
_OUTPUT_FILE_FLAGS = ("json", "csv", "markdown", "png")
_OUTPUT_DIR_FLAGS = ("out",)


def check_output_paths(args: argparse.Namespace) -> None:
    """ValueError, before any work, for an output flag that cannot be written: a file flag
    (``--json``, ``--csv``, ``--markdown``, ``--png``) naming a folder, or a path below an
    existing file; a folder flag (``--out``) naming an existing file or a path below one.
    Missing parent folders are fine (the commands create them)."""

    def blocked(path: Path) -> Path | None:
        for parent in path.parents:
            if parent.exists():
                return None if parent.is_dir() else parent
        return None

    for name in (*_OUTPUT_FILE_FLAGS, *_OUTPUT_DIR_FLAGS):
        value = getattr(args, name, None)
        if not isinstance(value, (str, Path)) or not str(value):
            continue
        path = Path(value)
        flag = "--" + name.replace("_", "-")
        stop = blocked(path)
        if stop is not None:
            raise ValueError(f"{flag} {value}: {stop} is a file; allowed: a path in a folder")
        if name in _OUTPUT_FILE_FLAGS and path.is_dir():
            raise ValueError(f"{flag} {value} is a folder; allowed: a file path")
        if name in _OUTPUT_DIR_FLAGS and path.exists() and not path.is_dir():
            raise ValueError(f"{flag} {value} is a file; allowed: a folder (new or existing)")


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


# Config fields that name cells (rows carry them): resuming with other values adds or leaves out
# cells, and the kept rows stay valid. Every other field shapes what a row measured.
_CELL_FIELDS = frozenset(
    {"preset", "objects", "perceptions", "action_frames", "policies", "seeds", "cases"}
)


def resumable_rows(doc: dict[str, Any], cfg: Any, where: str) -> tuple[list[Any], str | None]:
    """The rows of an ablation's earlier JSON ``doc`` that ``--resume`` may keep for ``cfg``.

    Raises ValueError when a setting that shapes the rows (episodes, PPO budget, image size,
    ...) differs from the one ``doc`` was run with: its rows would be mixed with rows of other
    settings. Rows of a perception whose estimator checkpoint changed are dropped (they are
    run again); the second value says which, or is None."""
    rows = list(doc.get("results", []))
    before = doc.get("config")
    if not isinstance(before, dict):
        return rows, None
    now = json.loads(json.dumps(dataclasses.asdict(cfg)))
    differ = sorted(
        k
        for k in set(before) | set(now)
        if k not in _CELL_FIELDS and k != "checkpoints" and before.get(k) != now.get(k)
    )
    if differ:
        got = ", ".join(f"{k}={before.get(k)!r} (now {now.get(k)!r})" for k in differ)
        raise ValueError(
            f"--resume: {where} was run with {got}; allowed: the same settings, or a new --json"
        )
    old = {p: c for p, c in before.get("checkpoints") or []}
    new = {p: c for p, c in now.get("checkpoints") or []}
    changed = sorted(p for p in set(old) | set(new) if old.get(p) != new.get(p))
    if not changed:
        return rows, None
    kept = [r for r in rows if r.get("perception") not in changed]
    note = (
        f"--resume: the {', '.join(changed)} checkpoint differs from {where}'s; its "
        f"{len(rows) - len(kept)} rows are run again"
    )
    return kept, note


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
        previous: list[Any] = []
        if args.resume and json_path.is_file():
            try:
                earlier = json.loads(json_path.read_text())
            except json.JSONDecodeError as exc:
                raise ValueError(
                    f"--resume: {json_path} is not JSON ({exc}); allowed: the JSON an earlier "
                    f"{command} wrote, or a new --json"
                ) from None
            if not isinstance(earlier, dict) or not isinstance(earlier.get("results", []), list):
                raise ValueError(
                    f"--resume: {json_path} holds no {command} results (a JSON object with a "
                    f'"results" list); allowed: the JSON an earlier {command} wrote, or a new --json'
                )
            previous, note = resumable_rows(earlier, cfg, str(json_path))
            if note:
                print(note, file=sys.stderr)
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
