"""Training instrumentation: episode statistics (TensorBoard), learning curves (curve.json per
run, rl_curves.{json,csv,png} over seeds), benchmarks/rl_curves.py. Schemas and bookkeeping,
never learning: the runs are a few hundred steps."""

from __future__ import annotations

import csv
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ambigrasp  # noqa: F401
from ambigrasp.cli import main
from ambigrasp.policies.callbacks import STATS_TAGS, EpisodeStats
from ambigrasp.policies.curves import (
    RUN_KEYS,
    curve_bands,
    gather_curves,
    read_curve,
    write_curves,
)
from ambigrasp.policies.train import PolicyTrainConfig, train

ROOT = Path(__file__).resolve().parents[2]
TINY = dict(object="box", n_steps=64, batch_size=64, n_epochs=1, checkpoint_freq=0)


# ----------------------------------------------------------------- statistics
def test_episode_stats_over_the_last_window():
    stats = EpisodeStats(window=3)
    assert stats.summary() == {}
    stats.add(
        {"is_success": True, "pred_ambiguous": True, "gt_ambiguous": False, "rot_err_deg": 90.0}
    )
    stats.add(
        {"is_success": False, "pred_ambiguous": True, "gt_ambiguous": True, "rot_err_deg": 4.0}
    )
    stats.add({"is_success": True, "pred_ambiguous": False, "rot_err_deg": 2.0, "looks": 2})
    stats.add({"is_success": True, "looks": 1})  # nothing detected: no pose-set keys
    summary = stats.summary()  # the first episode has left the window
    assert summary == {
        "success_rate": pytest.approx(2 / 3),
        "episodes": 3.0,
        "pred_ambiguous_share": pytest.approx(0.5),
        "gt_agreement": 1.0,  # only the second episode has both labels: they agree
        "rot_err_deg_median": pytest.approx(3.0),
        "looks_mean": pytest.approx(1.5),
    }
    assert set(summary) <= set(STATS_TAGS)
    only_success = EpisodeStats(2)
    only_success.add({"is_success": False})
    assert only_success.summary() == {"success_rate": 0.0, "episodes": 1.0}
    with pytest.raises(ValueError, match="window must be an int >= 1, got 0"):
        EpisodeStats(0)


# ---------------------------------------------------------------- curves
def _curve(path: Path, seed: int, steps, rates, **keys) -> Path:
    run = {
        "env": "ambigrasp/Grasp-v0", "algo": "ppo", "perception": "oracle",
        "action_frame": "world", "seed": seed, "steps": steps, "success_rate": rates,
        "eval_episodes": 4, **keys,
    }  # fmt: skip
    path.mkdir(parents=True)
    (path / "curve.json").write_text(json.dumps(run))
    return path


def test_bands_are_mean_min_max_over_the_seeds_at_common_steps(tmp_path):
    runs = [
        _curve(tmp_path / "a", 1, [0, 64, 128], [0.0, 0.5, 1.0]),
        _curve(tmp_path / "b", 0, [0, 64, 128, 192], [0.25, 0.25, 0.5, 0.75]),
        _curve(tmp_path / "c", 0, [0, 64], [1.0, 1.0], perception="multi"),
    ]
    payload = gather_curves(runs)
    assert [(r["perception"], r["seed"]) for r in payload["runs"]] == [
        ("multi", 0), ("oracle", 0), ("oracle", 1),
    ]  # fmt: skip
    assert all(set(r) == set(RUN_KEYS) for r in payload["runs"])
    bands = curve_bands(payload)
    oracle = next(b for b in bands if b["perception"] == "oracle")
    assert oracle["seeds"] == [0, 1] and oracle["steps"] == [0, 64, 128]
    assert oracle["mean"] == pytest.approx([0.125, 0.375, 0.75])
    assert oracle["min"] == [0.0, 0.25, 0.5] and oracle["max"] == [0.25, 0.5, 1.0]
    with pytest.raises(ValueError, match="twice"):
        gather_curves([*runs, _curve(tmp_path / "d", 1, [0], [0.0])])
    with pytest.raises(ValueError, match="steps must increase strictly"):
        read_curve(_curve(tmp_path / "e", 3, [0, 64, 64], [0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="no curves to write"):
        write_curves({"runs": []}, tmp_path / "x.json")


def _check_curve_files(json_path: Path, seeds: list[int], total: int, freq: int) -> dict:
    payload = json.loads(json_path.read_text())
    assert set(payload) == {"runs"}
    assert [r["seed"] for r in payload["runs"]] == seeds
    for run in payload["runs"]:
        assert set(run) == {*RUN_KEYS, "wall_s"}
        walls = run["wall_s"]  # the run's seconds up to each point: positive, non-decreasing
        assert len(walls) == len(run["steps"]) and walls[0] >= 0.0
        assert all(b >= a for a, b in itertools.pairwise(walls))
        assert (run["env"], run["algo"], run["perception"], run["action_frame"]) == (
            "ambigrasp/Grasp-v0", "ppo", "oracle", "world",
        )  # fmt: skip
        assert run["steps"] == list(range(0, total + 1, freq))  # start, every freq, end
        assert all(0.0 <= r <= 1.0 for r in run["success_rate"])
    with json_path.with_suffix(".csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == sum(len(r["steps"]) for r in payload["runs"])
    assert set(rows[0]) == set(RUN_KEYS)
    first = payload["runs"][0]
    assert [int(r["steps"]) for r in rows[: len(first["steps"])]] == first["steps"]
    assert json_path.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return payload


def test_train_policy_seeds_write_the_learning_curves_and_statistics(tmp_path):
    """`train-policy --seeds 0,1 --eval-freq 64` on 128 oracle steps: each seed's curve.json,
    rl_curves.{json,csv,png} of both, seeds.json naming them, TensorBoard tags of the
    episode and perception statistics and of the curve, config.json with the zoo sources."""
    out = tmp_path / "runs"
    rc = main(
        [
            "train-policy", "--seeds", "0,1", "--object", "box", "--total-timesteps", "128",
            "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1", "--checkpoint-freq", "0",
            "--eval-freq", "64", "--curve-episodes", "2", "--eval-episodes", "0",
            "--no-progress", "--out", str(out),
        ]
    )  # fmt: skip
    assert rc == 0
    payload = _check_curve_files(out / "rl_curves.json", [0, 1], total=128, freq=64)
    for run in payload["runs"]:
        rates = np.array(run["success_rate"]) * 2
        assert np.allclose(rates, np.round(rates))  # wins out of 2 episodes
    summary = json.loads((out / "seeds.json").read_text())
    assert summary["curves"] == [str(out / f"rl_curves.{e}") for e in ("json", "csv", "png")]
    config = json.loads((out / "seed_0" / "config.json").read_text())
    assert config["n_steps"] == 64 and config["hyperparameter_sources"]["n_steps"] == "given"
    assert config["gae_lambda"] == 0.95 and config["hyperparameter_sources"]["gae_lambda"] == "zoo"

    event_accumulator = pytest.importorskip(
        "tensorboard.backend.event_processing.event_accumulator"
    )
    logs = list((out / "seed_0").glob("tb_*"))
    assert len(logs) == 1
    acc = event_accumulator.EventAccumulator(str(logs[0]))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    # Oracle: the pose set is the truth, its ambiguity flag the ground-truth label.
    wanted = {STATS_TAGS[k] for k in STATS_TAGS if k != "looks_mean"} | {"eval/success_rate"}
    assert wanted <= tags, wanted - tags
    agreement = [e.value for e in acc.Scalars("perception/gt_agreement")]
    assert agreement and all(v == 1.0 for v in agreement)
    error = [e.value for e in acc.Scalars("perception/rot_err_deg_median")]
    assert all(0.0 <= v < 1.0 for v in error)
    episodes = [e.value for e in acc.Scalars("episode/window_episodes")]
    assert episodes == [64.0, 100.0]  # one-step episodes per rollout of 64, the window of 100


def test_curve_evaluation_leaves_training_unchanged_and_resume_extends_the_curve(tmp_path):
    from ambigrasp.policies.rl import load_model

    base = dict(TINY, n_steps=32, batch_size=32, eval_episodes=0, tensorboard=False, progress=False)
    plain = train(PolicyTrainConfig(total_timesteps=64, out=str(tmp_path / "a"), **base))
    curve_cfg = dict(base, eval_freq=32, curve_episodes=2, checkpoint_freq=64)
    first = train(PolicyTrainConfig(total_timesteps=64, out=str(tmp_path / "b"), **curve_cfg))
    a = [p.detach().numpy() for p in load_model(plain.model_path).policy.parameters()]
    b = [p.detach().numpy() for p in load_model(first.model_path).policy.parameters()]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-6)
    assert read_curve(first.run_dir)["steps"] == [0, 32, 64]
    before = read_curve(first.run_dir)["success_rate"]
    walls_before = read_curve(first.run_dir)["wall_s"]
    second = train(
        PolicyTrainConfig(total_timesteps=128, resume=True, out=str(tmp_path / "b"), **curve_cfg)
    )
    curve = read_curve(second.run_dir)
    assert curve["steps"] == [0, 32, 64, 96, 128]
    assert curve["success_rate"][:3] == before  # the earlier points are kept, not re-measured
    # The resumed part adds its time to the kept points' (their times unchanged).
    assert curve["wall_s"][:3] == walls_before
    assert all(b >= a for a, b in itertools.pairwise(curve["wall_s"]))
    assert curve["wall_s"][3] > walls_before[2]

    # A curve from before wall_s: its parts' times are unknown, so every later one is too.
    path = second.run_dir / "curve.json"
    old = json.loads(path.read_text())
    del old["wall_s"]
    path.write_text(json.dumps(old))
    third = train(
        PolicyTrainConfig(total_timesteps=160, resume=True, out=str(tmp_path / "b"), **curve_cfg)
    )
    raw = json.loads((third.run_dir / "curve.json").read_text())
    assert raw["steps"][-1] == 160 and raw["wall_s"] == [None] * len(raw["steps"])
    assert "wall_s" not in read_curve(third.run_dir)


def test_curve_points_are_two_or_three_numbers(tmp_path):
    from ambigrasp.policies.callbacks import EvalCurveCallback

    with pytest.raises(ValueError, match=r"\(steps, success_rate\[, wall_s\]\), got \(1,\)"):
        EvalCurveCallback(dict, tmp_path / "c.json", 8, 2, 0, {}, points=[(1,)])
    bad = _curve(tmp_path / "w", 0, [0, 64], [0.0, 0.5])
    data = json.loads((bad / "curve.json").read_text())
    (bad / "curve.json").write_text(json.dumps({**data, "wall_s": [1.0]}))
    with pytest.raises(ValueError, match=r"wall_s must have one entry per step \(2\), got 1"):
        read_curve(bad)


def test_the_rl_curves_script_trains_an_arm_and_gathers(tmp_path):
    script = ROOT / "benchmarks" / "rl_curves.py"
    files = [tmp_path / n for n in ("c.json", "c.csv", "c.png")]
    common = ["--out", str(tmp_path / "runs"), "--json", str(files[0]), "--csv", str(files[1])]
    common += ["--png", str(files[2]), "--quiet"]
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable, str(script), "--arms", "Grasp-v0:ppo:oracle:world", "--seeds", "3",
        "--total-timesteps", "64", "--eval-freq", "64", "--curve-episodes", "2",
        "--set", "n_steps=64", "--set", "n_epochs=1", "--set", "object=box",
        "--set", "checkpoint_freq=0", "--set", "tensorboard=false", *common,
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    payload = _check_curve_files(files[0], [3], total=64, freq=64)
    files[0].unlink()
    r = subprocess.run(
        [sys.executable, str(script), "--gather-only", *common],
        capture_output=True, text=True, timeout=300, cwd=ROOT, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(files[0].read_text()) == payload
    # Without --json/--csv/--png the figures go under --out, never over the committed ones.
    committed = [ROOT / "benchmarks" / "results" / f"rl_curves.{e}" for e in ("json", "csv")]
    stamps = [(f.read_bytes(), f.stat().st_mtime_ns) for f in committed]
    r = subprocess.run(
        [sys.executable, str(script), "--gather-only", "--out", str(tmp_path / "runs")],
        capture_output=True, text=True, timeout=300, cwd=ROOT, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((tmp_path / "runs" / "curves.json").read_text()) == payload
    assert (tmp_path / "runs" / "curves.csv").read_text() == files[1].read_text()
    assert (tmp_path / "runs" / "curves.png").stat().st_size > 0
    assert [(f.read_bytes(), f.stat().st_mtime_ns) for f in committed] == stamps
    # A finished seed is skipped; a later call with more seeds trains only the new ones.
    seed3 = tmp_path / "runs" / "Grasp-v0__oracle__world__ppo" / "seed_3" / "curve.json"
    before = seed3.read_bytes(), seed3.stat().st_mtime_ns
    r = subprocess.run(
        [c if c != "3" else "3,4" for c in cmd], capture_output=True, text=True, timeout=300,
        cwd=ROOT, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "seeds [4], 64 steps" in r.stdout
    assert (seed3.read_bytes(), seed3.stat().st_mtime_ns) == before
    _check_curve_files(files[0], [3, 4], total=64, freq=64)
    # The arm's summary and curves keep the earlier call's seed beside the new one.
    arm = tmp_path / "runs" / "Grasp-v0__oracle__world__ppo"
    summary = json.loads((arm / "seeds.json").read_text())
    assert summary["seeds"] == [3, 4] and [r["seed"] for r in summary["runs"]] == [3, 4]
    assert sorted(r["seed"] for r in json.loads((arm / "rl_curves.json").read_text())["runs"]) == [
        3,
        4,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert r.returncode == 0 and "seeds [3] done, skipped" in r.stdout, r.stdout[-2000:]
    bad = subprocess.run(
        [sys.executable, str(script), "--arms", "Grasp-v0:ppo", *common],
        capture_output=True, text=True, timeout=300, cwd=ROOT, env=env,
    )  # fmt: skip
    assert bad.returncode == 2 and "an arm is ENV:ALGO:PERCEPTION:FRAME" in bad.stderr


def test_earlier_seeds_join_the_summary_only_with_the_same_settings(tmp_path):
    """The seeds a previous train_seeds call left in the folder are kept when its settings
    match (how it reported aside), and left out when another sweep wrote them or their model
    is gone."""
    import dataclasses

    from ambigrasp.policies.train import _earlier_seed_runs, _summary_config

    cfg = PolicyTrainConfig(out=str(tmp_path), total_timesteps=64, **TINY)
    model = tmp_path / "seed_1" / "final_model.zip"
    model.parent.mkdir()
    model.write_bytes(b"zip")
    run = {
        "seed": 1, "run_dir": str(model.parent), "model_path": str(model), "timesteps": 64,
        "train_seconds": 1.5, "evaluation": None,
    }  # fmt: skip
    gone = {**run, "seed": 2, "model_path": str(tmp_path / "seed_2" / "final_model.zip")}

    def write(config: dict) -> None:
        doc = {"config": {**config, "progress": True, "json": None}, "runs": [run, gone]}
        (tmp_path / "seeds.json").write_text(json.dumps(doc))

    assert _earlier_seed_runs(tmp_path, cfg, exclude=[0]) == []  # no summary yet
    write(_summary_config(cfg))
    (earlier,) = _earlier_seed_runs(tmp_path, cfg, exclude=[0])
    assert earlier[0] == 1 and earlier[1].model_path == model and earlier[1].timesteps == 64
    assert _earlier_seed_runs(tmp_path, cfg, exclude=[1]) == []  # retrained in this call
    other = dataclasses.replace(cfg, total_timesteps=128)
    assert _earlier_seed_runs(tmp_path, other, exclude=[0]) == []
    (tmp_path / "seeds.json").write_text("{not json")
    assert _earlier_seed_runs(tmp_path, cfg, exclude=[0]) == []


def test_the_scripts_set_refuses_fields_it_sets_and_keeps_text_fields_text():
    from bench_helpers import load_benchmark

    rl_curves = load_benchmark("rl_curves")
    with pytest.raises(ValueError, match="env is set by --arms"):
        rl_curves.parse_set(["env=ambigrasp/Lift-v0"])
    got = rl_curves.parse_set(["net_arch=256", "checkpoint_freq=5000", "resume=true"])
    assert got == {"net_arch": "256", "checkpoint_freq": 5000, "resume": True}
    assert rl_curves.main(["--seeds", "0,x", "--out", "unused"]) == 2
