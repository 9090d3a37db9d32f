"""Paired renders (``render-dataset --pair-turn-deg``) and the pose stage's motion-consistency
term (``PoseStageTrainConfig.consistency_weight``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from ambigrasp.perception.data import write_shard
from ambigrasp.perception.pose_stage import PoseStageConfig, quat_multiply_t
from ambigrasp.perception.rotations import (
    axis_angle_to_quat,
    geodesic_distance,
    quat_conjugate,
    quat_multiply,
)
from ambigrasp.perception.train_pose_stage import (
    CropSet,
    PoseStageTrainConfig,
    motion_consistency,
    slot_spread,
    train_pose_stage,
)
from tests.perception.toy import TOY_CLASSES, toy_sample


def _random_quats(rng: np.random.Generator, *shape: int) -> torch.Tensor:
    q = torch.from_numpy(rng.normal(size=(*shape, 4))).float()
    return q / q.norm(dim=-1, keepdim=True)


def test_consistency_is_zero_for_slots_that_follow_the_turn_whatever_their_symmetry() -> None:
    rng = np.random.default_rng(0)
    n, m = 5, 6
    target_a = _random_quats(rng, n)
    delta = _random_quats(rng, n)
    target_b = quat_multiply_t(delta, target_a)
    # Slots of the first crop: the label times any object-frame offset (a symmetry, or not).
    offsets = _random_quats(rng, n, m)
    q_a = quat_multiply_t(target_a[:, None, :], offsets)
    q_b = quat_multiply_t(target_b[:, None, :], offsets)
    scale = math.radians(15.0)  # below: 3e-3 rad, above the acos clamp's 1.4e-3 floor
    assert float(motion_consistency(q_a, q_b, target_a, target_b, scale)) < 3e-3
    # Sign flips of the quaternions change nothing.
    assert float(motion_consistency(-q_a, q_b, -target_a, target_b, scale)) < 3e-3
    # Slots that stand still while the object turns by alpha pay scale * (1 - exp(-alpha/scale)).
    alpha = math.radians(10.0)
    axis = np.array([0.0, 0.0, 1.0])
    turn = torch.from_numpy(axis_angle_to_quat(axis, alpha)).float().expand(n, 4)
    still = motion_consistency(q_a, q_a, target_a, quat_multiply_t(turn, target_a), scale)
    expected = scale * (1.0 - math.exp(-alpha / scale))
    assert float(still) == pytest.approx(expected, rel=1e-3)
    # A slot that jumps far pays at most the scale.
    far = motion_consistency(q_a, -q_a.flip(-1), target_a, target_a, scale)
    assert float(far) <= scale + 1e-6


def _descend(
    q_a: torch.Tensor,
    q_b0: torch.Tensor,
    target_a: torch.Tensor,
    target_b: torch.Tensor,
    scale: float,
    steps: int = 200,
) -> float:
    q_b = q_b0.clone().requires_grad_(True)
    opt = torch.optim.SGD([q_b], lr=0.05)
    for _ in range(steps):
        opt.zero_grad()
        qn = q_b / q_b.norm(dim=-1, keepdim=True)
        motion_consistency(q_a, qn, target_a, target_b, scale).backward()
        opt.step()
    qn = (q_b / q_b.norm(dim=-1, keepdim=True)).detach()
    return float(motion_consistency(q_a, qn, target_a, target_b, scale))


def _turned(q: torch.Tensor, deg: float, rng: np.random.Generator) -> torch.Tensor:
    """``q`` turned by ``deg`` about random axes (one per quaternion)."""
    axes = rng.normal(size=(*q.shape[:-1], 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    turn = torch.from_numpy(axis_angle_to_quat(axes, np.full(q.shape[:-1], math.radians(deg))))
    return quat_multiply_t(turn.float(), q)


def test_consistency_pulls_near_slots_onto_the_moved_first_and_lets_far_ones_be() -> None:
    """Near-linear below the scale (a slot 15 deg off is pulled in), flat far above it (a
    slot at a jump between equivalent poses, 150 deg off, is left where it is)."""
    rng = np.random.default_rng(1)
    target_a = _random_quats(rng, 3)
    delta = torch.from_numpy(axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), 0.3)).float()
    target_b = quat_multiply_t(delta.expand(3, 4), target_a)
    q_a = quat_multiply_t(target_a[:, None, :], _random_quats(rng, 3, 4))
    moved = quat_multiply_t(delta.expand(3, 1, 4), q_a)
    scale = math.radians(15.0)
    near = _turned(moved, 15.0, rng)
    start = float(motion_consistency(q_a, near, target_a, target_b, scale))
    assert _descend(q_a, near, target_a, target_b, scale) < 0.2 * start
    far = _turned(moved, 150.0, rng)
    start = float(motion_consistency(q_a, far, target_a, target_b, scale))
    assert start == pytest.approx(scale, rel=1e-3)
    assert _descend(q_a, far, target_a, target_b, scale) > 0.99 * start


def test_gate_leaves_out_pairs_whose_slot_sets_differ_in_spread() -> None:
    """A pair whose first crop's slots lie on a circle and whose second crop's are one pose
    (a cue came into view) is left out; pairs of alike spreads count fully."""
    rng = np.random.default_rng(3)
    m = 12
    target_a = _random_quats(rng, 2)
    target_b = target_a.clone()  # no turn: the consistency asks the same slots twice
    circle = torch.from_numpy(
        axis_angle_to_quat(np.tile([0.0, 0.0, 1.0], (m, 1)), np.linspace(0, 2 * np.pi, m + 1)[:-1])
    ).float()
    spread = quat_multiply_t(target_a[:, None, :], circle.expand(2, m, 4))
    collapsed = target_a[:, None, :].expand(2, m, 4)
    assert float(slot_spread(collapsed).max()) < 1e-2
    assert math.degrees(float(slot_spread(spread).min())) > 60.0
    scale, gate = math.radians(15.0), math.radians(20.0)
    # Pair 0: spread -> collapsed (a cue appeared); pair 1: collapsed -> collapsed, 10 deg apart.
    q_a = torch.stack([spread[0], collapsed[1]])
    q_b = torch.stack([collapsed[0], _turned(collapsed[1, :1], 10.0, rng).expand(m, 4)])
    ungated = motion_consistency(q_a, q_b, target_a, target_b, scale)
    gated = motion_consistency(q_a, q_b, target_a, target_b, scale, gate)
    only_pair_1 = motion_consistency(q_a[1:], q_b[1:], target_a[1:], target_b[1:], scale)
    assert float(gated) == pytest.approx(float(only_pair_1) / 2, rel=1e-2)
    only_pair_0 = motion_consistency(q_a[:1], q_b[:1], target_a[:1], target_b[:1], scale)
    assert float(only_pair_0) > 0.8 * scale  # most slots of the circle are far: ~tau each
    assert float(ungated) - float(gated) == pytest.approx(float(only_pair_0) / 2, rel=1e-2)
    with pytest.raises(ValueError, match=r"consistency_gate_deg=-1\.0; allowed: >= 0"):
        PoseStageTrainConfig(consistency_gate_deg=-1.0)


def test_min_spread_leaves_out_collapsed_pairs_and_keeps_spread_ones() -> None:
    """``min_spread``: a pair of collapsed slot sets (an unambiguous view, slots 10 deg off the
    turn) weighs ``1 - exp(-(s / s0)^2)`` ~ 0; a pair of sets spread on a circle counts fully."""
    rng = np.random.default_rng(4)
    m = 12
    target_a = _random_quats(rng, 2)
    target_b = target_a.clone()
    circle = torch.from_numpy(
        axis_angle_to_quat(np.tile([0.0, 0.0, 1.0], (m, 1)), np.linspace(0, 2 * np.pi, m + 1)[:-1])
    ).float()
    spread = quat_multiply_t(target_a[:1, None, :], circle[None])
    collapsed = target_a[1:, None, :].expand(1, m, 4)
    # Pair 0: a circle and the same circle turned 10 deg about another axis; pair 1: one pose
    # and the same pose 10 deg off.
    q_a = torch.cat([spread, collapsed])
    q_b = torch.cat(
        [_turned(spread, 10.0, rng), _turned(collapsed[:, :1], 10.0, rng).expand(1, m, 4)]
    )
    scale, s0 = math.radians(15.0), math.radians(20.0)
    per = [
        float(
            motion_consistency(
                q_a[i : i + 1], q_b[i : i + 1], target_a[i : i + 1], target_b[i : i + 1], scale
            )
        )
        for i in range(2)
    ]
    assert min(per) > 0.3 * scale  # both pairs pay without the gate
    gated = float(motion_consistency(q_a, q_b, target_a, target_b, scale, min_spread=s0))
    s_spread = float(torch.minimum(slot_spread(q_a[:1]), slot_spread(q_b[:1])))
    w0 = 1.0 - math.exp(-((s_spread / s0) ** 2))
    w1 = 1.0 - math.exp(-((float(slot_spread(q_a[1:])) / s0) ** 2))
    assert w0 > 0.99 and w1 < 1e-3
    assert gated == pytest.approx((w0 * per[0] + w1 * per[1]) / 2, rel=1e-3)
    assert gated == pytest.approx(per[0] / 2, rel=1e-2)
    with pytest.raises(ValueError, match=r"consistency_min_spread_deg=-2\.0; allowed: >= 0"):
        PoseStageTrainConfig(consistency_min_spread_deg=-2.0)


def _pair_shards(directory: Path, pairs: int, seed: int, turn_deg: float = 20.0) -> None:
    """Toy pairs: each image twice (the same objects in the same order), the second labelled
    with every object turned about the camera's z by a known angle (the image is the toy's
    first; only the labels' bookkeeping is checked here)."""
    directory.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(pairs):
        a = toy_sample(rng, num_objects=2)
        b = {k: np.copy(v) for k, v in a.items()}
        turn = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), math.radians(turn_deg))
        b["quaternions"] = quat_multiply(turn, a["quaternions"]).astype(np.float32)
        samples += [a, b]
    write_shard(
        directory / "s_0000.npz",
        samples,
        {"class_names": list(TOY_CLASSES), "seed": seed, "pair_turn_deg": turn_deg},
    )


def _plain_shards(directory: Path, images: int, seed: int) -> Path:
    """Unpaired toy shards (two objects per image)."""
    directory.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    write_shard(
        directory / "s_0000.npz",
        [toy_sample(rng, num_objects=2) for _ in range(images)],
        {"class_names": list(TOY_CLASSES), "seed": seed},
    )
    return directory


def test_crop_set_pairs_the_objects_of_each_pair_of_images(tmp_path: Path) -> None:
    _pair_shards(tmp_path / "pairs", 3, 0)
    crops = CropSet(tmp_path / "pairs")
    assert crops.pair_turn_deg == 20.0 and len(crops) == 12
    first = np.flatnonzero(crops.pair_first)
    np.testing.assert_array_equal(first, [0, 1, 4, 5, 8, 9])
    np.testing.assert_array_equal(crops.partner[first], first + 2)
    np.testing.assert_array_equal(crops.partner[first + 2], first)
    np.testing.assert_array_equal(crops.classes[first], crops.classes[first + 2])
    rel = quat_multiply(crops.quaternions[first + 2], quat_conjugate(crops.quaternions[first]))
    np.testing.assert_allclose(np.degrees(geodesic_distance(rel, rel[:1])), 0.0, atol=1e-3)
    # Truncation drops a partner it cuts off.
    cut = CropSet(tmp_path / "pairs", max_objects=7)
    assert len(cut) == 7 and cut.partner[5] == -1 and not cut.pair_first[5]
    assert cut.partner[4] == 6 and cut.pair_first[4]
    # Unpaired shards have no partners.
    plain = CropSet(_plain_shards(tmp_path / "plain", 2, 2))
    assert plain.pair_turn_deg == 0.0 and (plain.partner == -1).all() and not plain.pair_first.any()


def test_training_with_consistency_draws_pairs_and_logs_the_term(tmp_path: Path) -> None:
    _pair_shards(tmp_path / "train", 6, 0)
    val = _plain_shards(tmp_path / "val", 4, 1)
    arch = PoseStageConfig(
        num_classes=2,
        num_hypotheses=3,
        crop_size=32,
        widths=(8, 8, 16, 16),
        hidden=32,
        allocentric=False,
    )
    cfg = PoseStageTrainConfig(
        num_hypotheses=3,
        steps=4,
        batch_size=8,
        log_interval=2,
        eval_interval=100,
        val_objects=8,
        consistency_weight=1.0,
        checkpoint_interval=100,
    )
    train_pose_stage(tmp_path / "train", val, tmp_path / "run", cfg, arch, log=lambda _m: None)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    logged = [r["consistency_deg"] for r in lines if "consistency_deg" in r]
    assert len(logged) == 2 and all(0.0 <= v <= 15.0 for v in logged)
    # Without pairs the term is refused before anything is written; odd batches too.
    with pytest.raises(ValueError, match="needs training shards rendered in pairs"):
        train_pose_stage(val, val, tmp_path / "bad", cfg, arch, log=lambda _m: None)
    assert not (tmp_path / "bad" / "metrics.jsonl").exists()
    with pytest.raises(ValueError, match=r"batch_size=7; allowed: even"):
        PoseStageTrainConfig(batch_size=7, consistency_weight=1.0)
    with pytest.raises(ValueError, match=r"consistency_scale_deg=0\.0; allowed"):
        PoseStageTrainConfig(consistency_scale_deg=0.0)


def test_slot_turn_follow_tells_slots_that_follow_the_turn_from_slots_that_stand_still() -> None:
    from bench_helpers import load_benchmark

    bench = load_benchmark("slot_turn_follow")
    rng = np.random.default_rng(4)
    axis = np.array([0.0, 0.0, 1.0])
    six = axis_angle_to_quat(np.tile(axis, (6, 1)), np.radians(60.0 * np.arange(6)))
    base = np.array([1.0, 0.0, 0.0, 0.0])
    offsets = np.radians(12.0 * np.arange(5))  # five slots 12 deg apart
    follow, still = [], []
    for _ in range(40):
        turn = rng.uniform(0.0, 2 * np.pi)
        truth = quat_multiply(base, axis_angle_to_quat(axis, turn))
        equivalents = quat_multiply(truth[None], six)
        # Slots that follow: the truth turned by a fixed offset (and any of the six poses).
        k = rng.integers(0, 6, len(offsets))
        q_follow = quat_multiply(
            equivalents[k], axis_angle_to_quat(np.tile(axis, (len(offsets), 1)), offsets)
        )
        # Slots that stand still about the axis whatever the view.
        q_still = axis_angle_to_quat(np.tile(axis, (len(offsets), 1)), offsets)
        follow.append(bench.turn_offsets(q_follow, equivalents))
        still.append(bench.turn_offsets(q_still, equivalents))
    gap = np.abs(follow[0] - np.arange(5) * 0.2)
    np.testing.assert_allclose(np.minimum(gap, 1.0 - gap), 0.0, atol=1e-6)  # on the circle
    f, s = bench.follow_stats(np.stack(follow)), bench.follow_stats(np.stack(still))
    assert f["slot_follow_median"] > 0.999 and s["slot_follow_median"] < 0.4
    assert f["views"] == 40 and f["slots"] == 5
    with pytest.raises(ValueError, match="no equivalent pose but the truth"):
        bench.turn_offsets(q_still, equivalents[:1])
