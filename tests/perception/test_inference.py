"""Raw detection: shapes, decoding, thresholds, input validation, the hand-off to poseset."""

from __future__ import annotations

import sys
import types
from typing import Any

import numpy as np
import pytest
import torch
from toy import toy_config, toy_sample

from ambigrasp.perception.anchors import decode_boxes
from ambigrasp.perception.inference import Estimator, RawDetection
from ambigrasp.perception.model import MultiHypothesisSSD


def _estimator(m: int = 4, **cfg: Any) -> Estimator:
    torch.manual_seed(0)
    model = MultiHypothesisSSD(toy_config(m, **cfg))
    return Estimator(model)


def _force_class(est: Estimator, cls: int, logit: float = 20.0) -> None:
    """Make every anchor predict class ``cls`` (confidence ~1 at the default ``logit``)."""
    with torch.no_grad():
        for pred, a in zip(est.model.det_predictors, est.config.anchors_per_cell, strict=True):
            bias = pred.bias.view(a, -1)
            bias[:, : est.config.num_classes + 1] = 0.0
            bias[:, cls + 1] = logit


def _images(n: int) -> np.ndarray:
    return np.stack([toy_sample(np.random.default_rng(i))["image"] for i in range(n)])


def test_untrained_model_detects_nothing() -> None:
    # The background prior of the initial detection bias.
    dets = _estimator().detect(_images(2))
    assert dets == [[], []]


def test_detection_fields_and_limits() -> None:
    est = _estimator(m=4, max_detections=5, nms_iou=0.3)
    _force_class(est, 1)
    images = _images(3)
    dets = est.detect(images)
    assert len(dets) == 3 and all(len(d) == 5 for d in dets)
    d0 = dets[0][0]
    assert isinstance(d0, RawDetection) and d0.class_id == 1 and d0.score > 0.99
    assert d0.box_xyxy.shape == (4,) and d0.center_px.shape == (2,)
    assert d0.quaternions.shape == (4, 4) and d0.depths_m.shape == (4,)
    np.testing.assert_allclose(np.linalg.norm(d0.quaternions, axis=1), 1.0, rtol=1e-5)
    assert (d0.depths_m > 0).all()
    scores = [d.score for d in dets[1]]
    assert scores == sorted(scores, reverse=True)
    # Single image -> one list; same result as within the batch.
    single = est.detect(images[1])
    assert len(single) == 1
    np.testing.assert_allclose(single[0][0].quaternions, dets[1][0].quaternions, atol=1e-5)


def test_detect_decodes_dense_outputs() -> None:
    est = _estimator(m=3, max_detections=1)
    _force_class(est, 0)
    images = _images(1)
    det = est.detect(images)[0][0]
    dense = est.forward(images)
    model = est.model
    box = decode_boxes(dense.box_offsets[0], model.anchors, est.config.box_variances)
    a = int(np.argmin(np.abs(box.numpy() - det.box_xyxy).sum(axis=1)))
    np.testing.assert_allclose(box[a].numpy(), det.box_xyxy, atol=1e-4)
    np.testing.assert_allclose(dense.quaternions[0, a].numpy(), det.quaternions, atol=1e-5)
    depth = model.depth_anchor_m()[a] * torch.exp(dense.depth_offsets[0, a] * 0.2)
    np.testing.assert_allclose(depth.numpy(), det.depths_m, rtol=1e-5)


def test_input_validation() -> None:
    est = _estimator()
    with pytest.raises(ValueError, match="dtype float32; allowed: uint8"):
        est.detect(np.zeros((64, 64, 3), np.float32))
    with pytest.raises(ValueError, match=r"shape \(32, 32, 3\); allowed: \(64, 64, 3\)"):
        est.detect(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match="is a list"):
        est.detect([np.zeros((64, 64, 3), np.uint8)])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"K has shape \(2, 2\)"):
        est.perceive(np.zeros((64, 64, 3), np.uint8), np.eye(2))


def test_perceive_hands_hypotheses_to_poseset(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[dict[str, Any]] = []

    def fake_analyze(quats, depths_m, center_px, K, **kwargs):
        calls.append({"quats": quats, "depths": depths_m, "center": center_px, "K": K, **kwargs})
        return ("poseset", kwargs["class_id"])

    fake = types.ModuleType("ambigrasp.perception.poseset")
    fake.analyze_hypotheses = fake_analyze  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ambigrasp.perception.poseset", fake)
    est = _estimator(m=4, max_detections=2)
    _force_class(est, 1)
    k = np.array([[64.0, 0, 32], [0, 64.0, 32], [0, 0, 1]])
    scorers = [lambda *a, **kw: 0.0, None]
    out = est.perceive(_images(2), k, mode_scorer=scorers)
    assert out == [[("poseset", 1)] * 2] * 2
    assert len(calls) == 4
    dets = est.detect(_images(2))
    c = calls[0]
    np.testing.assert_array_equal(c["quats"], dets[0][0].quaternions)
    np.testing.assert_array_equal(c["center"], dets[0][0].center_px)
    np.testing.assert_array_equal(c["K"], k)
    assert c["threshold"] == est.config.ambiguity_threshold
    assert c["bandwidth"] == est.config.meanshift_bandwidth
    assert c["mode_scorer"] is scorers[0] and calls[2]["mode_scorer"] is None
    assert c["score"] == dets[0][0].score and c["class_id"] == 1
    with pytest.raises(ValueError, match="mode_scorer has 1 entries"):
        est.perceive(_images(2), k, mode_scorer=[None])


def test_replace_inference_settings_only() -> None:
    est = _estimator(m=2, max_detections=4)
    _force_class(est, 0, logit=3.0)  # softmax e^3 / (e^3 + 2) ~ 0.91
    images = _images(1)
    assert len(est.detect(images)[0]) == 4
    fewer = est.replace(max_detections=2, ambiguity_threshold=0.1)
    assert fewer.model is est.model and fewer.config.ambiguity_threshold == 0.1
    assert len(fewer.detect(images)[0]) == 2
    assert est.replace(score_threshold=0.95).detect(images) == [[]]
    with pytest.raises(ValueError, match="cannot replace \\['num_hypotheses'\\]"):
        est.replace(num_hypotheses=3)
    with pytest.raises(ValueError, match="architecture fields \\['num_hypotheses'\\]"):
        Estimator(est.model, toy_config(3))
