"""SB3 callbacks of ``ambigrasp train-policy``: progress bar, TensorBoard episode statistics,
learning-curve evaluations.

* :class:`TqdmCallback`: a tqdm bar over the env steps, showing the recent success rate.
* :class:`EpisodeStatsCallback`: at every rollout end, records through SB3's logger (so into
  TensorBoard when the run logs there) the statistics of the last ``window`` finished training
  episodes, read from each episode's last ``info`` (:class:`EpisodeStats`).
* :class:`EvalCurveCallback`: every ``eval_freq`` env steps (and at the start and the end of
  training), ``eval_episodes`` seeded episodes on a separate env with deterministic actions;
  the points ``(steps, success_rate)`` go to the run's ``curve.json`` after each evaluation
  (:mod:`ambigrasp.policies.curves` gathers the runs).
"""

from __future__ import annotations

import statistics
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from ambigrasp.policies.evaluate import run_episode

__all__ = [
    "STATS_TAGS",
    "EpisodeStats",
    "EpisodeStatsCallback",
    "EvalCurveCallback",
    "TqdmCallback",
]

STATS_TAGS: dict[str, str] = {
    "success_rate": "episode/success_rate",
    "episodes": "episode/window_episodes",
    "pred_ambiguous_share": "perception/pred_ambiguous_share",
    "gt_agreement": "perception/gt_agreement",
    "rot_err_deg_median": "perception/rot_err_deg_median",
    "looks_mean": "perception/looks_mean",
}
""":meth:`EpisodeStats.summary` key -> TensorBoard tag."""


class EpisodeStats:
    """Statistics of the last ``window`` finished episodes, each read from its last ``info``.

    ``summary()`` holds ``success_rate`` (share of ``info["is_success"]``) and ``episodes``
    always, and, over the episodes whose info has the keys (a perception that detected
    something; ground truth where the env computes it; ``ActiveGrasp-v0``'s looks):

    * ``pred_ambiguous_share``: share of episodes whose pose set was flagged ambiguous
      (``info["pred_ambiguous"]``, the view the episode acted on);
    * ``gt_agreement``: share where that flag equals the ground-truth label
      (``info["gt_ambiguous"]``);
    * ``rot_err_deg_median``: median rotation error of the robust pose, degrees, modulo the
      visual symmetries (``info["rot_err_deg"]``);
    * ``looks_mean``: mean number of extra views taken (``info["looks"]``).
    """

    def __init__(self, window: int = 100):
        if not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be an int >= 1, got {window!r}")
        self.window = window
        self._episodes: deque[dict[str, float]] = deque(maxlen=window)

    def add(self, info: Mapping[str, Any]) -> None:
        """Record one finished episode from its last ``info``."""
        row: dict[str, float] = {"success": float(bool(info.get("is_success", False)))}
        pred = info.get("pred_ambiguous")
        if pred is not None:
            row["pred_ambiguous"] = float(bool(pred))
            truth = info.get("gt_ambiguous")
            if truth is not None:
                row["agree"] = float(bool(pred) == bool(truth))
        for key in ("rot_err_deg", "looks"):
            if info.get(key) is not None:
                row[key] = float(info[key])
        self._episodes.append(row)

    def __len__(self) -> int:
        return len(self._episodes)

    def summary(self) -> dict[str, float]:
        """The statistics (see the class docstring); empty before the first episode."""
        if not self._episodes:
            return {}

        def values(key: str) -> list[float]:
            return [e[key] for e in self._episodes if key in e]

        out = {
            "success_rate": float(np.mean(values("success"))),
            "episodes": float(len(self._episodes)),
        }
        for name, key, reduce in (
            ("pred_ambiguous_share", "pred_ambiguous", statistics.fmean),
            ("gt_agreement", "agree", statistics.fmean),
            ("rot_err_deg_median", "rot_err_deg", statistics.median),
            ("looks_mean", "looks", statistics.fmean),
        ):
            found = values(key)
            if found:
                out[name] = float(reduce(found))
        return out


class EpisodeStatsCallback(BaseCallback):
    """Records :class:`EpisodeStats` of the training episodes at every rollout end under the
    tags of :data:`STATS_TAGS`; SB3 writes them with its next log dump (TensorBoard, when the
    model has a ``tensorboard_log``)."""

    def __init__(self, window: int = 100):
        super().__init__()
        self.stats = EpisodeStats(window)

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done:
                self.stats.add(info)
        return True

    def _on_rollout_end(self) -> None:
        for key, value in self.stats.summary().items():
            self.logger.record(STATS_TAGS[key], value)


class TqdmCallback(BaseCallback):
    """A tqdm progress bar over the env steps (SB3's own bar needs ``rich``, not a dependency),
    showing the success rate of ``stats`` (when given) at every rollout end."""

    def __init__(self, total: int, initial: int = 0, stats: EpisodeStats | None = None):
        super().__init__()
        self._total = total
        self._initial = initial
        self._stats = stats
        self._bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self._bar = tqdm(total=self._total, initial=self._initial, desc="train", unit="step")

    def _on_step(self) -> bool:
        if self._bar is not None:
            self._bar.update(self.training_env.num_envs)
        return True

    def _on_rollout_end(self) -> None:
        summary = self._stats.summary() if self._stats is not None else {}
        if self._bar is not None and summary:
            self._bar.set_postfix(success=f"{summary['success_rate']:.2f}", refresh=False)

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class EvalCurveCallback(BaseCallback):
    """Learning-curve points: success rate of the deterministic policy on ``eval_episodes``
    episodes of ``make_env()`` (episode i reset with ``eval_seed + i``: the same scenes at
    every point, so the curve moves with the policy only), at the start of training, every
    ``eval_freq`` env steps (the first step count at or past each multiple; with n vector
    envs the count moves n at a time) and at the end.

    After each point ``path`` is rewritten atomically with ``{**meta, "eval_freq",
    "eval_episodes", "eval_seed", "steps": [...], "success_rate": [...], "wall_s": [...]}``;
    ``wall_s`` is the wall-clock seconds of the run up to each point (training and the curve's
    own evaluations), summed over the parts of a resumed run: a part adds its time to the last
    point it keeps, so steps redone after a cut-off count once. ``points`` are those of an
    earlier part of the run (a resume), ``(steps, success_rate)`` or ``(steps, success_rate,
    wall_s)``, kept up to the step it resumes at; an earlier part without times (a curve from
    before ``wall_s``) leaves every later time ``None`` (JSON null) rather than a wrong total.
    The evaluation uses its own env and no training randomness, so it leaves training unchanged.
    """

    def __init__(
        self,
        make_env: Callable[[], gym.Env],
        path: str | Path,
        eval_freq: int,
        eval_episodes: int,
        eval_seed: int,
        meta: Mapping[str, Any],
        points: Sequence[tuple[int, float] | tuple[int, float, float | None]] = (),
    ):
        super().__init__()
        for name, value in (("eval_freq", eval_freq), ("eval_episodes", eval_episodes)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        self._make_env = make_env
        self.path = Path(path)
        self.eval_freq = eval_freq
        self.eval_episodes = eval_episodes
        self.eval_seed = eval_seed
        self.meta = dict(meta)
        self.points: list[tuple[int, float, float | None]] = []
        for point in points:
            if len(point) not in (2, 3):
                raise ValueError(
                    f"a curve point is (steps, success_rate[, wall_s]), got {tuple(point)!r}"
                )
            wall = point[2] if len(point) == 3 else None
            self.points.append(
                (int(point[0]), float(point[1]), None if wall is None else float(wall))
            )
        self._env: gym.Env | None = None
        self._next = 0
        self._t0 = time.perf_counter()
        self._wall0: float | None = 0.0

    def _on_training_start(self) -> None:
        steps = int(self.num_timesteps)
        self.points = [p for p in self.points if p[0] <= steps]
        self._t0 = time.perf_counter()
        # This part's time adds to the last kept point's; unknown stays unknown.
        self._wall0 = self.points[-1][2] if self.points else 0.0
        self._env = self._make_env()
        if not self.points or self.points[-1][0] < steps:
            self._evaluate()
        self._next = (steps // self.eval_freq + 1) * self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
            self._next = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        return True

    def _on_training_end(self) -> None:
        try:
            if self.points[-1][0] < self.num_timesteps:
                self._evaluate()
        finally:
            if self._env is not None:
                self._env.close()
                self._env = None

    def _evaluate(self) -> None:
        from ambigrasp.fileio import write_json_atomic

        assert self._env is not None  # made in _on_training_start
        model = self.model
        # A normalising training env: the policy acts on the statistics as they stand now
        # (read, not updated, by the evaluation).
        norm = model.get_vec_normalize_env()

        def act(obs: dict[str, np.ndarray]) -> np.ndarray:
            seen = norm.normalize_obs(obs) if norm is not None else obs
            return model.predict(seen, deterministic=True)[0]

        wins = sum(
            run_episode(self._env, act, self.eval_seed + i) for i in range(self.eval_episodes)
        )
        rate = wins / self.eval_episodes
        wall = None if self._wall0 is None else self._wall0 + time.perf_counter() - self._t0
        self.points.append((int(self.num_timesteps), rate, wall))
        self.logger.record("eval/success_rate", rate)
        write_json_atomic(
            self.path,
            {
                **self.meta,
                "eval_freq": self.eval_freq,
                "eval_episodes": self.eval_episodes,
                "eval_seed": self.eval_seed,
                "steps": [p[0] for p in self.points],
                "success_rate": [p[1] for p in self.points],
                "wall_s": [None if p[2] is None else round(p[2], 1) for p in self.points],
            },
        )
