"""The error paths that issue 14's typing changes made explicit (a ValueError that names the
bad value, where an AttributeError or a silently wrong tuple was before)."""

from __future__ import annotations

import pytest

from ambigrasp.envs.objects import _float3, _float4


def test_object_json_triples_and_quadruples():
    assert _float3([1, 0.005, 0.0001], "friction") == (1.0, 0.005, 0.0001)
    assert _float4([0.9, 0.9, 0.85, 1], "rgba") == (0.9, 0.9, 0.85, 1.0)
    assert all(type(x) is float for x in _float3([1, 2, 3], "friction"))
    with pytest.raises(ValueError, match=r"cup's friction must hold 3 numbers, got \[1, 2\]"):
        _float3([1, 2], "cup's friction")
    with pytest.raises(ValueError, match=r"rgba\['body'\] must hold 4 numbers, got \[1, 2, 3\]"):
        _float4([1, 2, 3], "cup's rgba['body']")


def test_collect_demonstrations_needs_an_ambigrasp_env():
    """The scripted expert reads the env's class_names: a registered non-ambigrasp env is
    refused by name (it was an AttributeError)."""
    from ambigrasp.policies.train import PolicyTrainConfig, collect_demonstrations

    cfg = PolicyTrainConfig(env="CartPole-v1", bc_episodes=0)
    with pytest.raises(ValueError, match=r"env='CartPole-v1' is not an ambigrasp env"):
        collect_demonstrations(cfg)
