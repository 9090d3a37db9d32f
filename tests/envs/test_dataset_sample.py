"""The dataset's samples are ``perception.data.Sample``: its keys, dtypes and shapes."""

from __future__ import annotations

import typing

import numpy as np
import pytest

from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
from ambigrasp.perception import data
from ambigrasp.perception.data import Sample, read_shard, validate_sample, write_shard

# key: (dtype, shape with N objects, H = W = image side, E equivalent poses)
_DOCUMENTED = {
    "image": (np.uint8, ("H", "W", 3)),
    "K": (np.float64, (3, 3)),
    "boxes": (np.float32, ("N", 4)),
    "classes": (np.int64, ("N",)),
    "quaternions": (np.float32, ("N", 4)),
    "depths_m": (np.float32, ("N",)),
    "centers_px": (np.float32, ("N", 2)),
    "ambiguous": (np.bool_, ("N",)),
    "axes": (np.float32, ("N", 3)),
    "masks": (np.bool_, ("N", "H", "W")),
    "equivalent_quaternions": (np.float32, ("E", 4)),
    "equivalent_offsets": (np.int64, ("N+1",)),
    "roi_images": (np.uint8, ("N", "S", "S", 3)),
    "roi_windows": (np.float32, ("N", 4)),
    "feature_pixels": (np.int32, ("N",)),
}
_ROI_KEYS = {"roi_images", "roi_windows"}
_GROUND_TRUTH_KEYS = {"ambiguous", "axes", "masks", "equivalent_quaternions", "equivalent_offsets"}
_ROI = 32


def _check(sample: Sample, size: int) -> None:
    n = len(sample["classes"])
    e = len(sample.get("equivalent_quaternions", ()))
    dims = {"H": size, "W": size, "N": n, "E": e, "N+1": n + 1, "S": _ROI}
    for key, value in sample.items():
        dtype, shape = _DOCUMENTED[key]
        assert value.dtype == dtype, key
        assert value.shape == tuple(dims.get(d, d) for d in shape), key


@pytest.mark.parametrize(("ground_truth", "roi"), [(False, 0), (True, 0), (False, _ROI)])
def test_scene_samples_have_the_typed_keys_dtypes_and_shapes(tmp_path, ground_truth, roi):
    assert set(Sample.__required_keys__) | set(Sample.__optional_keys__) == set(_DOCUMENTED)
    assert set(typing.get_type_hints(Sample)) == set(_DOCUMENTED)
    # read_shard builds its samples from these tables (and casts them to Sample).
    tables = {*data._REQUIRED, *data._OPTIONAL_PER_OBJECT}
    assert tables | {"image", "K", "equivalent_quaternions", "equivalent_offsets"} == set(
        _DOCUMENTED
    )
    sampler = SceneSampler(
        DatasetConfig(image_size=64, max_objects=3, ground_truth=ground_truth, roi_size=roi)
    )
    try:
        samples = [sampler.sample(0, "val", i) for i in range(3)]
    finally:
        sampler.close()
    want = (
        set(Sample.__required_keys__)
        | {"feature_pixels"}  # every split carries it (train shards weight views by it)
        | (_GROUND_TRUTH_KEYS if ground_truth else set())
        | (_ROI_KEYS if roi else set())
    )
    assert set(Sample.__optional_keys__) == _GROUND_TRUTH_KEYS | _ROI_KEYS | {"feature_pixels"}
    for s in samples:
        assert set(s) == want
        validate_sample(s, 64)
        _check(s, 64)
    write_shard(tmp_path / "s.npz", samples, {"class_names": list(sampler.class_names)})
    back, _ = read_shard(tmp_path / "s.npz")
    for s, b in zip(samples, back, strict=True):
        assert set(b) == set(s)
        _check(b, 64)
        for key in s:
            np.testing.assert_array_equal(b[key], s[key])


def test_feature_pixels_count_the_feature_parts_in_the_image_and_are_minus_one_without_them():
    from ambigrasp.envs.ground_truth import feature_geom_ids

    # The shipped image size: at 64 px the mark is rarely 3 pixels.
    sampler = SceneSampler(DatasetConfig(max_objects=3, ground_truth=True))
    seen = {"cup": 0, "marked_cylinder": 0}
    try:
        for i in range(100):
            s = sampler.sample(0, "val", i)
            seg = sampler.renderer.segmentation(sampler.scene.data)
            for c, fp, amb in zip(s["classes"], s["feature_pixels"], s["ambiguous"], strict=True):
                name = sampler.class_names[c]
                ids = feature_geom_ids(sampler.scene, name)
                if not ids:
                    assert fp == -1, name
                    continue
                assert fp == int(np.isin(seg, ids).sum()), name
                seen[name] += int(fp >= data.FEATURE_MIN_PIXELS)
                if fp >= data.FEATURE_MIN_PIXELS:
                    assert not amb, (name, fp)  # a seen feature makes the view unambiguous
    finally:
        sampler.close()
    assert seen["cup"] > 0 and seen["marked_cylinder"] > 0, seen
