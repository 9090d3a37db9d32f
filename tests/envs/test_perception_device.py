"""The envs' perception device (``PerceptionConfig.device``): validated, JSON round trip,
passed to the loaded estimator, the CPU default unchanged, a missing GPU named at gym.make."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import ambigrasp  # noqa: F401
from ambigrasp.envs.perception_modes import PerceptionConfig


def test_device_field_defaults_to_the_cpu_and_is_validated() -> None:
    assert PerceptionConfig().device == "cpu"
    cfg = PerceptionConfig(mode="multi", device="cuda:1")
    assert PerceptionConfig.from_value(json.loads(json.dumps(cfg.to_dict()))) == cfg
    for bad in ("gpu", "cuda:", "cpu:1", 0, None):
        with pytest.raises(
            ValueError,
            match=r"perception device=.*; allowed: 'auto', 'cpu', 'cuda' or 'cuda:N'",
        ):
            PerceptionConfig(mode="multi", device=bad)  # type: ignore[arg-type]


def test_estimator_runs_on_the_configured_device(monkeypatch: pytest.MonkeyPatch) -> None:
    default = gym.make("ambigrasp/Grasp-v0", object="cube", perception="multi")
    on_cpu = gym.make(
        "ambigrasp/Grasp-v0", object="cube", perception={"mode": "multi", "device": "cpu"}
    )
    try:
        est = on_cpu.unwrapped._perceiver.estimator
        assert est.device == torch.device("cpu")
        assert default.unwrapped._perceiver.estimator.device == torch.device("cpu")
        obs_a, _ = default.reset(seed=3)
        obs_b, _ = on_cpu.reset(seed=3)
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key], err_msg=key)
    finally:
        default.close()
        on_cpu.close()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match=r"device='cuda', but .*available: \['cpu'\]"):
        gym.make(
            "ambigrasp/Grasp-v0", object="cube", perception={"mode": "multi", "device": "cuda"}
        )
