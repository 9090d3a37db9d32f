"""Same seed, same episode: across reset/close cycles, processes and torch thread counts.

What the README's "Determinism" section promises, checked bit for bit on observations, rewards
and infos of Grasp-v0 with the shipped multi-hypothesis perception (render -> CNN -> Algorithm 1
-> mode check) and with the oracle.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

_SCRIPT = """
import hashlib, sys
import numpy as np, torch
torch.set_num_threads(int(sys.argv[1]))
sys.path.insert(0, sys.argv[3])
from test_determinism import episode_digests
print(" ".join(episode_digests(sys.argv[2], seeds=(0, 7))))
"""


def _digest(x: Any, h: Any) -> None:
    if isinstance(x, dict):
        for k in sorted(x):
            h.update(str(k).encode())
            _digest(x[k], h)
    elif isinstance(x, list | tuple):
        for v in x:
            _digest(v, h)
    elif isinstance(x, np.ndarray):
        h.update(str(x.dtype).encode() + str(x.shape).encode())
        h.update(np.ascontiguousarray(x).tobytes())
    else:
        h.update(repr(x).encode())


def episode_digests(perception: str, seeds: tuple[int, ...] = (0, 7), cycles: int = 1) -> list[str]:
    """SHA-256 of (reset obs, reset info, step obs, reward, flags, step info) per seeded episode
    of the scripted planner on Grasp-v0 (box), for ``cycles`` make/close cycles."""
    import gymnasium as gym

    import ambigrasp  # noqa: F401
    from ambigrasp.policies.scripted import ScriptedGraspPolicy

    out = []
    for _ in range(cycles):
        env = gym.make("ambigrasp/Grasp-v0", object="box", perception=perception)
        policy = ScriptedGraspPolicy(env.unwrapped.class_names)
        for seed in seeds:
            h = hashlib.sha256()
            obs, info = env.reset(seed=seed)
            _digest((obs, info), h)
            _digest(env.step(policy.predict(obs)), h)
            out.append(h.hexdigest())
        env.close()
    return out


@pytest.mark.parametrize("perception", ["oracle", "multi"])
def test_same_seed_same_episode_across_cycles_processes_and_threads(perception: str) -> None:
    import torch

    threads = torch.get_num_threads()
    here = episode_digests(perception, cycles=2)
    assert here[:2] == here[2:]  # reset/close cycles
    assert here[0] != here[1]  # and the digest does see the seed
    other = 2 if threads == 1 else 1
    env = {**os.environ, "OMP_NUM_THREADS": str(other)}
    r = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(other), perception, os.path.dirname(__file__)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == here[:2]  # another process, another torch thread count


def test_digest_sees_one_ulp() -> None:
    a = np.array([1.0, 2.0])
    b = a.copy()
    b[1] = np.nextafter(b[1], 3.0)
    ha, hb = hashlib.sha256(), hashlib.sha256()
    _digest({"x": a}, ha)
    _digest({"x": b}, hb)
    assert ha.hexdigest() != hb.hexdigest()
