"""HypothesisSetExtractor: shape, permutation invariance, masking, use through policy_kwargs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from ambigrasp.envs.objects import OBJECT_NAMES
from ambigrasp.envs.observation import observation_space
from ambigrasp.policies.extractor import HypothesisSetExtractor, masked_mean_max


@pytest.fixture(scope="module")
def space():
    return observation_space(OBJECT_NAMES)


def _batch(space, n_hyp=(12, 1, 30), n_modes=(3, 1, 8), seed=0):
    rng = np.random.default_rng(seed)
    obs = {k: np.stack([space[k].sample() for _ in n_hyp]) for k in space.spaces}
    for b, (m, k) in enumerate(zip(n_hyp, n_modes, strict=True)):
        q = rng.normal(size=(30, 4))
        obs["pose_hypotheses"][b, :, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
        obs["hypothesis_mask"][b] = 0.0
        obs["hypothesis_mask"][b, :m] = 1.0
        w = rng.uniform(0.1, 1.0, size=k)
        obs["mode_weights"][b] = 0.0
        obs["mode_weights"][b, :k] = w / w.sum()
    return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in obs.items()}


def _extractor(space):
    torch.manual_seed(0)
    return HypothesisSetExtractor(space, features_dim=32).eval()


def test_output_shape(space):
    ext = _extractor(space)
    out = ext(_batch(space))
    assert out.shape == (3, 32)
    assert ext.features_dim == 32
    assert torch.isfinite(out).all()


def test_permuting_filled_slots_changes_nothing(space):
    ext = _extractor(space)
    obs = _batch(space)
    ref = ext(obs)
    perm_h = torch.randperm(12)
    perm_m = torch.randperm(3)
    p = {k: v.clone() for k, v in obs.items()}
    p["pose_hypotheses"][0, :12] = obs["pose_hypotheses"][0, perm_h]
    p["modes"][0, :3] = obs["modes"][0, perm_m]
    p["mode_weights"][0, :3] = obs["mode_weights"][0, perm_m]
    p["mode_scores"][0, :3] = obs["mode_scores"][0, perm_m]
    # Moving the filled slots to the end of the set (mask follows) is a permutation too.
    p["pose_hypotheses"][2] = torch.flip(obs["pose_hypotheses"][2], dims=[0])
    p["hypothesis_mask"][2] = torch.flip(obs["hypothesis_mask"][2], dims=[0])
    torch.testing.assert_close(ext(p), ref, atol=1e-5, rtol=1e-5)
    # ...while changing a filled slot does change the features.
    q = {k: v.clone() for k, v in obs.items()}
    q["pose_hypotheses"][0, 0, :3] += 0.05
    assert not torch.allclose(ext(q)[0], ref[0], atol=1e-6)
    # ...and so does a filled mode's score (the mode check's evidence is a mode feature).
    r = {k: v.clone() for k, v in obs.items()}
    r["mode_scores"][0, 0] = 1.0 - obs["mode_scores"][0, 0]
    assert not torch.allclose(ext(r)[0], ref[0], atol=1e-6)


def test_values_in_masked_slots_change_nothing(space):
    ext = _extractor(space)
    obs = _batch(space)
    ref = ext(obs)
    junk = {k: v.clone() for k, v in obs.items()}
    junk["pose_hypotheses"][0, 12:] = torch.rand(18, 7) * 2 - 1
    junk["pose_hypotheses"][1, 1:] = 0.0
    junk["modes"][0, 3:] = torch.rand(5, 7) * 2 - 1
    torch.testing.assert_close(ext(junk), ref, atol=1e-6, rtol=1e-6)


def test_empty_set_pools_to_zeros():
    h = torch.randn(2, 5, 4)
    pooled = masked_mean_max(h, torch.zeros(2, 5))
    assert torch.equal(pooled, torch.zeros(2, 8))


def test_missing_keys_are_a_clear_error():
    sp = spaces.Dict({"observation": spaces.Box(-1, 1, (3,))})
    with pytest.raises(ValueError, match="missing"):
        HypothesisSetExtractor(sp)


def test_ppo_trains_with_the_extractor_on_grasp_v0():
    import gymnasium as gym
    from stable_baselines3 import PPO

    import ambigrasp  # noqa: F401

    env = gym.make("ambigrasp/Grasp-v0", object="box")
    model = PPO(
        "MultiInputPolicy",
        env,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs=dict(
            features_extractor_class=HypothesisSetExtractor,
            features_extractor_kwargs=dict(features_dim=16),
        ),
    )
    before = [p.detach().clone() for p in model.policy.features_extractor.parameters()]
    model.learn(32)
    after = list(model.policy.features_extractor.parameters())
    assert isinstance(model.policy.features_extractor, HypothesisSetExtractor)
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    env.close()


def test_torch_quat_to_matrix_matches_numpy():
    import numpy as np
    import torch

    from ambigrasp.perception.rotations import quat_to_matrix
    from ambigrasp.policies.extractor import quat_to_matrix_torch

    q = np.random.default_rng(0).normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    got = quat_to_matrix_torch(torch.as_tensor(q)).numpy()
    np.testing.assert_allclose(got, quat_to_matrix(q), atol=1e-12)
    zero = quat_to_matrix_torch(torch.zeros(2, 4))
    assert torch.isfinite(zero).all()  # empty slots stay finite
