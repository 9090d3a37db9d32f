"""Loss of Eq. 7-10: rotation term, meta-loss, hypotheses dropout, full loss by hand."""

from __future__ import annotations

import math

import pytest
import torch
from toy import toy_config

from ambigrasp.perception.loss import (
    Target,
    encode_targets,
    hypothesis_dropout_mask,
    loss_schedule,
    meta_loss,
    multi_hypothesis_loss,
    rotation_angle,
)
from ambigrasp.perception.model import ModelOutput, MultiHypothesisSSD, preprocess


def _qz(theta: float) -> torch.Tensor:
    return torch.tensor([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)])


def test_rotation_angle_values_and_sign_invariance() -> None:
    q = _qz(0.0)
    assert rotation_angle(_qz(math.pi / 2), q).item() == pytest.approx(math.pi / 2, abs=1e-5)
    assert rotation_angle(_qz(2.5), q).item() == pytest.approx(2.5, abs=1e-5)
    assert rotation_angle(-_qz(0.7), _qz(0.2)).item() == pytest.approx(0.5, abs=1e-4)
    # q and -q are one rotation: clamped to arccos(1 - 1e-6) ~ 1.4e-3 rad, not pi.
    assert rotation_angle(-q, q).item() < 2e-3


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_gradient_finite_when_prediction_equals_target(sign: float) -> None:
    raw = (sign * _qz(0.3)).clone().requires_grad_(True)
    q = torch.nn.functional.normalize(raw, dim=-1)
    rotation_angle(q, _qz(0.3)).backward()
    assert torch.isfinite(raw.grad).all()


def test_relaxed_meta_loss_by_hand() -> None:
    losses = torch.tensor([[1.0, 3.0, 2.0, 6.0]])
    active = torch.ones(1, 4, dtype=torch.bool)
    eps = 0.05
    expected = (1 - eps * 4 / 3) * 1.0 + eps / 3 * 12.0
    assert meta_loss(losses, active, eps).item() == pytest.approx(expected)
    # Dropped hypotheses are ignored, M' = 2 of {3, 6}.
    active2 = torch.tensor([[False, True, False, True]])
    assert meta_loss(losses, active2, eps).item() == pytest.approx((1 - 2 * eps) * 3 + eps * 9)
    # A single active hypothesis (and M = 1) is the plain loss.
    assert meta_loss(losses, torch.tensor([[False, False, True, False]]), eps).item() == 2.0
    assert meta_loss(torch.tensor([[4.0]]), torch.ones(1, 1, dtype=torch.bool), eps).item() == 4.0


def test_relaxed_with_zero_epsilon_is_hard_min() -> None:
    g = torch.Generator().manual_seed(0)
    losses = torch.rand(20, 7, generator=g) * 3
    active = torch.ones(20, 7, dtype=torch.bool)
    torch.testing.assert_close(meta_loss(losses, active, 0.0), losses.min(dim=1).values)
    near = meta_loss(losses, active, 1e-9)
    torch.testing.assert_close(near, losses.min(dim=1).values)


def test_relaxed_gradient_split() -> None:
    # Eq. 7: weight (1 - eps) on the winner, eps / (M - 1) on each other hypothesis.
    losses = torch.tensor([[1.0, 3.0, 2.0]], requires_grad=True)
    meta_loss(losses, torch.ones(1, 3, dtype=torch.bool), 0.1).backward()
    torch.testing.assert_close(losses.grad, torch.tensor([[0.9, 0.05, 0.05]]))


def test_soft_winner_pulls_every_near_hypothesis_and_not_the_far_ones() -> None:
    """``soft_scale`` s: the winner term is sum_j r_j L_j with r = softmax(-(L/s)^2 / 2)
    (no gradient through r); two hypotheses 0.10 and 0.12 rad from the label share the pull,
    one at 1.0 rad (another pose the view allows) gets only eps / (M - 1); s -> 0 is Eq. 7."""
    losses = torch.tensor([[0.10, 0.12, 1.0]], requires_grad=True)
    active = torch.ones(1, 3, dtype=torch.bool)
    s, eps = 0.15, 0.1
    value = meta_loss(losses, active, eps, soft_scale=s)
    value.backward()
    z = torch.tensor([0.10, 0.12, 1.0]) / s
    r = torch.softmax(-0.5 * z**2, dim=0)
    w_min, w_sum = 1 - eps * 3 / 2, eps / 2
    assert value.item() == pytest.approx(w_min * float((r * losses[0]).sum()) + w_sum * 1.22)
    torch.testing.assert_close(losses.grad[0], w_min * r + w_sum)
    g = losses.grad[0]
    assert g[0] > 0.4 and g[1] > 0.35 and g[2] < eps / 2 + 1e-6
    # Dropped hypotheses take no responsibility; a tiny scale is the hard minimum.
    drop = torch.tensor([[False, True, True]])
    r2 = torch.softmax(-0.5 * (torch.tensor([0.12, 1.0]) / s) ** 2, dim=0)
    assert meta_loss(losses.detach(), drop, 0.0, soft_scale=s).item() == pytest.approx(
        float(r2[0] * 0.12 + r2[1] * 1.0)
    )
    hard = meta_loss(losses.detach(), active, eps)
    torch.testing.assert_close(meta_loss(losses.detach(), active, eps, soft_scale=1e-4), hard)
    with pytest.raises(ValueError, match=r"soft_scale=-1\.0; allowed: >= 0"):
        meta_loss(losses, active, eps, soft_scale=-1.0)


def test_soft_wta_config_is_checked() -> None:
    from ambigrasp.perception.train_pose_stage import PoseStageTrainConfig

    assert PoseStageTrainConfig(wta_soft_deg=8.0).wta_soft_deg == 8.0
    assert PoseStageTrainConfig().wta_soft_deg == 10.0  # the shipped protocol's
    assert PoseStageTrainConfig(wta="annealed").wta == "annealed"  # inert there, not refused
    with pytest.raises(ValueError, match=r"wta_soft_deg=-1\.0; allowed: \[0, 90\]"):
        PoseStageTrainConfig(wta_soft_deg=-1.0)


def test_annealed_top_k() -> None:
    losses = torch.tensor([[4.0, 1.0, 3.0, 2.0]])
    active = torch.ones(1, 4, dtype=torch.bool)
    assert meta_loss(losses, active, 0.0, "annealed", top_k=4).item() == pytest.approx(2.5)
    assert meta_loss(losses, active, 0.0, "annealed", top_k=2).item() == pytest.approx(1.5)
    assert meta_loss(losses, active, 0.0, "annealed", top_k=1).item() == pytest.approx(1.0)
    # More winners than active hypotheses: mean of the active ones.
    act = torch.tensor([[True, False, True, False]])
    assert meta_loss(losses, act, 0.0, "annealed", top_k=3).item() == pytest.approx(3.5)


def test_schedules() -> None:
    start, end = loss_schedule(0.0, 30), loss_schedule(1.0, 30)
    assert (start.epsilon, start.beta, start.top_k) == pytest.approx((0.05, 3.0, 1))
    assert (end.epsilon, end.beta) == pytest.approx((0.01, 10.0))
    ks = [loss_schedule(t / 10, 30, "annealed").top_k for t in range(11)]
    assert ks[0] == 30 and ks[5:] == [1] * 6 and ks == sorted(ks, reverse=True)
    with pytest.raises(ValueError, match=r"progress=1.5"):
        loss_schedule(1.5, 3)


def test_dropout_never_drops_all() -> None:
    g = torch.Generator().manual_seed(0)
    keep = hypothesis_dropout_mask(5000, 3, 0.9, g)
    assert keep.any(dim=1).all()
    keep = hypothesis_dropout_mask(4000, 10, 0.5, g)
    assert keep.any(dim=1).all()
    assert keep.float().mean().item() == pytest.approx(0.5, abs=0.02)
    assert hypothesis_dropout_mask(100, 1, 0.5, g).all()


def _tiny_case(quats: torch.Tensor, depth_offsets: torch.Tensor) -> tuple:
    cfg = toy_config(quats.shape[0])
    anchors = torch.tensor([[16.0, 16.0, 10.0, 10.0], [48.0, 48.0, 10.0, 10.0]])
    depth_anchor = torch.tensor([0.2, 0.2])
    target = Target(
        boxes=torch.tensor([[11.0, 11.0, 21.0, 21.0]]),  # exactly anchor 0
        classes=torch.tensor([0]),
        quaternions=_qz(0.0)[None],
        depths_m=torch.tensor([0.2]),
        centers_px=torch.tensor([[16.0, 16.0]]),
    )
    m = quats.shape[0]
    out = ModelOutput(
        logits=torch.zeros(1, 2, 3),
        box_offsets=torch.tensor([[[0.5, 0.0, 0.0, 0.0], [9.0, 9.0, 9.0, 9.0]]]),
        center_offsets=torch.tensor([[[0.0, 2.0], [9.0, 9.0]]]),
        quaternions=torch.stack([quats, torch.ones(m, 4) / 2])[None],
        depth_offsets=torch.stack([depth_offsets, torch.zeros(m)])[None],
    )
    return out, [target], anchors, depth_anchor, cfg


def test_full_loss_equals_hand_computation() -> None:
    quats = torch.stack([_qz(0.0), _qz(math.pi / 2)])
    out, targets, anchors, depth_anchor, cfg = _tiny_case(quats, torch.tensor([0.0, 1.0]))
    sched = loss_schedule(0.0, 2)  # eps 0.05, beta 3
    terms = multi_hypothesis_loss(out, targets, anchors, depth_anchor, cfg, sched, dropout_p=0.0)
    cls = 2 * math.log(3)  # one positive + its only negative, uniform logits
    fit = 0.5 * 0.5**2 + (2.0 - 0.5)  # smooth-L1 of 0.5 and of 2
    l0 = math.acos(1 - 1e-6)  # exact hypothesis, clamped
    l1 = math.pi / 2 + 3 * 0.5  # 90 deg + lambda * smoothL1(1)
    meta = (1 - 0.05 * 2) * l0 + 0.05 * (l0 + l1)
    assert terms.num_positives == 1
    assert terms.classification.item() == pytest.approx(cls, rel=1e-5)
    assert terms.fit.item() == pytest.approx(fit, rel=1e-5)
    assert terms.pose.item() == pytest.approx(meta, rel=1e-4)
    assert terms.total.item() == pytest.approx(cls + fit + 3 * meta, rel=1e-5)
    assert terms.best_angle_rad.item() == pytest.approx(l0, rel=2e-2)  # float32 acos near 1


def test_single_hypothesis_is_plain_loss() -> None:
    out, targets, anchors, depth_anchor, cfg = _tiny_case(
        _qz(math.pi / 2)[None], torch.tensor([1.0])
    )
    terms = multi_hypothesis_loss(
        out, targets, anchors, depth_anchor, cfg, loss_schedule(0.0, 1), dropout_p=0.5
    )
    assert terms.pose.item() == pytest.approx(math.pi / 2 + 1.5, rel=1e-5)


def test_hard_negative_mining_ratio() -> None:
    cfg = toy_config(2)
    torch.manual_seed(0)
    model = MultiHypothesisSSD(cfg)
    out = model(preprocess(torch.zeros(1, 64, 64, 3, dtype=torch.uint8)))
    # Make exactly 5 background anchors confidently wrong: with one positive, the 3 hardest
    # negatives are among them, so the class loss is large; without mining it would average out.
    logits = torch.zeros_like(out.logits)
    logits[0, :, 0] = 10.0
    logits[0, 100:105, 1] = 20.0
    target = Target(
        boxes=torch.tensor([[10.0, 10.0, 22.0, 22.0]]),
        classes=torch.tensor([1]),
        quaternions=_qz(0.0)[None],
        depths_m=torch.tensor([0.15]),
        centers_px=torch.tensor([[16.0, 16.0]]),
    )
    out = out._replace(logits=logits)
    terms = multi_hypothesis_loss(
        out, [target], model.anchors, model.depth_anchor_m(), cfg, loss_schedule(0.0, 2)
    )
    p = terms.num_positives
    # Each positive (true class 2, background logit 10) and each of the 3p mined negatives
    # (class-2 logit 20 vs background 10) costs ~10.
    assert p >= 1
    assert terms.classification.item() == pytest.approx((p * 10.0 + 3 * p * 10.0) / p, rel=1e-3)


def test_loss_backward_finite_on_random_model() -> None:
    cfg = toy_config(4)
    torch.manual_seed(0)
    model = MultiHypothesisSSD(cfg)
    out = model(preprocess(torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)))
    target = Target(
        boxes=torch.tensor([[10.0, 10.0, 30.0, 30.0]]),
        classes=torch.tensor([0]),
        quaternions=_qz(1.0)[None],
        depths_m=torch.tensor([0.15]),
        centers_px=torch.tensor([[20.0, 20.0]]),
    )
    empty = Target(
        torch.zeros(0, 4),
        torch.zeros(0, dtype=torch.int64),
        torch.zeros(0, 4),
        torch.zeros(0),
        torch.zeros(0, 2),
    )
    terms = multi_hypothesis_loss(
        out,
        [target, empty],
        model.anchors,
        model.depth_anchor_m(),
        cfg,
        loss_schedule(0.3, 4),
        generator=torch.Generator().manual_seed(0),
    )
    terms.total.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    with pytest.raises(ValueError, match=r"one target per image"):
        multi_hypothesis_loss(
            out, [target], model.anchors, model.depth_anchor_m(), cfg, loss_schedule(0.0, 4)
        )


def test_sparse_pose_output_gives_the_same_loss_and_gradients() -> None:
    """Training computes the pose head at the positive anchors only (pose_index)."""
    cfg = toy_config(4)
    torch.manual_seed(0)
    model = MultiHypothesisSSD(cfg).eval()
    x = preprocess(torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8))
    target = Target(
        boxes=torch.tensor([[10.0, 10.0, 30.0, 30.0], [34.0, 30.0, 60.0, 58.0]]),
        classes=torch.tensor([0, 1]),
        quaternions=torch.stack([_qz(1.0), _qz(-2.0)]),
        depths_m=torch.tensor([0.15, 0.12]),
        centers_px=torch.tensor([[20.0, 20.0], [47.0, 44.0]]),
    )
    targets = [target, target._replace(boxes=target.boxes + 2.0)]
    sched = loss_schedule(0.4, 4)
    enc = encode_targets(targets, model.anchors, model.depth_anchor_m(), cfg)
    grads = []
    values = []
    for sparse in (False, True):
        model.zero_grad()
        out = model(x, pose_index=enc.pose_index() if sparse else None)
        terms = multi_hypothesis_loss(
            out,
            targets,
            model.anchors,
            model.depth_anchor_m(),
            cfg,
            sched,
            generator=torch.Generator().manual_seed(3),
            encoded=enc if sparse else None,
        )
        terms.total.backward()
        values.append(terms.total.detach())
        grads.append([p.grad.clone() for p in model.parameters()])
    assert enc.pos.sum() > 2
    torch.testing.assert_close(values[0], values[1])
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
