"""benchmarks/lift_her_probe.py: the SAC + HER curve it writes, and its argument checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bench_helpers import load_benchmark


def test_probe_writes_a_curve_on_the_registered_task(tmp_path):
    probe = load_benchmark("lift_her_probe")
    out = tmp_path / "curve.json"
    argv = ["--steps", "1100", "--eval-freq", "550", "--eval-episodes", "2", "--in-hand", "0.5"]
    assert probe.main([*argv, "--goal-low", "0.05", "--normalize", "--json", str(out)]) == 0
    log = json.loads(out.read_text())
    assert log["steps"] == [550, 1100]
    assert log["args"]["in_hand"] == 0.5 and log["args"]["normalize"] is True
    for key in ("success_rate", "in_hand_success_rate", "train_success_window"):
        assert len(log[key]) == 2 and all(0.0 <= v <= 1.0 for v in log[key])
    assert all(v >= 0.0 for v in log["median_lift_cm"] + log["in_hand_lift_cm"])
    assert log["wall_s"][1] > log["wall_s"][0] > 0.0


def test_probe_rejects_a_goal_height_outside_the_task(capsys):
    probe = load_benchmark("lift_her_probe")
    with pytest.raises(SystemExit):
        probe.main(["--goal-low", "0.3", "--json", "unused.json"])
    assert "--goal-low must be in [0, 0.18] m, got 0.3" in capsys.readouterr().err


def test_plot_draws_the_curves_and_needs_some(tmp_path, capsys):
    probe = load_benchmark("lift_her_probe")
    args = {"perception": "oracle", "seed": 0, "in_hand": 0.5, "goal_low": 0.0, "normalize": True}
    paths = []
    for i in range(2):
        p = tmp_path / f"c{i}.json"
        p.write_text(json.dumps({"args": args, "steps": [5000, 10000], "success_rate": [0.0, 0.5]}))
        paths.append(str(p))
    png = tmp_path / "out.png"
    assert probe.main(["--plot", str(png), "--curves", *paths]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    assert probe._label(args) == "oracle, seed 0, in-hand 0.5, goals 0-18 cm, normalised"
    with pytest.raises(SystemExit):
        probe.main(["--plot", str(png)])
    assert "--plot needs --curves" in capsys.readouterr().err


def test_merge_adds_recipe_curves_to_the_learning_curve_file_and_refuses_others(tmp_path, capsys):
    probe = load_benchmark("lift_her_probe")
    target = tmp_path / "rl_curves.json"
    grasp = {"env": "ambigrasp/Grasp-v0", "algo": "ppo", "perception": "multi",
             "action_frame": "object", "seed": 0, "steps": [0, 100], "success_rate": [0.1, 0.9]}  # fmt: skip
    target.write_text(json.dumps({"runs": [grasp]}))
    args = {"perception": "oracle", "seed": 1, **probe.RECIPE}
    curve = tmp_path / "c.json"
    curve.write_text(json.dumps({"args": args, "steps": [5000, 10000], "success_rate": [0, 0.25]}))
    assert probe.main(["--merge-into", str(target), "--curves", str(curve)]) == 0
    runs = json.loads(target.read_text())["runs"]
    assert runs[0] == grasp
    assert runs[1] == {
        "env": "ambigrasp/Lift-v0", "algo": "sac", "perception": "oracle",
        "action_frame": "world", "seed": 1, "steps": [5000, 10000], "success_rate": [0.0, 0.25],
    }  # fmt: skip
    assert (
        "ambigrasp/Lift-v0,sac,oracle,world,1,10000,0.25" in target.with_suffix(".csv").read_text()
    )
    assert target.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    # Merging again replaces the run of that arm and seed.
    curve.write_text(json.dumps({"args": args, "steps": [5000], "success_rate": [0.5]}))
    assert probe.main(["--merge-into", str(target), "--curves", str(curve)]) == 0
    assert json.loads(target.read_text())["runs"][1]["success_rate"] == [0.5]
    other = tmp_path / "o.json"
    other.write_text(
        json.dumps({"args": {**args, "in_hand": 0.0}, "steps": [1], "success_rate": [0]})
    )
    with pytest.raises(SystemExit):
        probe.main(["--merge-into", str(target), "--curves", str(other)])
    assert "not trained with the zoo recipe" in capsys.readouterr().err


def test_merge_takes_train_policy_curves_of_the_recipe_only(tmp_path, capsys):
    probe = load_benchmark("lift_her_probe")
    target = tmp_path / "rl_curves.json"
    run = tmp_path / "seed_2"
    run.mkdir()
    curve = {"env": "ambigrasp/Lift-v0", "algo": "sac", "perception": "oracle",
             "action_frame": "world", "seed": 2, "object": "random", "eval_freq": 5000,
             "steps": [0, 5000], "success_rate": [0.0, 0.3]}  # fmt: skip
    (run / "curve.json").write_text(json.dumps(curve))
    config = {"env": "ambigrasp/Lift-v0", "algo": "sac", **probe.TRAIN_POLICY_RECIPE}
    (run / "config.json").write_text(json.dumps(config))
    assert probe.main(["--merge-into", str(target), "--curves", str(run / "curve.json")]) == 0
    (merged,) = json.loads(target.read_text())["runs"]
    assert merged == {k: curve[k] for k in merged} and merged["seed"] == 2
    assert set(merged) == {"env", "algo", "perception", "action_frame", "seed", "steps",
                           "success_rate"}  # fmt: skip
    (run / "config.json").write_text(json.dumps({**config, "normalize": False}))
    with pytest.raises(SystemExit):
        probe.main(["--merge-into", str(target), "--curves", str(run / "curve.json")])
    assert "differing from the zoo recipe" in capsys.readouterr().err
    (run / "config.json").unlink()
    with pytest.raises(SystemExit):
        probe.main(["--merge-into", str(target), "--curves", str(run / "curve.json")])
    assert "nor a train-policy curve.json with its config.json" in capsys.readouterr().err


def test_buffer_interaction_shares_per_chunk():
    stats = load_benchmark("her_buffer_stats")
    start = np.zeros((10, 3))
    still = [np.zeros((50, 3)) for _ in range(5)]
    pushed = np.zeros((50, 3))
    pushed[20:, 0] = 0.02  # moved 2 cm in x, never lifted
    lifted = np.zeros((50, 3))
    lifted[30:, 2] = 0.05  # lifted 5 cm
    rows = stats.interaction_by_chunk(start, [*still, pushed, lifted, *still[:3]], chunks=2)
    assert rows[0] == {"moved_1cm": 0.0, "lifted_1cm": 0.0, "lifted_3cm": 0.0, "lifted_8cm": 0.0,
                       "max_lift_m": 0.0}  # fmt: skip
    assert rows[1]["moved_1cm"] == 0.2 and rows[1]["lifted_1cm"] == 0.2
    assert rows[1]["lifted_3cm"] == 0.2 and rows[1]["lifted_8cm"] == 0.0
    assert rows[1]["max_lift_m"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="need one start per episode and >= 2 episodes"):
        stats.interaction_by_chunk(start[:1], [pushed], chunks=2)
