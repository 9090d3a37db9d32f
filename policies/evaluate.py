"""Policy evaluation: success rates with 95% Wilson intervals over seeded episodes."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (Wilson 1927)."""
    if n <= 0:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class EvalResult:
    """Outcome of evaluating one policy on one object."""

    object: str
    successes: int
    episodes: int

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes

    @property
    def ci95(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.episodes)

    def to_dict(self) -> dict[str, float | int | list[float]]:
        lo, hi = self.ci95
        return {"success_rate": self.success_rate, "episodes": self.episodes, "ci95": [lo, hi]}


Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


def success_bars(ax: Any, series: Sequence[tuple[str, Sequence[tuple[int, int]]]]) -> None:
    """Grouped bars of success rates with 95% Wilson-interval error bars on a matplotlib
    ``ax``: one bar series per ``(label, [(successes, episodes) per group])``; a group with
    0 episodes leaves a gap. The groups sit at x = 0, 1, ..."""
    width = 0.8 / max(1, len(series))
    for j, (label, counts) in enumerate(series):
        rate, lo_err, hi_err = [], [], []
        for s, n in counts:
            if n == 0:
                rate.append(np.nan)
                lo_err.append(0.0)
                hi_err.append(0.0)
                continue
            lo, hi = wilson_interval(s, n)
            rate.append(s / n)
            lo_err.append(max(0.0, s / n - lo))  # Wilson bounds can miss p by 1 ulp
            hi_err.append(max(0.0, hi - s / n))
        x = np.arange(len(counts)) + (j - (len(series) - 1) / 2) * width
        ax.bar(x, rate, width, yerr=[lo_err, hi_err], capsize=2, label=label)


def run_episode(env: gym.Env, policy: Policy, seed: int) -> bool:
    """Reset ``env`` with ``seed``, act with ``policy`` until the episode ends; success?"""
    obs, _ = env.reset(seed=seed)
    success = False
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
        success = bool(info.get("is_success", False))
    return success


def evaluate_policy(
    make_env: Callable[[str], gym.Env],
    policy_for_env: Callable[[gym.Env], Policy],
    objects: Sequence[str],
    episodes: int,
    seed: int,
    progress: bool = True,
) -> dict[str, EvalResult]:
    """Run ``episodes`` seeded episodes per object; episode i uses seed ``seed + i``.

    ``make_env(object_name)`` builds the env; ``policy_for_env(env)`` returns a callable
    mapping an observation to an action.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    results: dict[str, EvalResult] = {}
    bar = tqdm(total=episodes * len(objects), disable=not progress, desc="eval", unit="ep")
    for name in objects:
        env = make_env(name)
        try:
            policy = policy_for_env(env)
            wins = 0
            for i in range(episodes):
                wins += int(run_episode(env, policy, seed + i))
                bar.update(1)
            results[name] = EvalResult(name, wins, episodes)
        finally:
            env.close()
    bar.close()
    return results
