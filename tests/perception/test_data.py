"""Shards (ragged round trip, meta, atomicity, no pickles), datasets, augmentation, collate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from toy import TOY_CLASSES, toy_sample

from ambigrasp.perception import data as data_mod
from ambigrasp.perception.data import (
    OnTheFlyDataset,
    ShardDataset,
    augment_image,
    collate,
    read_meta,
    read_shard,
    write_shard,
)

META = {"class_names": list(TOY_CLASSES), "seed": 3}


def _samples(seed: int, counts: list[int]) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [toy_sample(rng, num_objects=n) for n in counts]


def _assert_same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert x.shape == y.shape, key
        np.testing.assert_array_equal(x.astype(y.dtype), y, err_msg=key)


def test_shard_round_trip_ragged(tmp_path: Path) -> None:
    samples = _samples(0, [1, 0, 3, 2])
    assert samples[1]["boxes"].shape == (0, 4)
    path = tmp_path / "train_0000000.npz"
    write_shard(path, samples, META)
    back, meta = read_shard(path)
    assert len(back) == 4
    for a, b in zip(samples, back, strict=True):
        _assert_same(a, b)
    assert back[2]["equivalent_offsets"].tolist() == samples[2]["equivalent_offsets"].tolist()
    assert back[0]["image"].dtype == np.uint8 and back[0]["K"].dtype == np.float64
    assert back[2]["quaternions"].dtype == np.float32 and back[2]["classes"].dtype == np.int64
    assert meta["count"] == 4 and meta["class_names"] == list(TOY_CLASSES)
    assert meta["image_size"] == 64 and meta["seed"] == 3
    # No pickles inside.
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_meta_json_and_shard_dataset(tmp_path: Path) -> None:
    a, b = _samples(1, [1, 2]), _samples(2, [3, 1, 1])
    write_shard(tmp_path / "train_0000000.npz", a, META)
    write_shard(tmp_path / "train_0000002.npz", b, META)
    write_shard(tmp_path / "val_0000000.npz", _samples(3, [1]), META)
    meta = read_meta(tmp_path)
    assert meta["count"] == 6 and meta["format_version"] == data_mod.FORMAT_VERSION
    assert meta["shards"] == {"train_0000000.npz": 2, "train_0000002.npz": 3, "val_0000000.npz": 1}
    ds = ShardDataset(tmp_path, pattern="train_*.npz", max_cached_shards=1)
    assert len(ds) == 5 and ds.class_names == list(TOY_CLASSES) and ds.image_size == 64
    for i, s in enumerate(a + b):
        _assert_same(s, ds[i])
    _assert_same(ds[-1], b[-1])
    with pytest.raises(IndexError):
        ds[5]
    assert len(ShardDataset(tmp_path)) == 6
    with pytest.raises(ValueError, match=r"class_names"):
        write_shard(tmp_path / "x.npz", a, {"class_names": ["other", "names"]})


def test_write_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "s.npz"

    def failing(f, **arrays):
        f.write(b"partial data")
        raise RuntimeError("disk full")

    monkeypatch.setattr(data_mod.np, "savez_compressed", failing)
    with pytest.raises(RuntimeError, match=r"disk full"):
        write_shard(path, _samples(0, [1]), META)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    monkeypatch.undo()
    bad = _samples(0, [2])
    bad[0]["boxes"] = bad[0]["boxes"][:1]
    with pytest.raises(ValueError, match=r"sample 0 .*'boxes'.*shape \(1, 4\)"):
        write_shard(path, bad, META)
    wrong_class = _samples(0, [1])
    wrong_class[0]["classes"] = np.array([5])
    with pytest.raises(ValueError, match=r"allowed: \[0, 2\)"):
        write_shard(path, wrong_class, META)
    assert not path.exists() and not (tmp_path / "meta.json").exists()


def test_read_shard_refuses_pickles(tmp_path: Path) -> None:
    path = tmp_path / "evil.npz"
    np.savez(path, images=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match=r"evil.npz"):
        read_shard(path)
    (tmp_path / "trunc.npz").write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(ValueError, match=r"trunc.npz"):
        read_shard(tmp_path / "trunc.npz")


def test_meta_json_is_valid_json(tmp_path: Path) -> None:
    write_shard(tmp_path / "a.npz", _samples(0, [1]), META)
    doc = json.loads((tmp_path / "meta.json").read_text())
    assert doc["class_names"] == list(TOY_CLASSES) and doc["count"] == 1


def test_on_the_fly_is_deterministic_per_index() -> None:
    ds = OnTheFlyDataset(toy_sample, 10, seed=5)
    _assert_same(ds[3], ds[3])
    _assert_same(ds[3], OnTheFlyDataset(toy_sample, 10, seed=5)[3])
    assert not np.array_equal(ds[3]["image"], ds[4]["image"])
    assert not np.array_equal(ds[3]["image"], OnTheFlyDataset(toy_sample, 10, seed=6)[3]["image"])
    with pytest.raises(IndexError):
        ds[10]


def test_augmentation_deterministic_and_photometric() -> None:
    img = toy_sample(np.random.default_rng(0))["image"]
    a = augment_image(img, np.random.default_rng(1))
    b = augment_image(img, np.random.default_rng(1))
    c = augment_image(img, np.random.default_rng(2))
    assert a.dtype == np.uint8 and a.shape == img.shape
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, img)
    # Photometric only: the image stays strongly correlated with the original.
    corr = np.corrcoef(a.reshape(-1).astype(float), img.reshape(-1).astype(float))[0, 1]
    assert corr > 0.8
    blurred = augment_image(
        img,
        np.random.default_rng(0),
        blur_prob=1.0,
        noise_std=0.0,
        brightness=0,
        contrast=0,
        saturation=0,
        channel_gain=0,
        max_blur_sigma=1.2,
    )
    assert (
        np.abs(np.diff(blurred.astype(float), axis=1)).mean()
        < np.abs(np.diff(img.astype(float), axis=1)).mean()
    )


def test_collate() -> None:
    samples = _samples(0, [1, 0, 2])
    batch = collate(samples)
    assert batch.images.shape == (3, 64, 64, 3) and batch.images.dtype == torch.uint8
    assert batch.K.shape == (3, 3, 3) and batch.K.dtype == torch.float64
    assert [t.boxes.shape[0] for t in batch.targets] == [1, 0, 2]
    assert batch.targets[2].quaternions.shape == (2, 4)
    assert batch.targets[1].centers_px.shape == (0, 2)
    with pytest.raises(ValueError, match=r"at least one"):
        collate([])
