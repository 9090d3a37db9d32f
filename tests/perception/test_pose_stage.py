"""The crop pose stage: geometry (viewing ray, allocentric frame, crops), the network, the
estimator and checkpoint integration, its training (resume) and the collapse measures."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from toy import TOY_CLASSES, toy_config, toy_sample

from ambigrasp.perception.checkpoint import (
    export_with_pose_stage,
    load_estimator,
    save_estimator,
)
from ambigrasp.perception.collapse import collapse_stats, summarize_collapse
from ambigrasp.perception.data import write_shard
from ambigrasp.perception.inference import Estimator
from ambigrasp.perception.model import MultiHypothesisSSD
from ambigrasp.perception.pose_stage import (
    CropPoseNet,
    PoseStageConfig,
    allocentric_targets,
    crop_boxes,
    ray_quaternions,
    to_camera,
)
from ambigrasp.perception.rotations import axis_angle_to_quat, quat_to_matrix
from ambigrasp.perception.train_pose_stage import (
    PoseStageTrainConfig,
    object_sampling_probabilities,
    parse_class_weights,
    train_pose_stage,
)


def _K(f: float = 100.0, c: float = 64.0) -> torch.Tensor:
    return torch.tensor([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_ray_quaternion_turns_the_optical_axis_onto_the_ray() -> None:
    rng = np.random.default_rng(0)
    K = _K(110.0, 60.0)
    centers = torch.from_numpy(rng.uniform(-20, 140, size=(12, 2)))
    q = ray_quaternions(K, centers).numpy()
    for qi, c in zip(q, centers.numpy(), strict=True):
        ray = np.linalg.solve(K.numpy(), [c[0], c[1], 1.0])
        ray /= np.linalg.norm(ray)
        np.testing.assert_allclose(quat_to_matrix(qi) @ [0.0, 0.0, 1.0], ray, atol=1e-9)
        # The shortest such rotation: no turn about the optical axis.
        assert abs(qi[3]) < 1e-12
    centre = ray_quaternions(K, torch.tensor([[60.0, 60.0]], dtype=torch.float64))
    np.testing.assert_allclose(centre.numpy(), [[1.0, 0.0, 0.0, 0.0]], atol=1e-12)


def test_allocentric_round_trip_and_invariance() -> None:
    torch.manual_seed(0)
    K = _K()
    q = torch.nn.functional.normalize(torch.randn(8, 4, dtype=torch.float64), dim=-1)
    c = torch.rand(8, 2, dtype=torch.float64) * 128
    back = to_camera(K, c, allocentric_targets(K, c, q)[:, None])[:, 0]
    np.testing.assert_allclose(back.numpy(), q.numpy(), atol=1e-12)
    # An object turned with its viewing ray (the same look from the ray) keeps its
    # allocentric rotation: q_cam = q_ray q_allo for any ray.
    q_allo = q[:1].expand(8, 4)
    q_cam = to_camera(K, c, q_allo[:, None])[:, 0]
    np.testing.assert_allclose(allocentric_targets(K, c, q_cam).numpy(), q_allo.numpy(), atol=1e-12)


def test_crop_boxes_cuts_and_resamples_the_box() -> None:
    img = torch.full((1, 3, 64, 64), -1.0)
    img[0, :, 10:30, 20:30] = 1.0  # a 10 x 20 px bright box
    crops, side = crop_boxes(
        img, torch.tensor([0]), torch.tensor([[20.0, 10.0, 30.0, 30.0]]), 32, 1.0
    )
    assert crops.shape == (1, 3, 32, 32) and float(side[0]) == 20.0
    # Square crop of side 20 centred on the box: the middle half of the columns is bright.
    np.testing.assert_allclose(crops[0, 0, 1:-1, 9:23].numpy(), 1.0, atol=1e-5)
    np.testing.assert_allclose(crops[0, 0, :, :7].numpy(), -1.0, atol=1e-5)
    # Outside the image the crop is zero (padding), not a copy of the border.
    out, _ = crop_boxes(
        img, torch.tensor([0]), torch.tensor([[-40.0, -40.0, -20.0, -20.0]]), 16, 1.0
    )
    assert float(out.abs().max()) == 0.0
    empty, sides = crop_boxes(img, torch.zeros(0, dtype=torch.long), torch.zeros(0, 4), 16, 1.0)
    assert empty.shape == (0, 3, 16, 16) and sides.shape == (0,)


def test_config_validation_and_round_trip() -> None:
    cfg = PoseStageConfig(num_classes=3, num_hypotheses=5, crop_size=32)
    assert PoseStageConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match=r"crop_size=30.*multiple of 16"):
        PoseStageConfig(num_classes=1, crop_size=30)
    with pytest.raises(ValueError, match=r"num_hypotheses=0"):
        PoseStageConfig(num_classes=1, num_hypotheses=0)
    with pytest.raises(ValueError, match=r"unknown PoseStageConfig keys \['bogus'\]"):
        PoseStageConfig.from_dict({"num_classes": 1, "bogus": 2})
    with pytest.raises(ValueError, match=r"epsilon_start=0.7; allowed: \[0, 0.5\]"):
        PoseStageTrainConfig(epsilon_start=0.7)


def test_network_picks_the_class_slots() -> None:
    torch.manual_seed(0)
    net = CropPoseNet(PoseStageConfig(num_classes=3, num_hypotheses=4, crop_size=32)).eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        q0, d0 = net(x, torch.tensor([0, 0]))
        q2, _ = net(x, torch.tensor([2, 0]))
        full = net.predictor(net.mlp(net.features(x))).view(2, 3, 4, 5)
    assert q0.shape == (2, 4, 4) and d0.shape == (2, 4)
    np.testing.assert_allclose(q0.norm(dim=-1).numpy(), 1.0, atol=1e-6)
    np.testing.assert_allclose(
        q2[0].numpy(), torch.nn.functional.normalize(full[0, 2, :, :4], dim=-1).numpy(), atol=1e-6
    )
    np.testing.assert_allclose(q2[1].numpy(), q0[1].numpy(), atol=1e-6)
    assert not np.allclose(q2[0].numpy(), q0[0].numpy())


def _estimator_with_stage(m: int = 3) -> Estimator:
    torch.manual_seed(0)
    model = MultiHypothesisSSD(toy_config(2, score_threshold=0.0, max_detections=3))
    stage = CropPoseNet(
        PoseStageConfig(num_classes=len(TOY_CLASSES), num_hypotheses=m, crop_size=32)
    )
    return Estimator(model.eval(), pose_stage=stage.eval())


def test_estimator_uses_the_pose_stage_and_checkpoints_keep_it(tmp_path: Path) -> None:
    est = _estimator_with_stage(3)
    sample = toy_sample(np.random.default_rng(1))
    assert est.num_hypotheses == 3
    with pytest.raises(ValueError, match="needs K"):
        est.detect(sample["image"])
    dets = est.detect(sample["image"], sample["K"])[0]
    assert dets and all(d.quaternions.shape == (3, 4) and d.depths_m.shape == (3,) for d in dets)
    assert all(np.all(d.depths_m > 0) for d in dets)
    save_estimator(est, est.config, tmp_path / "a", command="test")
    back = load_estimator(tmp_path / "a")
    assert back.pose_stage is not None and back.num_hypotheses == 3
    again = back.detect(sample["image"], sample["K"])[0]
    # The stage is stored in float16: the same hypotheses to ~1e-4.
    for a, b in zip(dets, again, strict=True):
        np.testing.assert_allclose(a.quaternions, b.quaternions, atol=2e-3)
        np.testing.assert_allclose(a.depths_m, b.depths_m, rtol=2e-3)
    # ... and exactly the same after a second round trip; the SSD's unused pose branch is not
    # stored, and its dense outputs are zeros, never a plausible pose.
    save_estimator(back, back.config, tmp_path / "a2", command="test")
    again2 = load_estimator(tmp_path / "a2").detect(sample["image"], sample["K"])[0]
    for a, b in zip(again, again2, strict=True):
        np.testing.assert_array_equal(a.quaternions, b.quaternions)
    from ambigrasp.perception.checkpoint import read_safetensors

    names = read_safetensors(tmp_path / "a.safetensors")
    assert not any(k.startswith(("pose_hidden.", "pose_predictors.")) for k in names)
    assert names["pose_stage.predictor.weight"].dtype == torch.float16
    dense = back.forward(sample["image"])
    assert float(dense.quaternions.abs().max()) == 0.0
    # Export onto another detector file: the detector's command is kept, the stage replaced.
    other = _estimator_with_stage(5).pose_stage
    assert other is not None
    export_with_pose_stage(tmp_path / "a", other, tmp_path / "b", {"x": 1}, "ambigrasp train")
    doc = json.loads((tmp_path / "b.json").read_text())
    assert doc["detector_command"] == "test" and doc["command"] == "ambigrasp train"
    assert doc["pose_stage"]["num_hypotheses"] == 5
    assert load_estimator(tmp_path / "b").num_hypotheses == 5
    # Thresholds can still be replaced without losing the stage.
    assert est.replace(score_threshold=0.3).pose_stage is est.pose_stage


def test_collapse_stats_known_sets() -> None:
    gt = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 0.3)
    flipped = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 0.3 + math.pi)
    collapsed = np.tile(gt, (10, 1))
    s = collapse_stats(collapsed, gt[None])
    assert s.valid_fraction == 1.0 and s.covered_fraction == 1.0
    assert s.spread_deg < 1e-3 and s.sigma2 < 1e-6
    # Split over a 2-fold symmetry: all valid, both poses covered, a large sigma_2.
    split = np.concatenate([np.tile(gt, (5, 1)), np.tile(-flipped, (5, 1))])
    s2 = collapse_stats(split, np.stack([gt, flipped]))
    assert s2.valid_fraction == 1.0 and s2.covered_fraction == 1.0 and s2.sigma2 > 0.4
    # ... but against the unambiguous label only half are valid and half the set is covered.
    s3 = collapse_stats(split, gt[None])
    assert s3.valid_fraction == 0.5
    summary = summarize_collapse([s, s2, s3], [False, True, False])
    assert summary["unambiguous"]["views"] == 2 and summary["ambiguous"]["valid_fraction"] == 1.0
    with pytest.raises(ValueError, match="one label per view"):
        summarize_collapse([s], [True, False])


def _toy_shards(directory: Path, n: int, seed: int) -> None:
    directory.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    samples = [toy_sample(rng, num_objects=2) for _ in range(n)]
    write_shard(directory / "s_0000.npz", samples, {"class_names": list(TOY_CLASSES), "seed": seed})


def test_training_resumes_where_it_stopped(tmp_path: Path) -> None:
    _toy_shards(tmp_path / "train", 24, 0)
    _toy_shards(tmp_path / "val", 8, 1)
    arch = PoseStageConfig(
        num_classes=2, num_hypotheses=4, crop_size=32, widths=(8, 8, 16, 16), hidden=32
    )
    kw = dict(num_hypotheses=4, batch_size=8, log_interval=5, eval_interval=100, val_objects=8)
    full, last = train_pose_stage(
        tmp_path / "train",
        tmp_path / "val",
        tmp_path / "full",
        PoseStageTrainConfig(steps=12, checkpoint_interval=100, **kw),
        arch,
        log=lambda _m: None,
    )
    train_pose_stage(
        tmp_path / "train",
        tmp_path / "val",
        tmp_path / "part",
        PoseStageTrainConfig(steps=12, checkpoint_interval=100, **kw),
        arch,
        log=lambda _m: None,
        stop_after=6,
    )
    resumed, _ = train_pose_stage(
        tmp_path / "train",
        tmp_path / "val",
        tmp_path / "part",
        PoseStageTrainConfig(steps=12, checkpoint_interval=100, **kw),
        arch,
        log=lambda _m: None,
    )
    for (name, a), b in zip(full.state_dict().items(), resumed.state_dict().values(), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-4, atol=1e-5, err_msg=name)
    overall = last["val"]["overall"]
    assert set(overall) == {"all", "ambiguous", "unambiguous"}
    assert 0.0 <= overall["all"]["valid_fraction"] <= 1.0
    steps = [
        json.loads(x)["step"]
        for x in (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()
    ]
    assert steps == sorted(steps) and steps.count(10) == 1 and steps[-1] == 12


def test_calibration_keeps_the_pose_stage(tmp_path: Path) -> None:
    from ambigrasp.envs.estimator_training import calibrate_checkpoint
    from ambigrasp.perception.data import ShardDataset

    est = _estimator_with_stage(4)
    save_estimator(est, est.config, tmp_path / "a", command="detector cmd")
    stage = est.pose_stage
    assert stage is not None
    export_with_pose_stage(tmp_path / "a", stage, tmp_path / "b", {"m": 1}, "stage cmd")
    _toy_shards(tmp_path / "val", 6, 3)
    calibrate_checkpoint(tmp_path / "b", ShardDataset(tmp_path / "val"), 6, command="calib")
    doc = json.loads((tmp_path / "b.json").read_text())
    assert doc["pose_stage"]["num_hypotheses"] == 4
    assert doc["detector_command"] == "detector cmd" and doc["command"] == "stage cmd"
    assert doc["metrics"]["calibration_command"] == "calib"
    back = load_estimator(tmp_path / "b")
    assert back.pose_stage is not None and back.config.ambiguity_test == "pca"
    for a, b in zip(
        stage.state_dict().values(), back.pose_stage.state_dict().values(), strict=True
    ):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-3, atol=1e-4)  # float16


def test_annealed_winners_schedule_and_widening_from_one_hypothesis(tmp_path: Path) -> None:
    from ambigrasp.perception.train_pose_stage import _top_k

    cfg = PoseStageTrainConfig(steps=100, wta="annealed", all_win_until=0.2, single_win_from=0.6)
    ks = [_top_k(cfg, step, 16) for step in range(100)]
    assert ks[0] == ks[20] == 16 and ks[60] == ks[99] == 1
    assert all(a >= b for a, b in itertools.pairwise(ks)) and 4 in ks
    assert _top_k(PoseStageTrainConfig(), 0, 30) == 1  # relaxed WTA: one winner
    with pytest.raises(ValueError, match="single_win_from"):
        PoseStageTrainConfig(all_win_until=0.7, single_win_from=0.5)
    # An M = 1 stage starts every one of M slots: the same hypothesis, jittered by the noise.
    one = _estimator_with_stage(1)
    save_estimator(one, one.config, tmp_path / "m1", command="m1")
    _toy_shards(tmp_path / "train", 8, 0)
    _toy_shards(tmp_path / "val", 4, 1)
    arch = PoseStageConfig(num_classes=2, num_hypotheses=5, crop_size=32)
    cfg5 = PoseStageTrainConfig(
        num_hypotheses=5,
        steps=1,
        lr=1e-9,
        init_from=str(tmp_path / "m1"),
        init_noise=0.0,
        val_objects=4,
        eval_interval=1,
    )
    net, _ = train_pose_stage(
        tmp_path / "train", tmp_path / "val", tmp_path / "run", cfg5, arch, log=lambda _m: None
    )
    x = torch.randn(3, 3, 32, 32)
    assert one.pose_stage is not None
    with torch.no_grad():
        q1, _ = one.pose_stage(x, torch.tensor([0, 1, 1]))
        q5, _ = net.eval()(x, torch.tensor([0, 1, 1]))
    np.testing.assert_allclose(q5.numpy(), q1.expand(-1, 5, -1).numpy(), atol=1e-3)
    with pytest.raises(ValueError, match="or the same with M = 1"):
        bad = dataclasses.replace(arch, hidden=64)
        train_pose_stage(
            tmp_path / "train", tmp_path / "val", tmp_path / "bad", cfg5, bad, log=lambda _m: None
        )


@pytest.mark.slow
def test_hypotheses_collapse_on_unambiguous_toys_and_spread_on_symmetric_ones(
    tmp_path: Path,
) -> None:
    """The paper's central claim on the toy squares, with the shipped protocol (an M = 1
    stage, then M hypotheses started from it with annealed winners): the marked square
    (unambiguous; its mark is a small cue on a 4-fold shape) gets its hypotheses on the one
    valid pose; the plain square (4-fold) spreads them over its equivalent poses."""
    from ambigrasp.perception.model import MultiHypothesisSSD
    from ambigrasp.perception.train_pose_stage import CropSet, evaluate_pose_stage

    _toy_shards(tmp_path / "train", 600, 0)
    _toy_shards(tmp_path / "val", 60, 1)
    # The toys are drawn without perspective: their look fixes the camera-frame rotation.
    base = dict(num_classes=2, crop_size=32, widths=(16, 24, 32, 48), hidden=128, allocentric=False)
    common = dict(batch_size=32, eval_interval=10**6, val_objects=120)
    one, _ = train_pose_stage(
        tmp_path / "train",
        tmp_path / "val",
        tmp_path / "m1",
        PoseStageTrainConfig(num_hypotheses=1, steps=1500, **common),
        PoseStageConfig(num_hypotheses=1, **base),
        log=lambda _m: None,
    )
    det = MultiHypothesisSSD(toy_config(2))
    save_estimator(Estimator(det.eval(), pose_stage=one), det.config, tmp_path / "m1x")
    cfg = PoseStageTrainConfig(
        num_hypotheses=8,
        steps=1000,
        lr=5e-4,
        wta="annealed",
        single_win_from=0.6,
        init_from=str(tmp_path / "m1x"),
        **common,
    )
    net, _ = train_pose_stage(
        tmp_path / "train",
        tmp_path / "val",
        tmp_path / "m8",
        cfg,
        PoseStageConfig(num_hypotheses=8, **base),
        log=lambda _m: None,
    )
    res = evaluate_pose_stage(net, CropSet(tmp_path / "val", max_objects=120))
    marked, square = res["objects"]["marked"], res["objects"]["square"]
    assert marked["unambiguous"]["valid_fraction"] >= 0.9
    assert marked["unambiguous"]["sigma2_median"] <= 0.15
    assert square["ambiguous"]["valid_fraction"] >= 0.5
    assert square["ambiguous"]["sigma2_median"] >= 0.5  # spread over the equivalent poses


def test_detect_per_image_keeps_the_most_confident() -> None:
    est = _estimator_with_stage(3)
    rng = np.random.default_rng(4)
    images = np.stack([toy_sample(rng, num_objects=2)["image"] for _ in range(3)])
    K = toy_sample(np.random.default_rng(0))["K"]
    full = est.detect(images, K)
    top = est.detect(images, K, per_image=1)
    for f, t in zip(full, top, strict=True):
        assert len(t) == min(1, len(f))
        if f:
            np.testing.assert_allclose(t[0].quaternions, f[0].quaternions, atol=1e-6)
            assert t[0].score == f[0].score
    with pytest.raises(ValueError, match="per_image=0"):
        est.detect(images, K, per_image=0)


def test_resample_slots_draws_hypotheses_by_their_weights() -> None:
    """Systematic resampling: a slot of weight w appears about w M times, slots below
    1 / (2M) vanish, uniform weights keep every slot once, and the draw is deterministic."""
    from ambigrasp.perception.pose_stage import resample_slots, slot_weights

    m = 10
    q = F.normalize(torch.randn(3, m, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    d = torch.arange(3 * m, dtype=torch.float32).view(3, m)
    logits = torch.zeros(3, m)
    logits[1, 2] = 50.0  # all the weight on slot 2
    w = torch.full((m,), 1e-6)
    w[[0, 7]] = 0.5  # half on slot 0, half on slot 7
    logits[2] = torch.log(w)
    np.testing.assert_allclose(slot_weights(logits).sum(-1).numpy(), 1.0, atol=1e-12)
    qr, dr = resample_slots(q, d, logits)
    assert qr.shape == q.shape and dr.shape == d.shape
    torch.testing.assert_close(qr[0], q[0])  # uniform: every slot once, in order
    torch.testing.assert_close(dr[0], d[0])
    assert dr[1].tolist() == [d[1, 2].item()] * m
    assert dr[2].tolist() == [d[2, 0].item()] * 5 + [d[2, 7].item()] * 5
    torch.testing.assert_close(qr[2, 5:], q[2, 7].expand(5, 4))
    q2, d2 = resample_slots(q, d, logits)
    assert torch.equal(q2, qr) and torch.equal(d2, dr)
    e_q, e_d = resample_slots(q[:0], d[:0], logits[:0])
    assert e_q.shape == (0, m, 4) and e_d.shape == (0, m)


def test_slot_scores_start_uniform_and_the_score_learns_the_winner(tmp_path: Path) -> None:
    """An M = 1 stage widened to scored slots starts with uniform weights (the resampled set
    is the raw one) and logs the score's cross-entropy; trained on which slot wins, the
    weights become view-dependent: each view's winner gets its weight."""
    from ambigrasp.perception.loss import winner_score_loss

    _toy_shards(tmp_path / "train", 8, 0)
    _toy_shards(tmp_path / "val", 4, 1)
    one = _estimator_with_stage(1)
    save_estimator(one, one.config, tmp_path / "m1", command="m1")
    arch = PoseStageConfig(num_classes=2, num_hypotheses=4, crop_size=32, slot_scores=True)
    assert arch.outputs_per_slot == 6
    start = PoseStageTrainConfig(
        num_hypotheses=4,
        steps=2,
        lr=1e-9,
        init_from=str(tmp_path / "m1"),
        val_objects=4,
        log_interval=1,
    )
    net, _ = train_pose_stage(
        tmp_path / "train", tmp_path / "val", tmp_path / "s0", start, arch, log=lambda _m: None
    )
    x = torch.randn(5, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        _, _, logits = net.eval()(x, torch.tensor([0, 1, 1, 0, 1]), with_scores=True)
    np.testing.assert_allclose(logits.numpy(), 0.0, atol=1e-4)
    lines = [json.loads(ln) for ln in (tmp_path / "s0" / "metrics.jsonl").read_text().splitlines()]
    ce = [r["score_ce"] for r in lines if "score_ce" in r]
    assert ce and abs(ce[0] - math.log(4)) < 1e-3  # uniform weights over 4 slots
    # The loss is the cross-entropy on the least-loss slot ...
    losses = torch.tensor([[0.3, 0.1, 0.5], [0.2, 0.9, 0.05]])
    lg = torch.tensor([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])
    expected = -(torch.log_softmax(lg, 1)[0, 1] + torch.log_softmax(lg, 1)[1, 2]) / 2
    torch.testing.assert_close(winner_score_loss(losses, lg), expected)
    with pytest.raises(ValueError, match="allowed: equal"):
        winner_score_loss(losses, lg[:, :2])
    # ... and trains view-dependent weights: two views, each won by its own slot.
    views = x[:2]
    per_hyp = torch.tensor([[0.1, 1.0, 1.0, 1.0], [1.0, 1.0, 0.1, 1.0]])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net.train()
    for _ in range(150):
        _, _, lg = net(views, torch.tensor([0, 0]), with_scores=True)
        loss = winner_score_loss(per_hyp, lg)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        _, _, lg = net.eval()(views, torch.tensor([0, 0]), with_scores=True)
    w = torch.softmax(lg, 1)
    assert w[0, 0] > 0.8 and w[1, 2] > 0.8, w


def test_detect_draws_the_hypotheses_of_a_scored_stage_by_its_scores(tmp_path: Path) -> None:
    """The pipeline's pose set is the slots drawn by their scores: a stage whose scores put
    all the weight on one slot gives M copies of that slot's hypothesis, the same stage
    without scores its M distinct slots; the scored stage survives a checkpoint round trip."""
    torch.manual_seed(0)
    model = MultiHypothesisSSD(toy_config(2, score_threshold=0.0, max_detections=3)).eval()
    cfg = PoseStageConfig(num_classes=len(TOY_CLASSES), num_hypotheses=4, crop_size=32)
    plain = CropPoseNet(cfg).eval()
    scored = CropPoseNet(dataclasses.replace(cfg, slot_scores=True)).eval()
    with torch.no_grad():
        w, b = (
            scored.predictor.weight.view(-1, 4, 6, cfg.hidden),
            scored.predictor.bias.view(-1, 4, 6),
        )
        w[..., :5, :] = plain.predictor.weight.view(-1, 4, 5, cfg.hidden)
        b[..., :5] = plain.predictor.bias.view(-1, 4, 5)
        w[..., 5, :] = 0.0
        b[..., 5] = torch.tensor([0.0, 0.0, 40.0, 0.0])  # slot 2 takes all the weight
    scored.load_state_dict(
        {
            **plain.state_dict(),
            **{k: v for k, v in scored.state_dict().items() if k.startswith("predictor.")},
        }
    )
    sample = toy_sample(np.random.default_rng(1))
    raw = Estimator(model, pose_stage=plain).detect(sample["image"], sample["K"])[0]
    est = Estimator(model, pose_stage=scored)
    drawn = est.detect(sample["image"], sample["K"])[0]
    assert raw and len(drawn) == len(raw)
    for r, d in zip(raw, drawn, strict=True):
        assert np.abs(r.quaternions @ r.quaternions.T).min() < 0.999  # distinct slots
        for k in range(4):
            np.testing.assert_allclose(np.abs(d.quaternions[k] @ r.quaternions[2]), 1.0, atol=1e-5)
        np.testing.assert_allclose(d.depths_m, r.depths_m[2], rtol=1e-5)
    save_estimator(est, est.config, tmp_path / "s", command="test")
    back = load_estimator(tmp_path / "s")
    assert back.pose_stage is not None and back.pose_stage.config.slot_scores
    again = back.detect(sample["image"], sample["K"])[0]
    np.testing.assert_allclose(again[0].depths_m, drawn[0].depths_m, rtol=1e-2)  # float16


def test_class_weights_draw_a_class_more_often(tmp_path: Path) -> None:
    """``class_weights`` scales each object's draw probability by its class's weight; no
    weights keep the uniform draw; bad items and unknown classes are named."""
    assert parse_class_weights("") == {}
    assert parse_class_weights(" marked_cylinder=3, cup=0.5 ") == {
        "marked_cylinder": 3.0,
        "cup": 0.5,
    }
    for bad in ("cup", "cup=0", "cup=-1", "cup=x", "=2", "cup=1,cup=2", "cup=inf"):
        with pytest.raises(ValueError, match="allowed: NAME=W with W > 0"):
            parse_class_weights(bad)
    with pytest.raises(ValueError, match="class_weights item 'cup'"):
        PoseStageTrainConfig(class_weights="cup")
    classes = np.array([0, 0, 0, 1])
    assert object_sampling_probabilities(classes, ("a", "b"), "") is None
    p = object_sampling_probabilities(classes, ("a", "b"), "b=3")
    assert p is not None
    np.testing.assert_allclose(p, [1 / 6, 1 / 6, 1 / 6, 3 / 6])
    with pytest.raises(ValueError, match=r"names \['c'\], not classes of the training data"):
        object_sampling_probabilities(classes, ("a", "b"), "c=2")
    # The feature weight multiplies the class weight on the views whose feature is seen
    # (>= 3 pixels, the ground truth's threshold); objects without features (-1) are not.
    fp = np.array([-1, 2, 3, 40])
    p = object_sampling_probabilities(classes, ("a", "b"), "b=3", fp, 4.0)
    assert p is not None
    np.testing.assert_allclose(p, np.array([1, 1, 4, 12]) / 18)
    p = object_sampling_probabilities(classes, ("a", "b"), "", fp, 2.0)
    assert p is not None
    np.testing.assert_allclose(p, np.array([1, 1, 2, 2]) / 6)
    assert object_sampling_probabilities(classes, ("a", "b"), "", None, 1.0) is None
    with pytest.raises(ValueError, match=r"feature_weight=2\.0 needs training shards with"):
        object_sampling_probabilities(classes, ("a", "b"), "", None, 2.0)
    with pytest.raises(ValueError, match=r"feature_weight=0\.0; allowed: \(0, 100\]"):
        PoseStageTrainConfig(feature_weight=0.0)
    # A training run refuses a class its data lacks before it starts.
    _toy_shards(tmp_path / "train", 4, 0)
    _toy_shards(tmp_path / "val", 4, 1)
    with pytest.raises(ValueError, match="not classes of the training data"):
        train_pose_stage(
            tmp_path / "train",
            tmp_path / "val",
            tmp_path / "run",
            PoseStageTrainConfig(num_hypotheses=1, steps=1, class_weights="teapot=2"),
            log=lambda _m: None,
        )
    assert not (tmp_path / "run" / "metrics.jsonl").exists()
    # ... and a feature weight on shards rendered without feature_pixels (the toy shards).
    with pytest.raises(ValueError, match="needs training shards with 'feature_pixels'"):
        train_pose_stage(
            tmp_path / "train",
            tmp_path / "val",
            tmp_path / "run",
            PoseStageTrainConfig(num_hypotheses=1, steps=1, feature_weight=3.0),
            log=lambda _m: None,
        )
    assert not (tmp_path / "run" / "metrics.jsonl").exists()


def _roi_estimator() -> Estimator:
    torch.manual_seed(0)
    model = MultiHypothesisSSD(toy_config(2, score_threshold=0.0, max_detections=3))
    stage = CropPoseNet(
        PoseStageConfig(num_classes=len(TOY_CLASSES), num_hypotheses=3, crop_size=32, roi_size=64)
    )
    return Estimator(model.eval(), pose_stage=stage.eval())


def test_roi_windows_and_boxes_geometry() -> None:
    from ambigrasp.perception.pose_stage import roi_boxes, roi_windows

    boxes = torch.tensor([[10.0, 20.0, 30.0, 30.0], [0.0, 0.0, 4.0, 8.0]], dtype=torch.float64)
    win = roi_windows(boxes, context=1.25, margin=0.1)
    # Centred, side 1.25 * 1.2 * the larger side.
    np.testing.assert_allclose(win[0].numpy(), [5.0, 10.0, 35.0, 40.0])
    np.testing.assert_allclose(win[1].numpy(), [-4.0, -2.0, 8.0, 10.0])
    inner = roi_boxes(boxes, win, 60)
    np.testing.assert_allclose(inner[0].numpy(), [10.0, 20.0, 50.0, 40.0])
    # The box's crop (context 1.25) is the window's central 1 / 1.2.
    side = inner[0, 2] - inner[0, 0]
    assert float(1.25 * side) == pytest.approx(60 / 1.2)
    with pytest.raises(ValueError, match="roi_size=8"):
        PoseStageConfig(num_classes=2, roi_size=8)
    with pytest.raises(ValueError, match=r"roi_margin=0\.7"):
        PoseStageConfig(num_classes=2, roi_size=64, roi_margin=0.7)
    from ambigrasp.envs.dataset import DatasetConfig

    with pytest.raises(ValueError, match="roi_size=8"):
        DatasetConfig(roi_size=8)
    assert DatasetConfig().roi_margin == PoseStageConfig(num_classes=2).roi_margin == 0.15
    cfg = PoseStageConfig(num_classes=2, roi_size=64)
    assert PoseStageConfig.from_dict(cfg.to_dict()) == cfg
    old = cfg.to_dict()
    del old["roi_size"], old["roi_margin"]  # a checkpoint written before the fields
    assert PoseStageConfig.from_dict(old).roi_size == 0


def test_the_pose_stage_crops_roi_renders_when_it_asks_for_them() -> None:
    est = _roi_estimator()
    assert est.roi_size == 64
    sample = toy_sample(np.random.default_rng(1))
    image, K = sample["image"], sample["K"]
    with pytest.raises(ValueError, match="needs roi_renderer"):
        est.detect(image, K)
    calls = []

    def from_image(index: np.ndarray, windows: np.ndarray, size: int) -> np.ndarray:
        """A 'finer sensor' that is the image resampled (what the renders replace)."""
        calls.append((index.copy(), windows.copy(), size))
        x = torch.from_numpy(image).permute(2, 0, 1)[None].float()
        w = torch.from_numpy(windows)
        boxes = torch.stack(
            [w[:, 0], w[:, 1], w[:, 2], w[:, 3]], dim=1
        ).float()  # the window itself: crop_boxes with context 1
        crops, _ = crop_boxes(x, torch.zeros(len(w), dtype=torch.long), boxes, size, 1.0)
        return crops.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()

    dets = est.detect(image, K, roi_renderer=from_image)[0]
    assert dets and len(calls) == 1
    index, windows, size = calls[0]
    assert size == 64 and np.all(index == 0) and windows.shape == (len(dets), 4)
    from ambigrasp.perception.pose_stage import roi_windows

    expected = roi_windows(torch.tensor(np.stack([d.box_xyxy for d in dets])), 1.25, 0.15)
    np.testing.assert_allclose(windows, expected.numpy(), atol=1e-4)
    # The same network on crops of the image itself: close (only the resampling differs).
    plain = Estimator(
        est.model,
        pose_stage=CropPoseNet(dataclasses.replace(est.pose_stage.config, roi_size=0)),
    )
    plain.pose_stage.load_state_dict(est.pose_stage.state_dict())
    plain.pose_stage.eval()
    ref = plain.detect(image, K)[0]
    for a, b in zip(dets, ref, strict=True):
        np.testing.assert_allclose(np.abs(a.quaternions @ b.quaternions.T).diagonal(), 1, atol=0.02)
    # A renderer that draws something else changes the hypotheses: the renders are used.
    black = est.detect(
        image, K, roi_renderer=lambda i, w, s: np.zeros((len(w), s, s, 3), np.uint8)
    )[0]
    # (the untrained network is nearly blind to its input: the change is small but real).
    assert np.abs(black[0].quaternions - dets[0].quaternions).max() > 1e-5
    with pytest.raises(ValueError, match=r"roi_renderer returned .*allowed: uint8"):
        est.detect(image, K, roi_renderer=lambda i, w, s: np.zeros((len(w), s, s, 3)))
