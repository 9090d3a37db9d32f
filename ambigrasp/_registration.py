"""The one central list of environment ids. A behaviour change gets a new version id."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

# id -> (entry point, registered kwargs (JSON-serialisable), max_episode_steps)
_REGISTRY: dict[str, tuple[str, dict[str, Any], int | None]] = {
    "ambigrasp/Grasp-v0": (
        "ambigrasp.envs.grasp:GraspEnv",
        {"object": "random", "perception": "oracle"},
        None,
    ),
    "ambigrasp/Lift-v0": (
        "ambigrasp.envs.lift:LiftEnv",
        {"object": "random", "perception": "oracle"},
        50,  # envs.lift.EPISODE_STEPS: 2 s at 25 Hz, ends by truncation
    ),
    "ambigrasp/ActiveGrasp-v0": (
        "ambigrasp.envs.active:ActiveGraspEnv",
        {"task": "handle", "perception": "oracle"},
        None,  # the env ends itself: at most max_looks + 1 steps
    ),
}

ENV_IDS: tuple[str, ...] = tuple(_REGISTRY)


def register_envs() -> None:
    """Register every ambigrasp id with Gymnasium (idempotent)."""
    for env_id, (entry_point, kwargs, max_steps) in _REGISTRY.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id, entry_point=entry_point, kwargs=dict(kwargs), max_episode_steps=max_steps
        )
