"""Observation normalisation of trained policies, stored as JSON beside the policy.

``train-policy --normalize`` (the zoo key ``normalize``) trains on SB3's ``VecNormalize``: every
observation key is shifted and scaled by running statistics of the training observations and
clipped to +-``clip_obs``. A policy trained so must see its observations the same way when it is
evaluated or resumed, so the statistics travel with it: ``<model>.normalize.json`` beside each
checkpoint ``<model>.zip`` and beside ``final_model.zip`` (:func:`normalizer_path`).

SB3 and RL Zoo save them as ``vecnormalize.pkl``, a pickle; this JSON holds numbers only (the
per-key mean, variance and count, ``clip_obs`` and ``epsilon``), so a policy folder received
from someone else loads without running their code (the ``.zip`` itself still does; see
:mod:`ambigrasp.policies.rl`). :class:`ObservationNormalizer` applies them exactly as
``VecNormalize.normalize_obs`` does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FORMAT", "ObservationNormalizer", "normalizer_path"]

FORMAT = "ambigrasp-observation-normalizer"
_VERSION = 1


def normalizer_path(model_path: str | Path) -> Path:
    """``run/final_model.zip`` -> ``run/final_model.normalize.json`` (any ``.zip`` likewise)."""
    path = Path(model_path)
    return path.with_name(f"{path.stem}.normalize.json")


@dataclass(frozen=True)
class KeyStats:
    """Running statistics of one observation key (SB3's ``RunningMeanStd``)."""

    mean: np.ndarray
    var: np.ndarray
    count: float


@dataclass(frozen=True)
class ObservationNormalizer:
    """Frozen ``VecNormalize`` observation statistics: ``clip((obs - mean) / sqrt(var +
    epsilon), -clip_obs, clip_obs)`` per key, as float32."""

    stats: Mapping[str, KeyStats]
    clip_obs: float
    epsilon: float = 1e-8

    def __post_init__(self) -> None:
        if not (isinstance(self.clip_obs, int | float) and self.clip_obs > 0):
            raise ValueError(f"clip_obs must be > 0, got {self.clip_obs!r}")
        if not (isinstance(self.epsilon, int | float) and self.epsilon > 0):
            raise ValueError(f"epsilon must be > 0, got {self.epsilon!r}")
        for key, s in self.stats.items():
            if s.mean.shape != s.var.shape or np.any(s.var < 0) or not np.all(np.isfinite(s.mean)):
                raise ValueError(
                    f"statistics of {key!r}: mean and var must be finite arrays of one shape "
                    f"with var >= 0, got shapes {s.mean.shape} and {s.var.shape}"
                )

    # ----------------------------------------------------------- SB3
    @classmethod
    def from_vec_normalize(cls, venv: Any) -> ObservationNormalizer:
        """The current statistics of an SB3 ``VecNormalize`` (observations normalised, rewards
        not: that is all train-policy uses)."""
        if not getattr(venv, "norm_obs", False) or getattr(venv, "norm_reward", False):
            raise ValueError(
                "only a VecNormalize with norm_obs=True, norm_reward=False can be stored, got "
                f"norm_obs={getattr(venv, 'norm_obs', None)!r}, "
                f"norm_reward={getattr(venv, 'norm_reward', None)!r}"
            )
        rms = venv.obs_rms
        if not isinstance(rms, dict):
            raise ValueError("only Dict observations are supported (every ambigrasp env's)")
        stats = {
            k: KeyStats(np.array(r.mean, dtype=np.float64), np.array(r.var, dtype=np.float64),
                        float(r.count))
            for k, r in rms.items()
        }  # fmt: skip
        return cls(stats, float(venv.clip_obs), float(venv.epsilon))

    def load_into(self, venv: Any) -> None:
        """Set a ``VecNormalize``'s observation statistics to these (a resumed run)."""
        rms = venv.obs_rms
        if not isinstance(rms, dict) or set(rms) != set(self.stats):
            raise ValueError(
                f"the normaliser holds keys {sorted(self.stats)}, the env normalises "
                f"{sorted(rms) if isinstance(rms, dict) else 'a Box'}"
            )
        for key, s in self.stats.items():
            if rms[key].mean.shape != s.mean.shape:
                raise ValueError(
                    f"statistics of {key!r} have shape {s.mean.shape}, the env's {key!r} "
                    f"{rms[key].mean.shape}"
                )
            rms[key].mean = s.mean.copy()
            rms[key].var = s.var.copy()
            rms[key].count = s.count
        venv.clip_obs = self.clip_obs
        venv.epsilon = self.epsilon

    # ----------------------------------------------------------- use
    def normalize(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The normalised copy of a Dict observation (batched or not); keys without
        statistics pass through unchanged."""
        missing = sorted(set(self.stats) - set(obs))
        if missing:
            raise ValueError(f"the observation lacks the normalised keys {missing}")
        out: dict[str, np.ndarray] = {}
        for key, value in obs.items():
            s = self.stats.get(key)
            if s is None:
                out[key] = value
                continue
            scaled = (np.asarray(value) - s.mean) / np.sqrt(s.var + self.epsilon)
            out[key] = np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)
        return out

    # ----------------------------------------------------------- JSON
    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": _VERSION,
            "clip_obs": self.clip_obs,
            "epsilon": self.epsilon,
            "keys": {
                k: {"mean": s.mean.tolist(), "var": s.var.tolist(), "count": s.count}
                for k, s in self.stats.items()
            },
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any], where: str = "normaliser") -> ObservationNormalizer:
        if data.get("format") != FORMAT or data.get("version") != _VERSION:
            raise ValueError(
                f"{where}: not an ambigrasp observation normaliser (format {FORMAT!r} version "
                f"{_VERSION}), got format={data.get('format')!r} version={data.get('version')!r}"
            )
        try:
            stats = {
                str(k): KeyStats(
                    np.asarray(v["mean"], dtype=np.float64),
                    np.asarray(v["var"], dtype=np.float64),
                    float(v["count"]),
                )
                for k, v in dict(data["keys"]).items()
            }
            clip, eps = float(data["clip_obs"]), float(data["epsilon"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: malformed normaliser ({exc})") from None
        if not (math.isfinite(clip) and math.isfinite(eps)):
            raise ValueError(f"{where}: clip_obs and epsilon must be finite, got {clip}, {eps}")
        return cls(stats, clip, eps)

    def save(self, path: str | Path) -> Path:
        """Write atomically (temp file + rename); returns the path."""
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(Path(path), self.to_json())
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> ObservationNormalizer:
        import json

        path = Path(path)
        if not path.is_file():
            raise ValueError(f"observation normaliser {path} does not exist")
        return cls.from_json(json.loads(path.read_text()), str(path))
