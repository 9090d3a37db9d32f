"""Learning curves: the runs' ``curve.json`` gathered into one ``rl_curves.json``, a CSV and a
PNG (mean and min-max band over seeds).

``rl_curves.json`` is ``{"runs": [{"env", "algo", "perception", "action_frame", "seed",
"steps": [...], "success_rate": [...]}]}``, one entry per run (sorted by those keys), the
steps increasing; a run whose curve recorded its times also has ``"wall_s": [...]`` (the run's
wall-clock seconds up to each point). The CSV has one row per point (``env, algo, perception,
action_frame, seed, steps, success_rate``). The PNG has one panel per env and one line per (algo, perception,
action frame): the mean over seeds at the steps every seed of the group has, within the band
of their minimum and maximum. Every file is written atomically.
"""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CURVE_NAME",
    "GROUP_KEYS",
    "RUN_KEYS",
    "curve_bands",
    "default_paths",
    "find_curves",
    "gather_curves",
    "read_curve",
    "write_curves",
]

CURVE_NAME = "curve.json"
"""A run folder's learning curve (written by :class:`~.callbacks.EvalCurveCallback`)."""
GROUP_KEYS = ("env", "algo", "perception", "action_frame")
RUN_KEYS = (*GROUP_KEYS, "seed", "steps", "success_rate")


def read_curve(path: str | Path) -> dict[str, Any]:
    """One run's curve (a run folder or its ``curve.json``) as an ``rl_curves.json`` run:
    the :data:`RUN_KEYS`, validated (steps strictly increasing, rates in [0, 1]), and
    ``wall_s`` where the curve has any time."""
    import json

    path = Path(path)
    if path.is_dir():
        path = path / CURVE_NAME
    if not path.is_file():
        raise ValueError(f"{path} does not exist (expected a run's {CURVE_NAME})")
    data = json.loads(path.read_text())
    missing = [k for k in RUN_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path} lacks {missing}; a curve has {list(RUN_KEYS)}")
    run = {k: data[k] for k in RUN_KEYS}
    run["steps"] = [int(s) for s in run["steps"]]
    run["success_rate"] = [float(r) for r in run["success_rate"]]
    steps, rates = run["steps"], run["success_rate"]
    if not steps or len(steps) != len(rates):
        raise ValueError(
            f"{path}: steps and success_rate must be non-empty and of one length, got "
            f"{len(steps)} and {len(rates)}"
        )
    if any(b <= a for a, b in itertools.pairwise(steps)):
        raise ValueError(f"{path}: steps must increase strictly, got {steps}")
    if not all(0.0 <= r <= 1.0 for r in rates):
        raise ValueError(f"{path}: success rates must lie in [0, 1], got {rates}")
    walls = data.get("wall_s")
    if walls is not None and any(w is not None for w in walls):
        if len(walls) != len(steps):
            raise ValueError(
                f"{path}: wall_s must have one entry per step ({len(steps)}), got {len(walls)}"
            )
        run["wall_s"] = [None if w is None else float(w) for w in walls]
    return run


def find_curves(root: str | Path) -> list[Path]:
    """Every ``curve.json`` under ``root`` (sorted)."""
    return sorted(Path(root).rglob(CURVE_NAME))


def _run_key(run: Mapping[str, Any]) -> tuple[Any, ...]:
    return (*(str(run[k]) for k in GROUP_KEYS), int(run["seed"]))


def gather_curves(paths: Iterable[str | Path]) -> dict[str, Any]:
    """``{"runs": [...]}`` of the curves at ``paths`` (run folders or ``curve.json`` files),
    sorted by env, algo, perception, action frame and seed; a (group, seed) twice is an
    error (two runs would fight over one line of the figure)."""
    runs = sorted((read_curve(p) for p in paths), key=_run_key)
    keys = [_run_key(r) for r in runs]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ValueError(
            f"one curve per (env, algo, perception, action_frame, seed); twice: {twice}"
        )
    return {"runs": runs}


def curve_bands(payload: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per (env, algo, perception, action_frame): ``steps`` every seed of the group has,
    and the ``mean``, ``min`` and ``max`` of the seeds' success rates there, with ``seeds``."""
    groups: dict[tuple[str, ...], list[Mapping[str, Any]]] = {}
    for run in payload["runs"]:
        groups.setdefault(tuple(str(run[k]) for k in GROUP_KEYS), []).append(run)
    bands = []
    for key, runs in sorted(groups.items()):
        common = sorted(set.intersection(*(set(r["steps"]) for r in runs)))
        rates = np.array(
            [
                [dict(zip(r["steps"], r["success_rate"], strict=True))[s] for s in common]
                for r in runs
            ]
        ).reshape(len(runs), len(common))
        bands.append(
            {
                **dict(zip(GROUP_KEYS, key, strict=True)),
                "seeds": sorted(int(r["seed"]) for r in runs),
                "steps": common,
                "mean": rates.mean(axis=0).tolist(),
                "min": rates.min(axis=0).tolist(),
                "max": rates.max(axis=0).tolist(),
            }
        )
    return bands


def _csv_text(payload: Mapping[str, Any]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([*GROUP_KEYS, "seed", "steps", "success_rate"])
    for run in payload["runs"]:
        for s, r in zip(run["steps"], run["success_rate"], strict=True):
            writer.writerow([*(run[k] for k in GROUP_KEYS), run["seed"], s, f"{r:.6g}"])
    return buf.getvalue()


def _png_bytes(payload: Mapping[str, Any], title: str | None) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bands = curve_bands(payload)
    envs = sorted({b["env"] for b in bands})
    fig, axes = plt.subplots(
        1, max(1, len(envs)), figsize=(5.5 * max(1, len(envs)), 4), squeeze=False
    )
    for ax, env in zip(axes[0], envs, strict=False):
        for b in (b for b in bands if b["env"] == env):
            label = f"{b['algo']} {b['perception']} {b['action_frame']} ({len(b['seeds'])} seeds)"
            (line,) = ax.plot(b["steps"], b["mean"], marker=".", label=label)
            ax.fill_between(b["steps"], b["min"], b["max"], color=line.get_color(), alpha=0.2)
        ax.set_title(env.split("/")[-1])
        ax.set_xlabel("env steps")
        ax.set_ylabel("success rate (deterministic policy)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return buf.getvalue()


def write_curves(
    payload: Mapping[str, Any],
    json_path: str | Path,
    csv_path: str | Path | None = None,
    png_path: str | Path | None = None,
    title: str | None = None,
) -> list[Path]:
    """Write ``payload`` (from :func:`gather_curves`) as JSON, and the CSV / PNG when their
    paths are given, each atomically; returns the paths written."""
    from ambigrasp.fileio import write_bytes_atomic, write_json_atomic, write_text_atomic

    if not payload.get("runs"):
        raise ValueError("no curves to write: the payload has no runs (train with eval_freq > 0)")
    written = [Path(json_path)]
    write_json_atomic(json_path, {"runs": list(payload["runs"])})
    if csv_path is not None:
        write_text_atomic(csv_path, _csv_text(payload))
        written.append(Path(csv_path))
    if png_path is not None:
        write_bytes_atomic(png_path, _png_bytes(payload, title))
        written.append(Path(png_path))
    return written


def default_paths(json_path: str | Path) -> tuple[Path, Path]:
    """The CSV and PNG beside ``json_path`` (same stem)."""
    p = Path(json_path)
    return p.with_suffix(".csv"), p.with_suffix(".png")
