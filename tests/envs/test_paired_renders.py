"""Paired renders (``render-dataset --pair-turn-deg``): the same scene with every object turned
about its vertical, for the pose stage's motion consistency."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ambigrasp.envs.dataset import DatasetConfig, SceneSampler, render_dataset
from ambigrasp.perception.rotations import geodesic_distance, quat_conjugate, quat_multiply


def test_paired_renders_turn_each_object_about_its_vertical() -> None:
    with pytest.raises(ValueError, match=r"pair_turn_deg=120\.0; allowed: \[0, 90\]"):
        DatasetConfig(pair_turn_deg=120.0)
    plain = SceneSampler(DatasetConfig(objects=("asym_bracket", "cup"), max_objects=2))
    try:
        with pytest.raises(ValueError, match="pair_turn_deg=0 renders no pairs"):
            plain.sample_pair(0, "train", 0)
    finally:
        plain.close()
    sampler = SceneSampler(
        DatasetConfig(objects=("asym_bracket", "cup"), max_objects=2, pair_turn_deg=20.0)
    )
    try:
        for k in range(3):
            a, b = sampler.sample_pair(0, "val", k)
            np.testing.assert_array_equal(a["classes"], b["classes"])
            np.testing.assert_allclose(a["centers_px"], b["centers_px"], atol=1e-3)
            np.testing.assert_allclose(a["depths_m"], b["depths_m"], atol=1e-5)
            assert not np.array_equal(a["image"], b["image"])
            # The relative rotation is a turn of at most 20 deg about the world vertical.
            rel = quat_multiply(b["quaternions"], quat_conjugate(a["quaternions"]))
            angles = np.degrees(geodesic_distance(rel, np.array([1.0, 0.0, 0.0, 0.0])))
            assert (angles <= 20.0 + 1e-3).all()
            axes = rel[:, 1:] / np.maximum(np.linalg.norm(rel[:, 1:], axis=1, keepdims=True), 1e-9)
            big = angles > 1.0
            if big.sum() >= 2:  # all turn about the same (vertical) axis, in the camera frame
                dots = np.abs(axes[big] @ axes[big][0])
                assert (dots > 0.999).all()
        # Deterministic per (seed, split, index).
        again = sampler.sample_pair(0, "val", 2)
        np.testing.assert_array_equal(again[1]["image"], b["image"])
    finally:
        sampler.close()


def test_render_dataset_writes_pairs_and_refuses_odd_counts(tmp_path: Path) -> None:
    cfg = DatasetConfig(objects=("asym_bracket",), max_objects=1, pair_turn_deg=10.0)
    with pytest.raises(ValueError, match=r"num_images \(3\) and shard_size \(2\) must be even"):
        render_dataset(tmp_path / "odd", "train", 3, 0, cfg, shard_size=2, progress=False)
    assert not (tmp_path / "odd").exists() or not any((tmp_path / "odd").iterdir())
    render_dataset(tmp_path / "pairs", "train", 4, 0, cfg, shard_size=2, progress=False)
    from ambigrasp.perception.train_pose_stage import CropSet

    crops = CropSet(tmp_path / "pairs")
    assert crops.pair_turn_deg == 10.0
    np.testing.assert_array_equal(crops.partner, [1, 0, 3, 2])
    np.testing.assert_array_equal(crops.pair_first, [True, False, True, False])


def test_crop_sets_of_several_directories_concatenate_with_their_pairs(tmp_path: Path) -> None:
    from ambigrasp.perception.train_pose_stage import CropSet

    cfg = DatasetConfig(objects=("marked_cylinder", "cup"), max_objects=2, pair_turn_deg=10.0)
    render_dataset(tmp_path / "a", "train", 4, 0, cfg, shard_size=2, progress=False)
    render_dataset(tmp_path / "b", "train", 2, 1, cfg, shard_size=2, progress=False)
    a, b = CropSet(tmp_path / "a"), CropSet(tmp_path / "b")
    both = CropSet.concatenate([a, b])
    assert len(both) == len(a) + len(b)
    assert both.images.shape[0] == a.images.shape[0] + b.images.shape[0]
    np.testing.assert_array_equal(both.image, np.concatenate([a.image, b.image + len(a.images)]))
    np.testing.assert_array_equal(both.partner[: len(a)], a.partner)
    np.testing.assert_array_equal(both.partner[len(a) :], b.partner + len(a))
    # Every object's partner is the same object in the other image of its pair.
    assert (both.partner >= 0).all()
    np.testing.assert_array_equal(both.partner[both.partner], np.arange(len(both)))
    np.testing.assert_array_equal(both.classes[both.partner], both.classes)
    assert a.feature_pixels is not None and b.feature_pixels is not None
    assert both.feature_pixels is not None
    np.testing.assert_array_equal(
        both.feature_pixels, np.concatenate([a.feature_pixels, b.feature_pixels])
    )
    np.testing.assert_array_equal(both.quaternions[len(a) :], b.quaternions)
    assert CropSet.concatenate([a]) is a
    render_dataset(
        tmp_path / "roi", "train", 2, 2, DatasetConfig(**{**cfg.__dict__, "roi_size": 32}),
        shard_size=2, progress=False,
    )  # fmt: skip
    with pytest.raises(ValueError, match="differ in roi_size: 0 and 32"):
        CropSet.concatenate([a, CropSet(tmp_path / "roi")])
    with pytest.raises(ValueError, match="no crop sets"):
        CropSet.concatenate([])
