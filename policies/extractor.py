"""A permutation-invariant SB3 features extractor for the perceived pose set.

The hypothesis slots and the mode slots of the observation are sets: their order carries no
information, and empty slots (``hypothesis_mask == 0``, ``mode_weight == 0``) carry none
either. :class:`HypothesisSetExtractor` is a DeepSets encoder (Zaheer et al., NeurIPS 2017):
one MLP shared by every slot, then masked mean and max pooling (modes: weight-averaged and
max pooled), so permuting the filled slots or changing the values in empty ones changes
nothing. The remaining keys (robust pose, ambiguity vector, class, detection) go through their
own MLP, with any further keys of the space (``ActiveGrasp-v0``'s ``views``, ``looks_left``,
``target_direction``, ``task``) flattened beside them; everything is concatenated and
projected to ``features_dim``.

Each pose enters as its position (metres, world), its position relative to the robust pose
(in centimetres, where the hypotheses differ) and its rotation matrix (9 values), which,
unlike the quaternion, is continuous and the same for q and -q.

Use it through ``policy_kwargs``::

    PPO("MultiInputPolicy", env,
        policy_kwargs=dict(features_extractor_class=HypothesisSetExtractor,
                           features_extractor_kwargs=dict(features_dim=128)))
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from ambigrasp.perception.rotations import rotation_matrix_entries

SET_KEYS: tuple[str, ...] = (
    "pose_hypotheses",
    "hypothesis_mask",
    "modes",
    "mode_weights",
    "mode_scores",
)
OTHER_KEYS: tuple[str, ...] = ("pose", "ambiguity", "object_class", "detection")
_POSE_FEATURES = 15  # position (3) + relative position (3) + rotation matrix (9)
_RELATIVE_SCALE = 100.0  # metres -> centimetres: hypotheses differ by millimetres to centimetres


def quat_to_matrix_torch(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` of w-x-y-z quaternions ``(..., 4)`` (normalised here).

    Zero quaternions (empty slots) give finite values; they are masked out downstream.
    """
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    w, x, y, z = q.unbind(-1)
    m = torch.stack(rotation_matrix_entries(w, x, y, z), dim=-1)
    return m.reshape(*q.shape[:-1], 3, 3)


def pose_features(poses: torch.Tensor, anchor_m: torch.Tensor) -> torch.Tensor:
    """Per-pose features ``(..., 15)`` from ``(..., 7)`` poses and the anchor ``(B, 3)``.

    ``poses`` is ``(B, N, 7)`` (a set) or ``(B, 7)`` (one pose).
    """
    pos = poses[..., :3]
    anchor = anchor_m.unsqueeze(1) if poses.dim() == 3 else anchor_m
    rot = quat_to_matrix_torch(poses[..., 3:]).flatten(-2)
    return torch.cat([pos, (pos - anchor) * _RELATIVE_SCALE, rot], dim=-1)


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


def masked_mean_max(h: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Pool a set ``(B, N, D)``: weighted mean and max over slots with weight > 0 -> ``(B, 2D)``.

    An empty set pools to zeros.
    """
    present = weights > 0
    w = torch.where(present, weights, torch.zeros_like(weights))
    total = w.sum(dim=1, keepdim=True)
    mean = (h * w.unsqueeze(-1)).sum(dim=1) / total.clamp_min(1e-8)
    neg = torch.finfo(h.dtype).min
    mx = torch.where(present.unsqueeze(-1), h, torch.full_like(h, neg)).amax(dim=1)
    any_present = present.any(dim=1, keepdim=True)
    mx = torch.where(any_present, mx, torch.zeros_like(mx))
    mean = torch.where(any_present, mean, torch.zeros_like(mean))
    return torch.cat([mean, mx], dim=-1)


class HypothesisSetExtractor(BaseFeaturesExtractor):
    """DeepSets over the hypothesis and mode slots, an MLP over the other keys.

    Args:
        observation_space: the env's ``spaces.Dict`` (keys of
            :func:`ambigrasp.envs.observation.observation_space`).
        features_dim: size of the output features.
        set_hidden: hidden and output width of the shared per-slot MLP.
        other_hidden: width of the MLP over the non-set keys.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        features_dim: int = 128,
        set_hidden: int = 64,
        other_hidden: int = 64,
    ):
        missing = [k for k in (*SET_KEYS, *OTHER_KEYS) if k not in observation_space.spaces]
        if missing:
            raise ValueError(
                f"HypothesisSetExtractor needs the observation keys {list(SET_KEYS + OTHER_KEYS)}; "
                f"missing {missing} (use SB3's default extractor for other spaces)"
            )
        for name, value in (
            ("features_dim", features_dim),
            ("set_hidden", set_hidden),
            ("other_hidden", other_hidden),
        ):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        super().__init__(observation_space, features_dim)
        # Keys beyond the pose set's (ActiveGrasp-v0's views, looks left, target direction,
        # task) join the other keys' MLP, flattened, in sorted order.
        self.extra_keys = tuple(
            sorted(k for k in observation_space.spaces if k not in (*SET_KEYS, *OTHER_KEYS))
        )
        other_in = _POSE_FEATURES + sum(
            int(np.prod(_shape(observation_space.spaces[k])))
            for k in (*OTHER_KEYS, *self.extra_keys)
            if k != "pose"
        )
        self.hypothesis_net = _mlp([_POSE_FEATURES, set_hidden, set_hidden])
        self.mode_net = _mlp([_POSE_FEATURES + 2, set_hidden, set_hidden])  # + weight, score
        self.other_net = _mlp([other_in, other_hidden, other_hidden])
        self.head = _mlp([4 * set_hidden + other_hidden, features_dim])

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        pose = observations["pose"]
        anchor = pose[:, :3]
        hyp = self.hypothesis_net(pose_features(observations["pose_hypotheses"], anchor))
        hyp_pooled = masked_mean_max(hyp, observations["hypothesis_mask"])
        weights = observations["mode_weights"]
        mode_in = torch.cat(
            [
                pose_features(observations["modes"], anchor),
                weights.unsqueeze(-1),
                observations["mode_scores"].unsqueeze(-1),
            ],
            dim=-1,
        )
        mode_pooled = masked_mean_max(self.mode_net(mode_in), weights)
        other = torch.cat(
            [pose_features(pose, anchor)]
            + [observations[k] for k in OTHER_KEYS if k != "pose"]
            + [observations[k].flatten(1) for k in self.extra_keys],
            dim=-1,
        )
        return self.head(torch.cat([hyp_pooled, mode_pooled, self.other_net(other)], dim=-1))


LIFT_POLICY_SLICES: tuple[str, ...] = (
    "tcp_position_m",
    "tcp_velocity_m_s",
    "finger_opening_m",
    "finger_velocity_m_s",
    "yaw_sin_cos",
    "object_rel_tcp_m",
    "pose",
    "object_class",
)
"""The slices of ``Lift-v0``'s ``observation`` :class:`RobustPoseExtractor` reads by default:
the hand's state, the perceived object's offset and its robust pose, and the detected class.
Left out: the mode slots and their weights, the ambiguity entries and the detection entries."""


class RobustPoseExtractor(BaseFeaturesExtractor):
    """``Lift-v0``'s hand state and perceived robust pose, with the goals; no learned layers.

    Lifting needs where the object is and how it lies, which the robust pose (Algorithm 1's
    output) carries; the other perceived slices of the flat ``observation`` vector (the mode
    slots, their weights, the ambiguity vector, the detection score) vary from reset to reset
    under estimated perception while they are constant under ``oracle``, and VecNormalize
    scales each of them to unit variance. SB3's ``CombinedExtractor`` hands them all to the
    networks; this extractor keeps only ``slices`` of ``observation`` (names of
    :data:`ambigrasp.envs.lift.OBSERVATION_LAYOUT`, in layout order) and flattens every other
    key (``achieved_goal``, ``desired_goal``) beside them, in sorted order. It selects, so it
    is equally right on raw and on VecNormalize-d observations.

    Args:
        observation_space: ``Lift-v0``'s ``spaces.Dict`` (an ``observation`` Box of
            :data:`ambigrasp.envs.lift.OBSERVATION_DIM` values).
        slices: the layout names to keep (default :data:`LIFT_POLICY_SLICES`).
    """

    def __init__(
        self, observation_space: gym.spaces.Dict, slices: Sequence[str] = LIFT_POLICY_SLICES
    ):
        from ambigrasp.envs.lift import OBSERVATION_DIM, OBSERVATION_LAYOUT

        spaces_ = getattr(observation_space, "spaces", {})
        if "observation" not in spaces_:
            raise ValueError(
                "RobustPoseExtractor needs Lift-v0's observation Dict (an 'observation' key); "
                f"got keys {sorted(spaces_)}"
            )
        shape = _shape(spaces_["observation"])
        if shape != (OBSERVATION_DIM,):
            raise ValueError(
                f"RobustPoseExtractor: 'observation' must have shape ({OBSERVATION_DIM},) "
                f"(Lift-v0's layout), got {shape}"
            )
        names = [name for name, _ in OBSERVATION_LAYOUT]
        if isinstance(slices, str) or not slices:
            raise ValueError(f"slices must be a non-empty sequence of names from {names}")
        unknown = [s for s in slices if s not in names]
        if unknown or len(set(slices)) != len(slices):
            raise ValueError(
                f"slices {list(slices)!r}: unknown {unknown} or repeated names; allowed: {names}"
            )
        index: list[int] = []
        start = 0
        for name, size in OBSERVATION_LAYOUT:
            if name in slices:
                index.extend(range(start, start + size))
            start += size
        self.slices = tuple(n for n in names if n in slices)
        self.extra_keys = tuple(sorted(k for k in spaces_ if k != "observation"))
        extra = sum(int(np.prod(_shape(spaces_[k]))) for k in self.extra_keys)
        super().__init__(observation_space, len(index) + extra)
        self.index: torch.Tensor
        self.register_buffer("index", torch.as_tensor(index, dtype=torch.long), persistent=False)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        kept = observations["observation"].index_select(1, self.index)
        return torch.cat([kept] + [observations[k].flatten(1) for k in self.extra_keys], dim=1)


def default_policy_kwargs(observation_space: gym.spaces.Space) -> dict:
    """``policy_kwargs`` using :class:`HypothesisSetExtractor` where the space has the pose-set
    keys (``Grasp-v0``), else an empty dict (SB3's default ``CombinedExtractor``)."""
    spaces_ = getattr(observation_space, "spaces", {})
    if all(k in spaces_ for k in (*SET_KEYS, *OTHER_KEYS)):
        return {"features_extractor_class": HypothesisSetExtractor}
    return {}


def _shape(space: gym.spaces.Space) -> tuple[int, ...]:
    """A Box's shape (every key this extractor reads is a Box)."""
    if space.shape is None:
        raise ValueError(f"observation space {space} has no shape; allowed: a Box")
    return tuple(int(x) for x in space.shape)
