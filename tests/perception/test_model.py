"""Estimator config, architecture shapes, anchors, box coding, matching and NMS."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import torch
from toy import toy_config

from ambigrasp.perception.anchors import (
    batched_nms,
    box_iou,
    cxcywh_to_xyxy,
    decode_boxes,
    decode_centers,
    encode_boxes,
    encode_centers,
    generate_anchors,
    match_anchors,
    nms,
)
from ambigrasp.perception.model import EstimatorConfig, MultiHypothesisSSD, preprocess


def test_config_validation_names_value_and_range() -> None:
    with pytest.raises(ValueError, match=r"num_hypotheses=0.*\[1, 256\]"):
        toy_config(0)
    with pytest.raises(ValueError, match=r"class_names has 1 entries"):
        EstimatorConfig(num_classes=2, class_names=("a",))
    with pytest.raises(ValueError, match=r"image_size=100.*multiple of 32"):
        EstimatorConfig(num_classes=1, class_names=("a",), image_size=100)
    with pytest.raises(ValueError, match=r"score_threshold=1.5"):
        EstimatorConfig(num_classes=1, class_names=("a",), score_threshold=1.5)
    with pytest.raises(ValueError, match=r"pose_hidden=\(64, 2\).*\[4, 4096\]"):
        EstimatorConfig(num_classes=1, class_names=("a",), pose_hidden=(64, 2))
    with pytest.raises(ValueError, match=r"anchor_sizes has 6 levels"):
        EstimatorConfig(num_classes=1, class_names=("a",), anchor_sizes=((8.0,),) * 6)


def test_config_json_round_trip() -> None:
    cfg = toy_config(7, score_threshold=0.3, extra={"note": "x"}, pose_hidden=(32, 16))
    again = EstimatorConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.pose_hidden == (32, 16)
    # Checkpoints written before the field existed load as the linear predictor.
    old = {k: v for k, v in cfg.to_dict().items() if k != "pose_hidden"}
    assert EstimatorConfig.from_dict(old).pose_hidden == ()
    with pytest.raises(ValueError, match=r"unknown EstimatorConfig keys"):
        EstimatorConfig.from_dict({**cfg.to_dict(), "bogus": 1})


@pytest.mark.parametrize("m", [1, 3])
def test_output_shapes_and_unit_quaternions(m: int) -> None:
    cfg = toy_config(m)
    torch.manual_seed(0)
    model = MultiHypothesisSSD(cfg)
    x = preprocess(torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8))
    out = model(x)
    a = model.anchors.shape[0]
    # strides 8 and 16 on 64 px: 8x8 and 4x4 cells, 2 squares + 2 ratios per cell.
    assert a == (64 + 16) * 4
    assert out.logits.shape == (2, a, 3)
    assert out.box_offsets.shape == (2, a, 4)
    assert out.center_offsets.shape == (2, a, 2)
    assert out.quaternions.shape == (2, a, m, 4)
    assert out.depth_offsets.shape == (2, a, m)
    norms = out.quaternions.norm(dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms))


def test_default_config_is_small() -> None:
    cfg = EstimatorConfig(num_classes=6, class_names=tuple("abcdef"), num_hypotheses=30)
    n = sum(p.numel() for p in MultiHypothesisSSD(cfg).parameters())
    assert 200_000 < n < 1_500_000  # a few MB of float32


@pytest.mark.parametrize("hidden", [(), (16,), (24, 8)])
def test_pose_at_matches_dense_output(hidden: tuple[int, ...]) -> None:
    cfg = toy_config(5, pose_hidden=hidden)
    torch.manual_seed(1)
    model = MultiHypothesisSSD(cfg).eval()
    x = preprocess(torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8))
    with torch.no_grad():
        out = model(x)
        feats = model.head_features(x)
        img = torch.tensor([0, 2, 1, 0, 2])
        anc = torch.tensor([0, 5, 255, 256, model.anchors.shape[0] - 1])
        q, d = model.pose_at(feats, img, anc)
    torch.testing.assert_close(q, out.quaternions[img, anc])
    torch.testing.assert_close(d, out.depth_offsets[img, anc])


def test_pose_hidden_layers_change_the_pose_branch_only() -> None:
    torch.manual_seed(0)
    linear = MultiHypothesisSSD(toy_config(4))
    torch.manual_seed(0)
    deep = MultiHypothesisSSD(toy_config(4, pose_hidden=(16,)))
    extra = set(deep.state_dict()) - set(linear.state_dict())
    assert extra and all(k.startswith("pose_hidden.") for k in extra)
    h = toy_config(4).head_width
    assert deep.pose_hidden[0][0].weight.shape == (16, h, 1, 1)
    assert deep.pose_predictors[0].weight.shape[1] == 16
    assert linear.pose_predictors[0].weight.shape[1] == h


def test_anchor_layout() -> None:
    anchors = generate_anchors(32, [16], [[8.0, 32.0]], [4.0])
    # 2x2 cells, 3 shapes per cell, row-major: first cell centre (8, 8).
    assert anchors.shape == (12, 4)
    torch.testing.assert_close(anchors[0], torch.tensor([8.0, 8.0, 8.0, 8.0]))
    torch.testing.assert_close(anchors[1], torch.tensor([8.0, 8.0, 32.0, 32.0]))
    torch.testing.assert_close(anchors[2], torch.tensor([8.0, 8.0, 32.0, 8.0]))  # g=16, r=4
    torch.testing.assert_close(anchors[3, :2], torch.tensor([24.0, 8.0]))
    torch.testing.assert_close(anchors[6, :2], torch.tensor([8.0, 24.0]))


def test_encode_decode_round_trip() -> None:
    g = torch.Generator().manual_seed(0)
    anchors = torch.cat(
        [torch.rand(50, 2, generator=g) * 64, 4 + torch.rand(50, 2, generator=g) * 40], 1
    )
    xy = torch.rand(50, 2, generator=g) * 60
    boxes = torch.cat([xy, xy + 1 + torch.rand(50, 2, generator=g) * 30], 1)
    var = (0.1, 0.2)
    torch.testing.assert_close(decode_boxes(encode_boxes(boxes, anchors, var), anchors, var), boxes)
    pts = torch.rand(50, 2, generator=g) * 64
    torch.testing.assert_close(decode_centers(encode_centers(pts, anchors, 0.1), anchors, 0.1), pts)
    # The encoding of an anchor's own box is zero.
    torch.testing.assert_close(
        encode_boxes(cxcywh_to_xyxy(anchors), anchors, var), torch.zeros(50, 4), atol=1e-5, rtol=0
    )


def test_box_iou_known_values() -> None:
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    b = torch.tensor([[5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0], [0.0, 0.0, 10.0, 10.0]])
    torch.testing.assert_close(box_iou(a, b), torch.tensor([[50 / 150, 0.0, 1.0]]))


def test_match_every_object_gets_an_anchor() -> None:
    anchors = cxcywh_to_xyxy(generate_anchors(64, [8, 16], [[12.0], [24.0]], [2.0]))
    # A tiny box overlaps no anchor at IoU 0.5 but must still claim its best anchor.
    gt = torch.tensor([[10.0, 10.0, 13.0, 13.0], [20.0, 20.0, 44.0, 44.0]])
    matched = match_anchors(gt, anchors, 0.5)
    assert set(matched[matched >= 0].tolist()) == {0, 1}
    best = box_iou(gt, anchors).argmax(dim=1)
    assert matched[best].tolist() == [0, 1]
    iou = box_iou(gt, anchors)
    strong = iou.max(dim=0).values >= 0.5
    assert (matched[strong] >= 0).all()
    assert (match_anchors(torch.zeros(0, 4), anchors, 0.5) == -1).all()


def _brute_nms(boxes: np.ndarray, scores: np.ndarray, thr: float) -> list[int]:
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    keep: list[int] = []
    for i in order:
        ok = True
        for j in keep:
            iou = box_iou(torch.tensor(boxes[[i]]), torch.tensor(boxes[[j]]))[0, 0].item()
            if iou > thr:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep


@pytest.mark.parametrize("seed", range(5))
def test_nms_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 50, size=(40, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(5, 25, size=(40, 2))], 1).astype(np.float32)
    scores = rng.uniform(size=40).astype(np.float32)
    kept = nms(torch.tensor(boxes), torch.tensor(scores), 0.4).tolist()
    assert kept == _brute_nms(boxes, scores, 0.4)
    assert 1 < len(kept) < 40


def test_batched_nms_keeps_classes_apart() -> None:
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 11.0, 10.0]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    classes = torch.tensor([0, 1, 0])
    assert batched_nms(boxes, scores, classes, 0.5).tolist() == [0, 1]
    assert nms(boxes, scores, 0.5).tolist() == [0]
    for perm in itertools.permutations(range(3)):
        p = torch.tensor(perm)
        kept = batched_nms(boxes[p], scores[p], classes[p], 0.5)
        assert sorted(p[kept].tolist()) == [0, 1]


@pytest.mark.parametrize("hidden", [(), (16, 16)])
def test_every_parameter_gets_a_gradient_without_positives(hidden: tuple[int, ...]) -> None:
    # DDP (gloo) needs a gradient for every parameter on every rank, every step.
    model = MultiHypothesisSSD(toy_config(3, pose_hidden=hidden))
    x = preprocess(torch.zeros(1, 64, 64, 3, dtype=torch.uint8))
    empty = torch.zeros(0, dtype=torch.int64)
    out = model(x, pose_index=(empty, empty))
    assert out.quaternions.shape == (0, 3, 4) and out.depth_offsets.shape == (0, 3)
    (out.logits.sum() + out.quaternions.sum() + out.depth_offsets.sum()).backward()
    assert all(p.grad is not None for p in model.parameters())
