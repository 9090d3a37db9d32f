"""benchmarks/pose_probe.py: its fitted heads read a rotation out of features that encode one,
and not out of features that do not."""

from __future__ import annotations

import numpy as np
import torch
from bench_helpers import load_benchmark

from ambigrasp.perception.rotations import quat_to_matrix


def _probe_module():
    return load_benchmark("pose_probe")


def _random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.stack([quat_to_matrix(x) for x in q])


def test_probe_separates_decodable_from_random_features() -> None:
    probe = _probe_module()
    rng = np.random.default_rng(0)
    r = _random_rotations(1200, rng)
    # Features: the rotation's first two columns (what the 6-D head reads) mixed linearly.
    mix = rng.normal(size=(6, 16))
    feats = r[:, :, :2].transpose(0, 2, 1).reshape(-1, 6) @ mix
    noise = rng.normal(size=feats.shape)
    x = torch.tensor(feats, dtype=torch.float32)
    x_noise = torch.tensor(noise, dtype=torch.float32)
    rt = torch.tensor(r, dtype=torch.float32)
    good = probe.fit_probe(x[:1000], rt[:1000], x[1000:], rt[1000:], "6d", 0, 600, 0)
    bad = probe.fit_probe(x_noise[:1000], rt[:1000], x_noise[1000:], rt[1000:], "6d", 0, 600, 0)
    assert good["val_median_deg"] < 10.0 and good["val_below_15deg"] > 0.8
    assert bad["val_median_deg"] > 80.0  # a random rotation is ~126 deg away on median
