"""RobustPoseExtractor: Lift-v0's kept slices, in layout order, with the goals beside them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import ambigrasp  # noqa: F401  (registers the ids)
from ambigrasp.envs.lift import OBSERVATION_DIM, OBSERVATION_LAYOUT, split_observation
from ambigrasp.policies.extractor import LIFT_POLICY_SLICES, RobustPoseExtractor


@pytest.fixture(scope="module")
def lift_space():
    env = gym.make("ambigrasp/Lift-v0", object="box")
    try:
        yield env.observation_space
    finally:
        env.close()


def _batch(space, n=5, seed=0):
    space.seed(seed)
    obs = [space.sample() for _ in range(n)]
    return {k: torch.as_tensor(np.stack([o[k] for o in obs])) for k in space.spaces}


def test_keeps_the_named_slices_in_layout_order_then_the_goals(lift_space):
    ext = RobustPoseExtractor(lift_space)
    batch = _batch(lift_space)
    out = ext(batch).numpy()
    named = split_observation(batch["observation"].numpy())
    expected = np.concatenate(
        [named[k].reshape(len(out), -1) for k in LIFT_POLICY_SLICES]
        + [batch[k].numpy() for k in ("achieved_goal", "desired_goal", "object_axes_hand")],
        axis=1,
    )
    np.testing.assert_array_equal(out, expected)
    sizes = dict(OBSERVATION_LAYOUT)
    assert ext.features_dim == sum(sizes[k] for k in LIFT_POLICY_SLICES) + 6 + 6 == 40
    assert ext.extra_keys == ("achieved_goal", "desired_goal", "object_axes_hand")


def test_the_left_out_slices_change_nothing(lift_space):
    ext = RobustPoseExtractor(lift_space)
    batch = _batch(lift_space, seed=1)
    before = ext(batch)
    start = 0
    for name, size in OBSERVATION_LAYOUT:
        if name not in LIFT_POLICY_SLICES:
            batch["observation"][:, start : start + size] = 123.0
        start += size
    assert torch.equal(ext(batch), before)
    batch["observation"][:, 16] += 1.0  # the robust pose's w: kept
    assert not torch.equal(ext(batch), before)


def test_custom_slices_follow_the_layout_order(lift_space):
    ext = RobustPoseExtractor(lift_space, slices=("pose", "tcp_position_m"))
    assert ext.slices == ("tcp_position_m", "pose")
    batch = _batch(lift_space, seed=2)
    vec = batch["observation"]
    np.testing.assert_array_equal(ext(batch)[:, :3].numpy(), vec[:, :3].numpy())
    np.testing.assert_array_equal(ext(batch)[:, 3:10].numpy(), vec[:, 13:20].numpy())


@pytest.mark.parametrize(
    ("slices", "match"),
    [
        (("pose", "mode"), r"unknown \['mode'\]"),
        (("pose", "pose"), "repeated"),
        ((), "non-empty sequence"),
        ("pose", "non-empty sequence"),
    ],
)
def test_bad_slices_name_the_value_and_the_allowed_names(lift_space, slices, match):
    with pytest.raises(ValueError, match=match):
        RobustPoseExtractor(lift_space, slices=slices)


def test_other_spaces_are_a_clear_error():
    with pytest.raises(ValueError, match="'observation' key"):
        RobustPoseExtractor(spaces.Dict({"pose": spaces.Box(-1, 1, (7,))}))
    with pytest.raises(ValueError, match=rf"shape \({OBSERVATION_DIM},\)"):
        RobustPoseExtractor(spaces.Dict({"observation": spaces.Box(-1, 1, (10,))}))


def test_sac_her_trains_through_train_policy_with_the_pose_extractor(tmp_path):
    from ambigrasp.policies.train import PolicyTrainConfig, build_model, make_train_env

    cfg = PolicyTrainConfig(
        env="ambigrasp/Lift-v0",
        algo="sac",
        object="box",
        perception="oracle",
        extractor="pose",
        buffer_size=512,
        learning_starts=50,
        batch_size=32,
        tensorboard=False,
    )
    venv = make_train_env(cfg)
    try:
        model = build_model(cfg, venv, None)
        assert isinstance(model.policy.actor.features_extractor, RobustPoseExtractor)
        before = [p.detach().clone() for p in model.policy.actor.parameters()]
        model.learn(80)
        after = list(model.policy.actor.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
        assert model.policy.actor.latent_pi[0].in_features == 40  # 28 + goals 6 + axes 6
    finally:
        venv.close()
