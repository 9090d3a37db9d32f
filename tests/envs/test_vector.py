"""Gymnasium's own vector API on every registered id, as its docs tell users to call it:
``gym.make_vec`` in ``sync`` and ``async`` mode with the default (fork) start method, over
several episodes. Each case runs in a fresh interpreter: the fork must not inherit a GL
context from the test process."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ambigrasp import ENV_IDS

_SCRIPT = """
import sys
import gymnasium as gym
import numpy as np
import ambigrasp

env_id, mode, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
# ActiveGrasp-v0's default task (handle) takes the cup only; its lift takes every object.
extra = {"task": "lift"} if env_id == "ambigrasp/ActiveGrasp-v0" else {}
v = gym.make_vec(env_id, num_envs=2, vectorization_mode=mode, object="random", **extra)
obs, info = v.reset(seed=0)
ended = 0
for _ in range(steps):
    obs, reward, term, trunc, info = v.step(v.action_space.sample())
    ended += int(np.sum(term | trunc))
    assert info["gt_equivalent_quats"].shape[0] == 2
    assert info["gt_equivalent_mask"].any(axis=1).all()
v.close()
print("episodes_ended", ended)
"""

# Grasp-v0 ends every episode after its one attempt; Lift-v0 by truncation after 50 steps.
_STEPS = {"ambigrasp/Grasp-v0": 4, "ambigrasp/Lift-v0": 102}


def _run(code: str, *args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        start_new_session=True,
    )


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_runs_several_episodes(env_id: str, mode: str) -> None:
    steps = _STEPS.get(env_id, 102)
    r = _run(_SCRIPT, env_id, mode, str(steps))
    assert r.returncode == 0, r.stderr[-3000:]
    ended = int(r.stdout.split("episodes_ended")[1])
    assert ended >= 4  # at least two episodes per sub-env


def test_fork_after_rendering_raises_instead_of_hanging() -> None:
    code = """
import gymnasium as gym
import ambigrasp
e = gym.make("ambigrasp/Grasp-v0", object="cube")
e.reset(seed=0)  # renders: EGL is now initialised in this process
v = gym.make_vec("ambigrasp/Grasp-v0", num_envs=2, vectorization_mode="async", object="cube")
v.reset(seed=0)
"""
    r = _run(code, timeout=120)
    assert r.returncode != 0
    assert "forkserver" in r.stderr and "cannot be initialised again after a fork" in r.stderr
