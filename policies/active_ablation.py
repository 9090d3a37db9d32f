"""``ambigrasp ablate-active``: (object, task) x perception x policy on ActiveGrasp-v0.

The question: when the task depends on what a view may hide, does a multi-hypothesis pose set
tell the robot when to look, and does looking close the gap to the oracle? Every cell is a
success rate over seeded episodes with its 95% Wilson interval and the mean number of looks;
the episodes whose *first* view leaves what the task needs open (``first_view_hides_task``:
the handle hidden, the marked cap not seen while the flip is open) are reported separately,
as are the shares of episodes that looked at all.

Policies: the scripted ``commit``, ``random-look`` and ``nbv``
(:mod:`ambigrasp.policies.active`), and ``ppo``, one learned policy per perception mode
trained on every case together (:mod:`ambigrasp.policies.active_train`: warm-started by
behaviour cloning nbv's won episodes on demonstration seeds no evaluation uses, then
optionally fine-tuned by PPO, ``ppo_steps``); its runs live in ``<out>/ppo/``. Pairing: for ablation seed ``s`` every (perception,
policy) arm of an (object, task) sees the episode seeds ``2_000_000 + 1000 s + i``, the same
scenes. One cell per (object, task, perception, policy) runs through
:func:`ambigrasp.policies.sweep.run_cells` (in this process, ``--workers N`` local processes
or ``--ray``); rows do not depend on which.

Outputs, written atomically: the ``--json`` file ``{"results": [...], ...}``; in ``--out``,
``ablation_active.md`` and ``ablation_active.png``. ``--resume`` keeps the rows in ``--json``.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from ambigrasp.fileio import write_text_atomic
from ambigrasp.policies.ablation_io import table_lines, write_png, write_results
from ambigrasp.policies.evaluate import success_bars, wilson_interval
from ambigrasp.policies.sweep import run_cells, single_thread_worker

if TYPE_CHECKING:
    from ambigrasp.envs.perception_modes import PerceptionMode

ENV_ID = "ambigrasp/ActiveGrasp-v0"
PERCEPTIONS: tuple[PerceptionMode, ...] = ("oracle", "single", "multi")
POLICIES: tuple[str, ...] = ("commit", "random-look", "nbv", "ppo")
SCRIPTED: tuple[str, ...] = ("commit", "random-look", "nbv")
CASES: tuple[tuple[str, str], ...] = (
    ("cup", "handle"),
    ("cup", "orient"),
    ("marked_cylinder", "orient"),
    ("asym_bracket", "orient"),
    ("cup", "lift"),
    ("marked_cylinder", "lift"),
    ("cube", "lift"),
)
"""(object, task) pairs: every feature task with each object it is defined on, and ``lift`` on
the two feature objects and the cube (the control where looking should not pay)."""
PRESETS: dict[str, dict[str, Any]] = {
    "quick": {"episodes": 10, "ppo": {"bc_episodes": 10, "ppo_steps": 0}},
    "full": {"episodes": 100, "ppo": {"bc_episodes": 200, "bc_epochs": 600, "ppo_steps": 3000}},
}
_EPISODE_SEED_BASE = 2_000_000
_EPISODE_SEED_STRIDE = 1000


@dataclass(frozen=True)
class ActiveAblationConfig:
    """One ``ablate-active`` run (JSON-serialisable)."""

    preset: str = "quick"
    seed: int = 0
    episodes: int = 10
    cases: tuple[tuple[str, str], ...] = CASES
    perceptions: tuple[PerceptionMode, ...] = PERCEPTIONS
    policies: tuple[str, ...] = POLICIES
    ppo: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Settings of the learned arm (:class:`~ambigrasp.policies.active_train.ActivePPOConfig`
    fields: bc_episodes, bc_epochs, ppo_steps, n_steps, learning_rate)."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {list(PRESETS)}, got {self.preset!r}")
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"episodes must be an int >= 1, got {self.episodes!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        for name, values, allowed in (
            ("perceptions", self.perceptions, PERCEPTIONS),
            ("policies", self.policies, POLICIES),
        ):
            bad = [v for v in values if v not in allowed]
            if bad or not values:
                raise ValueError(
                    f"{name} {bad or list(values)} not allowed; allowed: {list(allowed)}"
                )
        allowed_ppo = {"bc_episodes", "bc_epochs", "ppo_steps", "n_steps", "learning_rate"}
        unknown = sorted(set(self.ppo) - allowed_ppo)
        if unknown:
            raise ValueError(f"ppo settings {unknown} not allowed; allowed: {sorted(allowed_ppo)}")
        from ambigrasp.envs.features import validate_task

        for obj, task in self.cases:
            validate_task(task, (obj,))


def preset_config(preset: str, seed: int = 0, **overrides: Any) -> ActiveAblationConfig:
    """The preset's config, with any non-None override applied."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {list(PRESETS)}, got {preset!r}")
    fields = {**PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None}}
    return ActiveAblationConfig(preset=preset, seed=seed, **fields)


def episode_seeds(seed: int, episodes: int) -> list[int]:
    base = _EPISODE_SEED_BASE + _EPISODE_SEED_STRIDE * seed
    return [base + i for i in range(episodes)]


class ActiveAblationRow(TypedDict):
    """One result row: an entry of the JSON's ``results`` (a plain dict, written as is). The
    ``hidden_*`` figures count the episodes whose first view hides what the task needs, the
    ``shown_*`` ones the rest; a rate over no episode is None."""

    object: str
    task: str
    perception: str
    policy: str
    seed: int
    success_rate: float
    mean_looks: float
    """Extra views per episode."""
    episodes: int
    successes: int
    ci95: list[float]
    """[low, high] 95% Wilson interval of the success rate."""
    looked_share: float
    """Share of the episodes with at least one extra view."""
    diverged: int
    """Episodes whose physics diverged."""
    hidden_episodes: int
    hidden_successes: int
    hidden_success_rate: float | None
    hidden_mean_looks: float | None
    shown_episodes: int
    shown_successes: int
    shown_success_rate: float | None


RowKey = tuple[str, str, str, str, int]
"""(object, task, perception, policy, seed): what identifies a row."""


def _rate(successes: int, n: int) -> float | None:
    return successes / n if n else None


def run_cell(cell: tuple[str, str, str, str, int, int]) -> ActiveAblationRow:
    """One (object, task, perception, policy, seed, episodes) cell: its result row."""
    from ambigrasp.envs.active import ActiveGraspEnv
    from ambigrasp.policies.active import ActivePolicy, run_episode

    obj, task, perception, policy, seed, episodes = cell
    env = ActiveGraspEnv(task=task, object=obj, perception=perception)
    try:
        pol = ActivePolicy(policy, seed=seed)
        eps = [run_episode(env, pol, s) for s in episode_seeds(seed, episodes)]
    finally:
        env.close()
    return _episodes_row(obj, task, perception, policy, seed, eps)


def _episodes_row(
    obj: str, task: str, perception: str, policy: str, seed: int, eps: list[dict[str, Any]]
) -> ActiveAblationRow:
    n = len(eps)
    succ = sum(bool(e["success"]) for e in eps)
    hidden = [e for e in eps if e["first_view_hides_task"]]
    shown = [e for e in eps if not e["first_view_hides_task"]]
    hidden_succ = sum(bool(e["success"]) for e in hidden)
    shown_succ = sum(bool(e["success"]) for e in shown)
    lo, hi = wilson_interval(succ, n)
    return {
        "object": obj,
        "task": task,
        "perception": perception,
        "policy": policy,
        "seed": seed,
        "success_rate": succ / n,
        "mean_looks": float(np.mean([e["looks"] for e in eps])),
        "episodes": n,
        "successes": succ,
        "ci95": [lo, hi],
        "looked_share": float(np.mean([e["looks"] > 0 for e in eps])),
        "diverged": sum(bool(e["diverged"]) for e in eps),
        "hidden_episodes": len(hidden),
        "hidden_successes": hidden_succ,
        "hidden_success_rate": _rate(hidden_succ, len(hidden)),
        "hidden_mean_looks": float(np.mean([e["looks"] for e in hidden])) if hidden else None,
        "shown_episodes": len(shown),
        "shown_successes": shown_succ,
        "shown_success_rate": _rate(shown_succ, len(shown)),
    }


def run_ppo_unit(
    unit: tuple[str, int, int, tuple[tuple[str, str], ...]], *, out: Path, ppo: dict[str, Any]
) -> list[ActiveAblationRow]:
    """The learned arm of one perception: train (or reuse) one policy on every case, then
    evaluate it per case on the ablation's episode seeds."""
    from ambigrasp.policies.active_train import (
        ActivePPOConfig,
        evaluate_cases,
        load_active_model,
        train_active_ppo,
    )

    perception, seed, episodes, cases = unit
    pcfg = ActivePPOConfig(perception=perception, cases=cases, seed=seed, **ppo)
    run_dir = out / "ppo" / f"{perception}_s{seed}"
    model = load_active_model(run_dir, pcfg)
    if model is None:
        train_active_ppo(pcfg, run_dir)
        model = load_active_model(run_dir, pcfg)
    per_case = evaluate_cases(model, perception, cases, episode_seeds(seed, episodes))
    return [
        _episodes_row(obj, task, perception, "ppo", seed, eps)
        for (obj, task), eps in zip(cases, per_case, strict=True)
    ]


def _key(row: ActiveAblationRow) -> RowKey:
    return (row["object"], row["task"], row["perception"], row["policy"], row["seed"])


def run_active_ablation(
    cfg: ActiveAblationConfig,
    out: Path,
    json_path: Path,
    previous: Sequence[ActiveAblationRow] = (),
    progress: bool = True,
    workers: int = 1,
    ray: str | None = None,
) -> dict[str, Any]:
    """Run every missing cell, rewriting the JSON as each finishes; then the table and plot."""
    from ambigrasp.policies.ablation import AblationConfig, check_checkpoints

    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    check_checkpoints(
        AblationConfig(preset=cfg.preset, objects=("cup",), perceptions=cfg.perceptions)
    )
    out.mkdir(parents=True, exist_ok=True)
    rows: list[ActiveAblationRow] = list(previous)
    have = {_key(r) for r in rows}
    cells = [
        (obj, task, perception, policy, cfg.seed, cfg.episodes)
        for obj, task in cfg.cases
        for perception in cfg.perceptions
        for policy in cfg.policies
        if policy in SCRIPTED and (obj, task, perception, policy, cfg.seed) not in have
    ]
    ppo_units = [
        (perception, cfg.seed, cfg.episodes, tuple(cfg.cases))
        for perception in cfg.perceptions
        if "ppo" in cfg.policies
        and any((o, t, perception, "ppo", cfg.seed) not in have for o, t in cfg.cases)
    ]
    t0 = time.perf_counter()

    def collect(_index: int, row: ActiveAblationRow) -> None:
        rows.append(row)
        _write_json(json_path, cfg, rows, time.perf_counter() - t0, complete=False)

    run_cells(
        run_cell,
        cells,
        workers=workers,
        ray=ray,
        initializer=single_thread_worker,
        on_result=collect,
        progress=progress,
        desc="ablate-active",
        unit="cell",
        label=lambda c: "/".join(map(str, c[:4])),
    )
    if ppo_units:
        done = {_key(r) for r in rows}

        def collect_many(_index: int, new: list[ActiveAblationRow]) -> None:
            rows.extend(r for r in new if _key(r) not in done)
            _write_json(json_path, cfg, rows, time.perf_counter() - t0, complete=False)

        # A Ray task may run elsewhere: absolute paths.
        task_out = out.resolve()
        run_cells(
            functools.partial(run_ppo_unit, out=task_out, ppo=dict(cfg.ppo)),
            ppo_units,
            workers=min(workers, len(ppo_units)),
            ray=ray,
            initializer=single_thread_worker,
            on_result=collect_many,
            progress=progress,
            desc="ablate-active ppo",
            unit="perception",
            label=lambda u: u[0],
        )
    payload = _write_json(json_path, cfg, rows, time.perf_counter() - t0, complete=True)
    write_text_atomic(out / "ablation_active.md", markdown_table(payload["results"], cfg))
    plot_active(payload["results"], cfg, out / "ablation_active.png")
    return payload


def _write_json(
    path: Path,
    cfg: ActiveAblationConfig,
    rows: list[ActiveAblationRow],
    seconds: float,
    complete: bool,
) -> dict[str, Any]:
    cases = list(cfg.cases)

    def order(r: ActiveAblationRow) -> tuple[int, int, int, int]:
        case = (r["object"], r["task"])
        return (
            cases.index(case) if case in cases else len(cases),
            PERCEPTIONS.index(r["perception"]),
            POLICIES.index(r["policy"]) if r["policy"] in POLICIES else len(POLICIES),
            r["seed"],
        )

    return write_results(path, ENV_ID, cfg, rows, seconds, complete, order)


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f}"


def markdown_table(rows: Sequence[ActiveAblationRow], cfg: ActiveAblationConfig) -> str:
    """Per (object, task, perception): each policy's success %, looks per episode, and the
    success % on the episodes whose first view hides what the task needs."""
    by = {(r["object"], r["task"], r["perception"], r["policy"]): r for r in rows}
    head = ["object", "task", "perception"]
    for p in cfg.policies:
        head += [f"{p} success %", f"{p} looks", f"{p} hidden-first %"]
    body = []
    for obj, task in cfg.cases:
        for perception in cfg.perceptions:
            cells = [obj, task, perception]
            for p in cfg.policies:
                r = by.get((obj, task, perception, p))
                if r is None:
                    cells += ["—", "—", "—"]
                    continue
                cells += [
                    _pct(r["success_rate"]),
                    f"{r['mean_looks']:.2f}",
                    f"{_pct(r['hidden_success_rate'])} ({r['hidden_episodes']})",
                ]
            body.append(cells)
    lines = [
        f"ActiveGrasp-v0, {cfg.episodes} episodes per cell, seed {cfg.seed}; hidden-first: the "
        "episodes whose first view leaves what the task needs open (their count in brackets).",
        "",
        *table_lines(head, body),
    ]
    return "\n".join(lines) + "\n"


def plot_active(rows: Sequence[ActiveAblationRow], cfg: ActiveAblationConfig, path: Path) -> None:
    """Success per policy and perception for every (object, task), with Wilson intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r["object"], r["task"], r["perception"], r["policy"]): r for r in rows}
    fig, axes = plt.subplots(
        1, len(cfg.cases), figsize=(2.6 * len(cfg.cases), 3.2), squeeze=False, sharey=True
    )
    x = np.arange(len(cfg.perceptions))
    for ax, (obj, task) in zip(axes[0], cfg.cases, strict=True):
        series = []
        for policy in cfg.policies:
            counts = []
            for perception in cfg.perceptions:
                r = by.get((obj, task, perception, policy))
                counts.append((r["successes"], r["episodes"]) if r else (0, 0))
            series.append((policy, counts))
        success_bars(ax, series)
        ax.set_xticks(x, list(cfg.perceptions), fontsize=8)
        ax.set_title(f"{obj}\n{task}", fontsize=9)
        ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].set_ylabel("success")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=len(cfg.policies), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.88))
    write_png(fig, path)
