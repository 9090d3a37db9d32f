"""benchmarks/pose_stage_views.py: per-view angles, shares and the z side of hypotheses
against a view's equivalent poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bench_helpers import load_benchmark


def _axis_angle(axis: tuple[float, float, float], deg: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    h = math.radians(deg) / 2
    return np.concatenate([[math.cos(h)], math.sin(h) * a])


def test_view_stats_angles_shares_and_side() -> None:
    views = load_benchmark("pose_stage_views")
    truth = _axis_angle((0, 0, 1), 0.0)
    hyps = np.stack(
        [
            _axis_angle((0, 0, 1), 10.0),  # 10 deg about z: within 15, z unchanged
            _axis_angle((1, 0, 0), 30.0),  # 30 deg tilt: outside, z still on its side
            _axis_angle((1, 0, 0), 150.0),  # z turned past 90 deg: wrong side
            -_axis_angle((0, 0, 1), 5.0),  # q and -q are one rotation
        ]
    )
    best, median, share, side = views.view_stats(hyps, truth[None])
    assert best == pytest.approx(5.0, abs=1e-6)
    assert median == pytest.approx(20.0, abs=1e-6)  # angles 10, 30, 150, 5
    assert share == pytest.approx(0.5)
    assert side == pytest.approx(0.75)
    # An equivalent pose 150 deg about x makes the third hypothesis exact.
    eq = np.stack([truth, _axis_angle((1, 0, 0), 150.0)])
    best, _, share, side = views.view_stats(hyps, eq)
    assert best == pytest.approx(0.0, abs=1e-5)
    assert share == pytest.approx(0.75)
    assert side == pytest.approx(0.75)  # the side is taken against the truth, eq[0]


def test_cli_names_a_bad_checkpoint(tmp_path, capsys) -> None:
    views = load_benchmark("pose_stage_views")
    rc = views.main(["--checkpoint", str(tmp_path / "none"), "--val", str(tmp_path)])
    assert rc == 2
    assert "pose_stage_views:" in capsys.readouterr().err
