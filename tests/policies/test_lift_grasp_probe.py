"""benchmarks/lift_grasp_probe.py: the yaw window of a grasp, the per-rest-pose read-out on the
scripted controller, and its argument checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bench_helpers import load_benchmark

from ambigrasp.envs.objects import load_object


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_the_yaw_window_follows_the_box_footprint_across_the_8cm_jaw():
    probe = load_benchmark("lift_grasp_probe")
    box = load_object("box")  # 4 x 6 x 12 cm along the object's x, y, z
    # Upright (4 x 6 footprint): any yaw fits the jaw (4 cos + 6 sin <= 7.2 cm < 8).
    _, upright, _ = probe.yaw_tolerance_deg(box, np.eye(3), np.array([0.0, 0.0, 0.06]))
    assert upright == 90.0
    # Flat on its 6 x 12 face (x up): 6 cos a + 12 sin a <= 8 cm allows only ~9 deg (less the
    # centring tolerance); on its 4 x 12 side (y up) ~19 deg.
    _, flat, z = probe.yaw_tolerance_deg(box, _rot_y(90.0), np.array([0.0, 0.0, 0.02]))
    assert 4.0 <= flat <= 9.5 and 0.0 < z < 0.04
    _, side, _ = probe.yaw_tolerance_deg(box, _rot_x(90.0), np.array([0.0, 0.0, 0.03]))
    assert flat + 5.0 <= side <= 20.0


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_the_scripted_controller_grasps_inside_the_window(tmp_path):
    probe = load_benchmark("lift_grasp_probe")
    out = tmp_path / "probe.json"
    argv = ["--policy", "scripted", "--object", "box", "--episodes", "3", "--json", str(out)]
    assert probe.main(argv) == 0
    doc = json.loads(out.read_text())
    assert doc["success_rate"] == 1.0 and len(doc["episodes"]) == 3
    for row in doc["episodes"]:
        # The planner turns the hand onto its own grasp yaw and descends onto its height.
        assert row["low_yaw_error_deg"] <= min(2.0, row["tolerance_deg"])
        assert abs(row["low_tcp_above_m"]) < 0.01
    assert sum(s["episodes"] for s in doc["by_rest_height"]) == 3
    assert all(s["failures"] == 0 for s in doc["by_rest_height"])


def test_bad_arguments_are_named(capsys):
    probe = load_benchmark("lift_grasp_probe")
    with pytest.raises(SystemExit):
        probe.main(["--policy", "scripted", "--object", "teapot"])
    assert "--object 'teapot'; allowed:" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        probe.main(["--policy", "no/such/policy.zip"])
    assert "is not a file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        probe.main(["--policy", "scripted", "--episodes", "0"])
    assert "--episodes must be >= 1, got 0" in capsys.readouterr().err
