"""A pose stage that crops region-of-interest renders, end to end: the shards carry the
renders (render-dataset --roi-size), train-pose-stage trains on them and checks their
geometry, calibration draws the validation scenes again, and the envs render the windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ambigrasp.envs.dataset import DatasetConfig, ReRenderedShards, render_dataset
from ambigrasp.perception.data import ShardDataset
from ambigrasp.perception.pose_stage import roi_windows
from ambigrasp.perception.train_pose_stage import (
    CropSet,
    PoseStageTrainConfig,
    _inputs,
    train_pose_stage,
)

ROI = 48


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    root = tmp_path_factory.mktemp("roi")
    cfg = DatasetConfig(roi_size=ROI, roi_margin=0.15)
    render_dataset(root / "train", "train", 6, 0, cfg, progress=False)
    gt = DatasetConfig(roi_size=ROI, roi_margin=0.15, ground_truth=True)
    render_dataset(root / "val", "val", 4, 0, gt, progress=False)
    render_dataset(root / "plain", "val", 2, 0, DatasetConfig(ground_truth=True), progress=False)
    return root


def test_shards_carry_a_render_of_each_objects_window(shards):
    crops = CropSet(shards / "train")
    assert crops.roi_images is not None and crops.roi_windows is not None
    assert crops.roi_images.shape == (len(crops), ROI, ROI, 3)
    assert (crops.roi_size, crops.roi_context, crops.roi_margin) == (ROI, 1.25, 0.15)
    want = roi_windows(torch.from_numpy(crops.boxes.astype(np.float64)), 1.25, 0.15).numpy()
    np.testing.assert_allclose(crops.roi_windows, want, atol=1e-4)
    # The object is in the middle of its render: more of it than of the image's border.
    middle = crops.roi_images[:, ROI // 3 : 2 * ROI // 3, ROI // 3 : 2 * ROI // 3]
    assert middle.std() > 5.0
    # The inputs of an ROI pose stage are crops of those renders; without jitter the depth
    # prior's box side is the image box's.
    from ambigrasp.perception.pose_stage import PoseStageConfig

    arch = PoseStageConfig(num_classes=8, num_hypotheses=2, roi_size=ROI, roi_margin=0.15)
    x, _, q, d = _inputs(crops, np.arange(len(crops)), arch, 0.0, None)
    assert x.shape == (len(crops), 3, 64, 64) and torch.isfinite(d).all()
    plain = PoseStageConfig(num_classes=8, num_hypotheses=2)
    x0, _, q0, d0 = _inputs(crops, np.arange(len(crops)), plain, 0.0, None)
    torch.testing.assert_close(q, q0)
    torch.testing.assert_close(d, d0)
    # Same region, finer pixels: close to the image crop on average, not equal.
    assert 0.0 < float((x - x0).abs().mean()) < 0.15


def test_train_pose_stage_on_roi_shards_and_its_checks(shards, tmp_path):
    base = dict(
        num_hypotheses=2, steps=2, batch_size=4, val_objects=4, eval_interval=2,
        checkpoint_interval=2, log_interval=1, device="cpu",
    )  # fmt: skip
    net, last = train_pose_stage(
        shards / "train",
        shards / "val",
        tmp_path / "run",
        PoseStageTrainConfig(**base, roi_size=ROI, roi_margin=0.15),
        log=lambda _m: None,
    )
    assert net.config.roi_size == ROI and net.config.roi_margin == 0.15
    assert last["step"] == 2 and "val" in last
    with pytest.raises(ValueError, match=r"\(roi_size, context, margin\) = \(48, 1.25, 0.15\)"):
        train_pose_stage(
            shards / "train", shards / "val", tmp_path / "b",
            PoseStageTrainConfig(**base, roi_size=64, roi_margin=0.15), log=lambda _m: None,
        )  # fmt: skip
    with pytest.raises(ValueError, match="render-dataset --roi-size 48"):
        train_pose_stage(
            shards / "train", shards / "plain", tmp_path / "c",
            PoseStageTrainConfig(**base, roi_size=ROI, roi_margin=0.15), log=lambda _m: None,
        )  # fmt: skip
    with pytest.raises(ValueError, match="cannot hold crops jittered"):
        train_pose_stage(
            shards / "train", shards / "val", tmp_path / "d",
            PoseStageTrainConfig(**base, roi_size=ROI, roi_margin=0.15, box_jitter=0.3),
            log=lambda _m: None,
        )  # fmt: skip


def test_an_roi_estimator_calibrates_on_redrawn_scenes_and_perceives_in_the_envs(
    shards, tmp_path, monkeypatch
):
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the ids)
    from ambigrasp.envs.estimator_perception import shipped_checkpoint
    from ambigrasp.envs.estimator_training import calibrate_checkpoint
    from ambigrasp.envs.rendering import SceneRenderer
    from ambigrasp.perception.checkpoint import export_with_pose_stage, load_estimator

    net, _ = train_pose_stage(
        shards / "train", shards / "val", tmp_path / "run",
        PoseStageTrainConfig(
            num_hypotheses=3, steps=1, batch_size=4, val_objects=4, eval_interval=1,
            checkpoint_interval=1, device="cpu", roi_size=ROI, roi_margin=0.15,
        ),
        log=lambda _m: None,
    )  # fmt: skip
    detector = shipped_checkpoint("multi")
    assert detector is not None
    export_with_pose_stage(detector, net, tmp_path / "roi", {}, "test")
    est = load_estimator(tmp_path / "roi")
    assert est.roi_size == ROI
    calls: list[int] = []
    original = SceneRenderer.rgb_windows

    def counting(self, data, windows, size):
        calls.append(len(windows))
        assert size == ROI
        return original(self, data, windows, size)

    monkeypatch.setattr(SceneRenderer, "rgb_windows", counting)
    # Shards alone cannot give the renders: calibration says so, or draws the scenes again.
    from ambigrasp.perception.calibration import calibrate

    with pytest.raises(ValueError, match="ReRenderedShards"):
        calibrate(est, ShardDataset(shards / "val"), 2)
    again = ReRenderedShards(ShardDataset(shards / "val"), ROI)
    assert len(again) == 4
    with pytest.raises(RuntimeError, match="index a sample first"):
        again.roi_renderer(np.zeros(1, np.int64), np.zeros((1, 4)), ROI)
    figures = calibrate_checkpoint(tmp_path / "roi", ShardDataset(shards / "val"), 4)
    assert "ambiguity_threshold" in figures and sum(calls) > 0
    calls.clear()
    env = gym.make("ambigrasp/Grasp-v0", perception="multi", checkpoint=str(tmp_path / "roi"))
    try:
        obs, _ = env.reset(seed=0)
        assert calls == [1]  # one window: the most confident detection's
        assert obs["hypothesis_mask"].sum() == 3
    finally:
        env.close()


def test_train_pose_stage_export_names_its_data(shards, tmp_path, capsys):
    """`train-pose-stage --export` records what the train and val shards' meta say (split,
    seed, count, window geometry), so a checkpoint names the scenes it learned from."""
    import json

    from ambigrasp.cli import main

    stem = tmp_path / "export"
    rc = main(
        [
            "train-pose-stage", "--data", str(shards / "train"), "--val", str(shards / "val"),
            "--out", str(tmp_path / "run"), "--num-hypotheses", "1", "--steps", "2",
            "--batch-size", "4", "--eval-interval", "2", "--checkpoint-interval", "2",
            "--threads", "1", "--roi-size", str(ROI), "--roi-margin", "0.15",
            "--export", str(stem), "--quiet",
        ]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    data = json.loads(stem.with_suffix(".json").read_text())["metrics"]["pose_stage_data"]
    assert data["train"] == {
        "dir": str(shards / "train"), "split": "train", "seed": 0, "count": 6,
        "first_index": 0, "image_size": 128, "max_objects": 3, "ground_truth": False,
        "roi_size": ROI, "roi_context": 1.25, "roi_margin": 0.15,
    }  # fmt: skip
    assert (data["val"]["split"], data["val"]["count"], data["val"]["ground_truth"]) == (
        "val", 4, True,
    )  # fmt: skip
