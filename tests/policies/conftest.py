"""Policy tests: one torch thread (the machine's cores are shared) and small fixtures."""

from __future__ import annotations

import numpy as np
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture
def make_obs():
    """Build a detected observation of ``name`` from modes [(position, quat, weight), ...]."""
    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.envs.observation import empty_observation

    def build(name: str, modes, robust: int = 0, hypotheses=None) -> dict[str, np.ndarray]:
        obs = empty_observation(len(OBJECT_NAMES))
        order = sorted(range(len(modes)), key=lambda i: -modes[i][2])
        for slot, i in enumerate(order):
            t, q, w = modes[i]
            obs["modes"][slot] = np.concatenate([t, q])
            obs["mode_weights"][slot] = w
        t, q, _ = modes[robust]
        obs["pose"][:] = np.concatenate([t, q])
        hyps = hypotheses if hypotheses is not None else [(t, q) for t, q, _ in modes]
        for k, (t, q) in enumerate(hyps):
            obs["pose_hypotheses"][k] = np.concatenate([t, q])
            obs["hypothesis_mask"][k] = 1.0
        obs["object_class"][OBJECT_NAMES.index(name)] = 1.0
        obs["detection"][:] = (1.0, 0.9)
        return obs

    return build
