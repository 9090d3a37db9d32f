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


@pytest.fixture(scope="module")
def roi_export(shards, tmp_path_factory):
    """The shipped detector with a 3-hypothesis pose stage trained one step on the windows."""
    from ambigrasp.envs.estimator_perception import shipped_checkpoint
    from ambigrasp.perception.checkpoint import export_with_pose_stage

    root = tmp_path_factory.mktemp("roi_export")
    net, _ = train_pose_stage(
        shards / "train", shards / "val", root / "run",
        PoseStageTrainConfig(
            num_hypotheses=3, steps=1, batch_size=4, val_objects=4, eval_interval=1,
            checkpoint_interval=1, device="cpu", roi_size=ROI, roi_margin=0.15,
        ),
        log=lambda _m: None,
    )  # fmt: skip
    detector = shipped_checkpoint("multi")
    assert detector is not None
    export_with_pose_stage(detector, net, root / "roi", {}, "test")
    return root / "roi"


def test_an_roi_estimator_calibrates_on_redrawn_scenes_and_perceives_in_the_envs(
    shards, roi_export, tmp_path, monkeypatch
):
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the ids)
    from ambigrasp.envs.estimator_training import calibrate_checkpoint
    from ambigrasp.envs.rendering import SceneRenderer
    from ambigrasp.perception.checkpoint import load_estimator

    export = roi_export
    est = load_estimator(export)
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
    figures = calibrate_checkpoint(export, ShardDataset(shards / "val"), 4)
    assert "ambiguity_threshold" in figures and sum(calls) > 0
    calls.clear()
    env = gym.make("ambigrasp/Grasp-v0", perception="multi", checkpoint=str(export))
    try:
        obs, _ = env.reset(seed=0)
        assert calls == [1]  # one window: the most confident detection's
        assert obs["hypothesis_mask"].sum() == 3
    finally:
        env.close()


def test_a_detection_service_batches_an_roi_estimators_detector_and_the_env_its_windows(
    roi_export,
):
    """For a pose stage that crops region-of-interest renders, the batched detection service
    runs the detector for all envs' images and answers each with its candidates; the client
    draws the windows of its own env's scene: the same detections as the env alone."""
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the ids)
    from ambigrasp.envs.batched_perception import (
        DetectionClient,
        DetectionRequest,
        DetectionService,
        attach_detection_client,
        detector_spec,
        env_perceiver,
    )
    from ambigrasp.perception.inference import Candidates, Estimator

    envs = [
        gym.make("ambigrasp/Grasp-v0", perception="multi", checkpoint=str(roi_export))
        for _ in range(2)
    ]
    try:
        requests, local, perceivers = [], [], []
        for i, env in enumerate(envs):
            env.reset(seed=20 + i)
            p = env_perceiver(env)
            assert p is not None and p.detector.roi_size == ROI
            u = env.unwrapped
            perceivers.append(p)
            requests.append(DetectionRequest(detector_spec(p), u.last_image, u.renderer.K))
            local.append(p.detect(u.last_image, u.renderer.K))
        service = DetectionService()
        answers = service.serve(requests)
        assert service.batches == 1 and service.images == 2
        for ans, want, p, r in zip(answers, local, perceivers, requests, strict=True):
            assert isinstance(ans, Candidates) and ans.class_id.numel() == len(want) == 1
            got = p.roi_hypotheses(ans, r.K)
            assert len(got) == 1 and got[0].class_id == want[0].class_id
            np.testing.assert_allclose(got[0].box_xyxy, want[0].box_xyxy, atol=1e-3)
            dots = np.abs(np.sum(got[0].quaternions * want[0].quaternions, axis=-1))
            np.testing.assert_allclose(dots, 1.0, atol=1e-5)
            np.testing.assert_allclose(got[0].depths_m, want[0].depths_m, rtol=1e-5)

        class Loopback:
            def __init__(self) -> None:
                self.service, self.answers, self.sent = DetectionService(), [], 0

            def send(self, obj: object) -> None:
                self.sent += 1
                self.answers.append(self.service.serve([obj])[0])

            def recv(self) -> object:
                return self.answers.pop(0)

        # Attached, the env's own step goes through the service and draws its window.
        env = envs[0]
        link = Loopback()
        assert attach_detection_client(env, link)
        try:
            served = perceivers[0].detect(requests[0].image, requests[0].K)
        finally:
            perceivers[0].attach_detection(None)
        assert link.sent == 1 and len(served) == 1
        np.testing.assert_allclose(served[0].quaternions, local[0][0].quaternions, atol=1e-5)
        # A client without the env's finishing step says what it lacks.
        bare = DetectionClient(Loopback(), requests[0].spec)
        with pytest.raises(ValueError, match="no finish"):
            bare(requests[0].image, requests[0].K)
        # Estimators without windows keep the one-go detect().
        plain = Estimator(perceivers[0].detector.model, perceivers[0].detector.config)
        assert plain.roi_size == 0
        with pytest.raises(ValueError, match="roi_size=0"):
            plain.detect_candidates(requests[0].image)
        with pytest.raises(ValueError, match="roi_size=0"):
            plain.roi_hypotheses(answers[0], requests[0].K, perceivers[0].roi_renderer)
    finally:
        for e in envs:
            e.close()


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


def test_train_pose_stage_trains_on_several_directories_and_names_each(shards, tmp_path, capsys):
    import json

    from ambigrasp.cli import main

    stem = tmp_path / "export"
    rc = main(
        [
            "train-pose-stage", "--data", str(shards / "train"), str(shards / "val"),
            "--val", str(shards / "val"), "--out", str(tmp_path / "run"),
            "--num-hypotheses", "1", "--steps", "2", "--batch-size", "4", "--eval-interval", "2",
            "--checkpoint-interval", "2", "--threads", "1", "--roi-size", str(ROI),
            "--roi-margin", "0.15", "--feature-weight", "3", "--export", str(stem), "--quiet",
        ]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    data = json.loads(stem.with_suffix(".json").read_text())["metrics"]["pose_stage_data"]
    assert [(d["dir"], d["split"], d["count"]) for d in data["train"]] == [
        (str(shards / "train"), "train", 6),
        (str(shards / "val"), "val", 4),
    ]
    record = json.loads(stem.with_suffix(".json").read_text())["metrics"]
    assert record["pose_stage_train_config"]["feature_weight"] == 3.0
