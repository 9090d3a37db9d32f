"""`ambigrasp bench`: the figure names of issue 6, target bookkeeping and the CSV schema.

Nothing here asserts a speed (that is what the benchmark is for); the measured values are only
checked for being finite and positive.
"""

from __future__ import annotations

import csv
import math
import os

import pytest

from ambigrasp import bench as B

REQUIRED = (
    "render_fps_64",
    "render_fps_128",
    "estimator_ms_m1",
    "estimator_ms_m30",
    "analysis_ms_m30",
    "perception_ms_per_frame",
    "perception_floor_ms",
    "perception_over_floor",
    *B.BREAKDOWN,
    "meanshift_speedup_vs_sklearn",
    "grasp_steps_per_s_oracle",
    "grasp_steps_per_s_multi",
    "grasp_multi_over_oracle_throughput",
    "lift_steps_per_s",
    "subproc2_speedup",
    "ppo_env_steps_per_s",
    "estimator_train_images_per_s",
    "peak_rss_mb",
)
EXTRA = ("estimator_algorithm1_ms_m30", "estimator_algorithm1_photometric_ms_m30")


def _fake_parts(monkeypatch: pytest.MonkeyPatch, values: dict[str, float]) -> None:
    names = [n for n in REQUIRED + EXTRA if n != "peak_rss_mb"]
    chunks = [names[i::4] for i in range(4)]
    for fn, chunk in zip(
        ("bench_rendering", "bench_perception", "bench_envs", "bench_training"), chunks, strict=True
    ):
        monkeypatch.setattr(
            B, fn, lambda quick, chunk=chunk: {n: values.get(n, 1.0) for n in chunk}
        )


def test_run_bench_reports_every_figure_with_units_and_targets(
    monkeypatch: pytest.MonkeyPatch, tmp_path
) -> None:
    _fake_parts(monkeypatch, {"perception_ms_per_frame": 15.5, "lift_steps_per_s": 1000.0})
    result = B.run_bench(quick=True)
    assert set(REQUIRED) <= set(result["figures"])
    assert all(result["units"][n] for n in REQUIRED)
    assert result["units"]["perception_over_floor"] == "x"
    assert all(result["units"][n] == "ms/frame" for n in B.BREAKDOWN)
    t = result["targets"]
    assert set(t) == set(B.TARGETS)
    assert t["perception_ms_per_frame"] == {"op": "<=", "target": 15.0, "met": False}
    assert t["perception_over_floor"] == {"op": "<=", "target": 1.3, "met": True}
    assert t["grasp_multi_over_oracle_throughput"]["target"] == 0.7
    assert t["lift_steps_per_s"]["met"] is True  # >= is inclusive
    assert t["analysis_ms_m30"]["met"] is True and t["meanshift_speedup_vs_sklearn"]["met"] is False
    assert "MISSED" in B.format_table(result)
    path = tmp_path / "out" / "bench.csv"
    B.write_csv(str(path), result)
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == ["figure", "value", "unit", "settings", "machine"]
    by_name = {r["figure"]: r for r in rows}
    assert float(by_name["perception_ms_per_frame"]["value"]) == 15.5
    assert by_name["lift_steps_per_s"]["unit"] == "env steps/s"
    assert "cores" in by_name["lift_steps_per_s"]["machine"]
    # The figures say how llvmpipe drew (import ambigrasp defaults it to the calling thread).
    assert B.machine_description()["lp_num_threads"] == os.environ.get("LP_NUM_THREADS", "")
    assert not list(path.parent.glob(".*tmp"))  # written atomically, nothing left behind


def test_perception_figures_are_measured_on_the_shipped_estimators() -> None:
    fig = B.bench_perception(quick=True)
    for name in (
        "estimator_ms_m1",
        "estimator_ms_m30",
        "analysis_ms_m30",
        "meanshift_speedup_vs_sklearn",
        "perception_ms_per_frame",
        "estimator_algorithm1_ms_m30",
        "estimator_algorithm1_photometric_ms_m30",
    ):
        assert math.isfinite(fig[name]) and fig[name] > 0, name
    assert fig["estimators_trained"] == 1.0  # the shipped checkpoints, not stand-ins
    # Issue 17: the frame against its floor measured in the same loop, and where the rest goes.
    for name in ("perception_floor_ms", "perception_over_floor", *B.BREAKDOWN):
        assert math.isfinite(fig[name]) and fig[name] >= 0, name
    floor = fig["perception_render_ms"] + fig["perception_detect_ms"]
    floor += fig["perception_analysis_ms"]
    assert fig["perception_floor_ms"] == pytest.approx(floor)
    assert fig["perception_over_floor"] == pytest.approx(fig["perception_ms_per_frame"] / floor)
    # The bench scene is an ambiguous box: its frame runs the mode check.
    assert fig["perception_mode_check_render_ms"] > 0 and fig["perception_mode_check_score_ms"] > 0
    assert fig["perception_pose_stage_ms"] > 0  # the shipped estimators have a pose stage
    # A frame is the render plus CNN + Algorithm 1 on it: never cheaper than the CNN alone.
    assert fig["perception_ms_per_frame"] > fig["estimator_ms_m30"]
    # The photometric check adds an RGB render per verified mode to the contour check's work.
    assert fig["estimator_algorithm1_photometric_ms_m30"] > fig["estimator_ms_m30"]


def test_old_module_path_still_works_and_warns() -> None:
    import ambigrasp.policies.benchmark as old

    for name in ("run_bench", "format_table", "write_csv", "TARGETS", "bench_perception"):
        with pytest.warns(DeprecationWarning, match=rf"use ambigrasp\.bench\.{name}$"):
            assert getattr(old, name) is getattr(B, name)
    with pytest.warns(
        DeprecationWarning, match=r"ambigrasp\.policies\.benchmark\.run_bench is dep"
    ):
        from ambigrasp.policies.benchmark import run_bench
    assert run_bench is B.run_bench
    with pytest.raises(
        AttributeError, match=r"'ambigrasp\.policies\.benchmark' has no attribute 'x'"
    ):
        _ = old.x
    assert "run_bench" in dir(old)
