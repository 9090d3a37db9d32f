"""``ambigrasp ablate``: objects x perception x action frame x policy x seeds on Grasp-v0.

The question of the project: does multi-hypothesis perception grasp better than a single
hypothesis, and how close does it come to the ground-truth oracle? Every cell is a success
rate over seeded episodes with a 95% Wilson interval; the policies are the scripted planner
trusting the robust pose (``scripted-naive``), the ambiguity-aware planner
(``scripted-aware``) and PPO with the DeepSets extractor (``ppo``; one policy per perception,
action frame and seed, trained on the preset's objects together, warm-started by behaviour
cloning the scripted-aware planner's successful actions under the same perception on
``ppo_bc_episodes`` episodes whose seeds ``300_000 + 1000 s + i`` no evaluation uses).

Pairing: for a given seed every (perception, frame, policy) arm sees the same episode seeds,
hence the same scenes. Ablation seed ``s`` uses episode seeds ``1_000_000 + 1000 s + i``.
The env is deterministic, so when both scripted planners choose the identical action after
the identical reset the measured outcome is shared rather than simulated twice.

Outputs (all written atomically): the ``--json`` file ``{"results": [...], ...}``, and in
``--out`` ``ablation.md`` (a table pooled over seeds) and ``ablation.png`` (bars with the
Wilson intervals). ``--resume`` keeps the rows already in ``--json`` and runs the rest.

Execution: one (perception, frame, seed) unit per sweep cell, in this process, in a local
process pool (``--workers N``) or as one Ray task per unit (``--ray auto|ADDRESS``); the rows
are the same whichever ran them (``ambigrasp.policies.sweep``).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import gymnasium as gym
import numpy as np

from ambigrasp.envs.objects import OBJECT_NAMES
from ambigrasp.fileio import write_text_atomic
from ambigrasp.policies.ablation_io import table_lines, write_png, write_results
from ambigrasp.policies.evaluate import run_episode, success_bars, wilson_interval
from ambigrasp.policies.sweep import run_cells, single_thread_worker

if TYPE_CHECKING:
    from ambigrasp.envs.grasp import ActionFrame
    from ambigrasp.envs.perception_modes import PerceptionMode

PERCEPTIONS: tuple[PerceptionMode, ...] = ("oracle", "single", "multi")
ACTION_FRAMES: tuple[ActionFrame, ...] = ("world", "object")
POLICIES: tuple[str, ...] = ("scripted-naive", "scripted-aware", "ppo")
ENV_ID = "ambigrasp/Grasp-v0"
_EPISODE_SEED_BASE = 1_000_000
_EPISODE_SEED_STRIDE = 1000
_BC_SEED_BASE = 300_000  # demonstration episodes of PPO's warm start: never evaluated


@dataclass(frozen=True)
class AblationConfig:
    """One ablation sweep.

    Attributes:
        preset: the preset it started from ("quick", "full").
        objects: objects evaluated (and trained on, by the PPO arm).
        perceptions, action_frames, policies: the arms (subsets of the module constants).
        seeds: ablation seeds (>= 1; the presets use 3).
        episodes: evaluation episodes per (object, arm, seed).
        ppo_steps: PPO training steps per (perception, frame, seed).
        ppo_n_steps: PPO rollout length (steps per update).
        ppo_bc_episodes: demonstration episodes of the behaviour-cloning warm start of PPO
            (0: PPO from scratch).
        checkpoints: estimator checkpoint stem per perception (None: the shipped one).
        image_size: perception image side (px).
    """

    preset: str
    objects: tuple[str, ...]
    perceptions: tuple[PerceptionMode, ...] = PERCEPTIONS
    action_frames: tuple[ActionFrame, ...] = ACTION_FRAMES
    policies: tuple[str, ...] = POLICIES
    seeds: tuple[int, ...] = (0, 1, 2)
    episodes: int = 5
    ppo_steps: int = 64
    ppo_n_steps: int = 64
    ppo_bc_episodes: int = 0
    checkpoints: tuple[tuple[str, str | None], ...] = ()
    image_size: int = 128

    def __post_init__(self) -> None:
        for name, values, allowed in (
            ("objects", self.objects, OBJECT_NAMES),
            ("perceptions", self.perceptions, PERCEPTIONS),
            ("action_frames", self.action_frames, ACTION_FRAMES),
            ("policies", self.policies, POLICIES),
        ):
            bad = [v for v in values if v not in allowed]
            if bad or not values:
                raise ValueError(
                    f"{name} must be a non-empty subset of {list(allowed)}, got {list(values)}"
                )
        if not self.seeds:
            raise ValueError("seeds must hold at least one seed")
        for name in ("episodes", "ppo_steps", "ppo_n_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.ppo_bc_episodes, int) or self.ppo_bc_episodes < 0:
            raise ValueError(f"ppo_bc_episodes must be an int >= 0, got {self.ppo_bc_episodes!r}")

    def checkpoint(self, perception: str) -> str | None:
        return dict(self.checkpoints).get(perception)


PRESETS: dict[str, dict[str, Any]] = {
    # Measured on the 2-core machine: see the README's "Policies and the ablation".
    "quick": dict(
        objects=("cube", "box"), episodes=5, ppo_steps=64, ppo_n_steps=64, ppo_bc_episodes=16
    ),
    # Sized for one 2-core session (~25 min with --workers 2): 3 seeds x 20 episodes per cell,
    # PPO 1024 grasp attempts per (perception, frame, seed) on all objects at once.
    # PPO starts from a behaviour-cloned copy of the scripted-aware planner (800 episodes:
    # with 200 and 100 epochs the clone alone lifted 93% under oracle perception, with 800
    # and 300 epochs 100%, 20 episodes per object; README, "Policies and the ablation").
    "full": dict(
        objects=OBJECT_NAMES, episodes=20, ppo_steps=1024, ppo_n_steps=256, ppo_bc_episodes=800
    ),
}


def preset_config(preset: str, seed: int = 0, n_seeds: int = 3, **overrides: Any) -> AblationConfig:
    """The named preset, seeds ``seed .. seed + n_seeds - 1``, with non-None ``overrides``."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {list(PRESETS)}, got {preset!r}")
    if not isinstance(n_seeds, int) or n_seeds < 1:
        raise ValueError(f"n_seeds must be an int >= 1, got {n_seeds!r}")
    kwargs = dict(PRESETS[preset])
    kwargs.update({k: v for k, v in overrides.items() if v is not None})
    return AblationConfig(preset=preset, seeds=tuple(range(seed, seed + n_seeds)), **kwargs)


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The episode seeds every arm uses for ablation seed ``seed``."""
    base = _EPISODE_SEED_BASE + _EPISODE_SEED_STRIDE * seed
    return [base + i for i in range(episodes)]


def check_checkpoints(cfg: AblationConfig) -> None:
    """Raise a ValueError naming every estimator perception without a checkpoint."""
    from ambigrasp.envs.estimator_eval import resolve_checkpoint
    from ambigrasp.envs.estimator_perception import CHECKPOINT_DIR, shipped_checkpoint

    missing = []
    for mode in cfg.perceptions:
        if mode == "oracle":
            continue
        given = cfg.checkpoint(mode)
        if given is not None:
            try:
                resolve_checkpoint(given)
            except FileNotFoundError as exc:
                missing.append(f"{mode}: {given} (given): {exc}")
        elif shipped_checkpoint(mode) is None:
            missing.append(f"{mode}: {CHECKPOINT_DIR / mode}.safetensors is not installed")
    if missing:
        raise ValueError(
            "the ablation needs an estimator checkpoint for every estimated perception mode; "
            + "; ".join(missing)
            + ". Train/export them (`ambigrasp train-estimator ... --export`), pass "
            "--single-checkpoint/--multi-checkpoint, or restrict the arms with "
            "--perception oracle"
        )


# -------------------------------------------------------------------- rows
class AblationRow(TypedDict):
    """One result row: an entry of the JSON's ``results`` (a plain dict, written as is)."""

    object: str
    perception: str
    action_frame: str
    policy: str
    seed: int
    """The ablation seed (its episodes: :func:`episode_seeds`)."""
    success_rate: float
    """successes / episodes."""
    episodes: int
    successes: int
    ci95: list[float]
    """[low, high] 95% Wilson interval of the success rate."""


RowKey = tuple[str, str, str, str, int]
"""(object, perception, action_frame, policy, seed): what identifies a row."""


def make_row(
    object_: str, perception: str, frame: str, policy: str, seed: int, successes: int, n: int
) -> AblationRow:
    """One result row (the JSON schema of ``results``)."""
    lo, hi = wilson_interval(successes, n)
    return {
        "object": object_,
        "perception": perception,
        "action_frame": frame,
        "policy": policy,
        "seed": seed,
        "success_rate": successes / n,
        "episodes": n,
        "successes": successes,
        "ci95": [lo, hi],
    }


def _key(row: AblationRow) -> RowKey:
    return (row["object"], row["perception"], row["action_frame"], row["policy"], row["seed"])


def pooled(rows: Sequence[AblationRow]) -> dict[tuple[str, str, str, str], tuple[int, int]]:
    """(successes, episodes) per (object, perception, frame, policy), summed over seeds."""
    out: dict[tuple[str, str, str, str], tuple[int, int]] = {}
    for r in rows:
        k = (r["object"], r["perception"], r["action_frame"], r["policy"])
        s, n = out.get(k, (0, 0))
        out[k] = (s + int(r["successes"]), n + int(r["episodes"]))
    return out


# ----------------------------------------------------------------- running
def _make_env(cfg: AblationConfig, object_: str | list[str], perception: str, frame: str):
    import ambigrasp  # noqa: F401  (registers the ids)

    kwargs: dict[str, Any] = dict(
        object=object_, perception=perception, action_frame=frame, image_size=cfg.image_size
    )
    if cfg.checkpoint(perception) is not None:
        kwargs["checkpoint"] = cfg.checkpoint(perception)
    return gym.make(ENV_ID, **kwargs)


def _scripted_rows(
    cfg: AblationConfig, object_: str, perception: str, frame: str, seed: int, todo: set[str]
) -> list[AblationRow]:
    """Run the scripted arms in ``todo`` on one (object, perception, frame, seed)."""
    from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy, ScriptedGraspPolicy

    env = _make_env(cfg, object_, perception, frame)
    try:
        names = env.unwrapped.class_names
        makers: dict[str, Callable[[], Any]] = {
            "scripted-naive": lambda: ScriptedGraspPolicy(names, action_frame=frame),
            "scripted-aware": lambda: AmbiguityAwareGraspPolicy(names, action_frame=frame),
        }
        policies = {p: makers[p]() for p in ("scripted-naive", "scripted-aware") if p in todo}
        wins = dict.fromkeys(policies, 0)
        for ep_seed in episode_seeds(seed, cfg.episodes):
            done: list[tuple[np.ndarray, bool]] = []
            for name, policy in policies.items():
                obs, _ = env.reset(seed=ep_seed)
                action = policy.predict(obs)
                same = [ok for a, ok in done if np.array_equal(a, action)]
                if same:
                    ok = same[0]
                else:
                    _, _, _, _, info = env.step(action)
                    ok = bool(info["is_success"])
                    done.append((action, ok))
                wins[name] += int(ok)
    finally:
        env.close()
    return [make_row(object_, perception, frame, p, seed, wins[p], cfg.episodes) for p in policies]


def _ppo_rows(
    cfg: AblationConfig, perception: PerceptionMode, frame: ActionFrame, seed: int, out: Path
) -> list[AblationRow]:
    """Train one PPO policy on every object, then evaluate it per object."""
    from ambigrasp.policies.train import PolicyTrainConfig, train

    tcfg = PolicyTrainConfig(
        object=",".join(cfg.objects),
        perception=perception,
        checkpoint=cfg.checkpoint(perception),
        action_frame=frame,
        image_size=cfg.image_size,
        total_timesteps=cfg.ppo_steps,
        n_steps=cfg.ppo_n_steps,
        batch_size=min(64, cfg.ppo_n_steps),
        seed=seed,
        bc_episodes=cfg.ppo_bc_episodes,
        bc_seed=_BC_SEED_BASE + _EPISODE_SEED_STRIDE * seed,
        out=str(out / "ppo"),
        checkpoint_freq=0,
        eval_episodes=0,
        tensorboard=False,
        progress=False,
    )
    result = train(tcfg)
    from ambigrasp.policies.rl import load_model

    model = load_model(result.model_path)
    rows = []
    for object_ in cfg.objects:
        env = _make_env(cfg, object_, perception, frame)
        try:
            wins = sum(
                run_episode(env, lambda o: model.predict(o, deterministic=True)[0], s)
                for s in episode_seeds(seed, cfg.episodes)
            )
        finally:
            env.close()
        rows.append(make_row(object_, perception, frame, "ppo", seed, int(wins), cfg.episodes))
    return rows


def _unit_rows(
    cfg: AblationConfig,
    perception: PerceptionMode,
    frame: ActionFrame,
    seed: int,
    have: frozenset[RowKey],
    out: Path,
) -> list[AblationRow]:
    """Every missing row of one (perception, frame, seed) unit: the scripted arms per object,
    then the PPO arm (one policy trained on all objects, evaluated per object)."""
    rows: list[AblationRow] = []
    scripted = [p for p in cfg.policies if p != "ppo"]
    for object_ in cfg.objects:
        todo = {p for p in scripted if (object_, perception, frame, p, seed) not in have}
        if todo:
            rows += _scripted_rows(cfg, object_, perception, frame, seed, todo)
    if "ppo" in cfg.policies and any(
        (o, perception, frame, "ppo", seed) not in have for o in cfg.objects
    ):
        rows += _ppo_rows(cfg, perception, frame, seed, out)
    return rows


def _run_unit(
    unit: tuple[PerceptionMode, ActionFrame, int],
    *,
    cfg: AblationConfig,
    have: frozenset[RowKey],
    out: Path,
) -> list[AblationRow]:
    """One sweep cell: the unit (perception, frame, seed) carries its seed."""
    return _unit_rows(cfg, *unit, have, out)


def run_ablation(
    cfg: AblationConfig,
    out: Path,
    json_path: Path,
    previous: Sequence[AblationRow] = (),
    progress: bool = True,
    workers: int = 1,
    ray: str | None = None,
) -> dict[str, Any]:
    """Run every missing cell, writing the JSON after each unit; then the table and the plot.

    ``workers`` > 1 runs the (perception, frame, seed) units in that many processes (spawned,
    so no GL context or torch thread pool is inherited); ``ray`` ("auto" or a cluster
    address) runs each unit as one Ray task instead (``ambigrasp.policies.sweep.run_cells``).
    The rows do not depend on either.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    check_checkpoints(cfg)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[AblationRow] = list(previous)
    have = frozenset(_key(r) for r in rows)
    t0 = time.perf_counter()
    units = [
        (perception, frame, seed)
        for perception in cfg.perceptions
        for frame in cfg.action_frames
        for seed in cfg.seeds
    ]

    def collect(_index: int, new: list[AblationRow]) -> None:
        nonlocal rows
        keys = {_key(n) for n in new}
        rows = [r for r in rows if _key(r) not in keys] + new
        _write_json(json_path, cfg, rows, time.perf_counter() - t0, complete=False)

    # A Ray task may run on another node or in another working directory: absolute paths.
    task_out = out.resolve() if ray is not None else out
    run_cells(
        functools.partial(_run_unit, cfg=cfg, have=have, out=task_out),
        units,
        workers=workers,
        ray=ray,
        initializer=single_thread_worker,
        on_result=collect,
        progress=progress,
        desc="ablate",
        unit="arm",
        label=lambda u: "/".join(map(str, u)),
    )
    payload = _write_json(json_path, cfg, rows, time.perf_counter() - t0, complete=True)
    write_text_atomic(out / "ablation.md", markdown_table(rows, cfg))
    plot_ablation(rows, cfg, out / "ablation.png")
    return payload


def _write_json(
    path: Path, cfg: AblationConfig, rows: list[AblationRow], seconds: float, complete: bool
) -> dict[str, Any]:
    def rank(values: Sequence[str], value: str) -> int:
        return values.index(value) if value in values else len(values)

    def sort_key(r: AblationRow) -> tuple[int, int, int, int, int]:
        return (
            rank(cfg.objects, r["object"]),
            rank(PERCEPTIONS, r["perception"]),
            rank(ACTION_FRAMES, r["action_frame"]),
            rank(POLICIES, r["policy"]),
            r["seed"],
        )

    return write_results(path, ENV_ID, cfg, rows, seconds, complete, sort_key)


# ----------------------------------------------------------------- reports
def _cell(s: int, n: int) -> str:
    lo, hi = wilson_interval(s, n)
    return f"{100 * s / n:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def markdown_table(rows: Sequence[AblationRow], cfg: AblationConfig) -> str:
    """Success rate [95% Wilson CI] in percent, pooled over seeds, one row per arm."""
    pool = pooled(rows)
    n_seeds = len({r["seed"] for r in rows})
    body = []
    for object_ in cfg.objects:
        for perception in cfg.perceptions:
            for frame in cfg.action_frames:
                cells = [object_, perception, frame]
                for p in cfg.policies:
                    s_n = pool.get((object_, perception, frame, p))
                    cells.append(_cell(*s_n) if s_n else "—")
                body.append(cells)
    lines = [
        f"Success rate [95% Wilson interval], % — {n_seeds} seed(s) x {cfg.episodes} episodes "
        f"pooled per cell; PPO {cfg.ppo_steps} training steps"
        + (
            f" after behaviour cloning of scripted-aware on {cfg.ppo_bc_episodes} episodes."
            if cfg.ppo_bc_episodes
            else " from scratch."
        ),
        "",
        *table_lines(["object", "perception", "frame", *cfg.policies], body),
    ]
    return "\n".join(lines) + "\n"


def plot_ablation(rows: Sequence[AblationRow], cfg: AblationConfig, path: Path) -> None:
    """Bars of the pooled success rate per arm with Wilson-interval error bars (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pool = pooled(rows)
    groups = [(p, f) for p in cfg.perceptions for f in cfg.action_frames]
    fig, axes = plt.subplots(
        len(cfg.objects),
        1,
        figsize=(max(6.0, 1.3 * len(groups)), 2.6 * len(cfg.objects)),
        squeeze=False,
        sharex=True,
    )
    x = np.arange(len(groups))
    for ax, object_ in zip(axes[:, 0], cfg.objects, strict=True):
        success_bars(
            ax,
            [
                (policy, [pool.get((object_, p, f, policy), (0, 0)) for p, f in groups])
                for policy in cfg.policies
            ],
        )
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success")
        ax.set_title(object_, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[-1, 0].set_xticks(x, [f"{p}\n{f}" for p, f in groups])
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="upper center",
        ncols=len(labels),
        fontsize=8,
        bbox_to_anchor=(0.5, 0.955),
        frameon=False,
    )
    fig.suptitle("Grasp-v0 success (95% Wilson intervals)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    write_png(fig, path)
