"""The ablation runner end to end on a micro preset (oracle only), schema and guards."""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path

import pytest

from ambigrasp.cli import main
from ambigrasp.policies import ablation
from ambigrasp.policies.ablation import AblationConfig, preset_config

ROW_KEYS = {
    "object",
    "perception",
    "action_frame",
    "policy",
    "seed",
    "success_rate",
    "episodes",
    "successes",
    "ci95",
}


def test_micro_ablation_end_to_end(tmp_path):
    out = tmp_path / "abl"
    js = tmp_path / "abl.json"
    rc = main(
        [
            "ablate",
            "--preset",
            "quick",
            "--seed",
            "0",
            "--seeds",
            "1",
            "--perception",
            "oracle",
            "--episodes",
            "2",
            "--ppo-steps",
            "16",
            "--ppo-n-steps",
            "16",
            "--ppo-bc-episodes",
            "4",
            "--json",
            str(js),
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    payload = json.loads(js.read_text())
    rows = payload["results"]
    assert payload["complete"] is True
    assert payload["config"]["ppo_bc_episodes"] == 4
    assert all(set(r) == ROW_KEYS for r in rows)
    cells = {(r["object"], r["action_frame"], r["policy"]) for r in rows}
    assert cells == {
        (o, f, p)
        for o in ("cube", "box")
        for f in ("world", "object")
        for p in ("scripted-naive", "scripted-aware", "ppo")
    }
    for r in rows:
        assert r["episodes"] == 2 and 0.0 <= r["ci95"][0] <= r["success_rate"] <= r["ci95"][1]
    naive_box = [r for r in rows if r["object"] == "box" and r["policy"] == "scripted-naive"]
    assert all(r["success_rate"] == 1.0 for r in naive_box)
    table = (out / "ablation.md").read_text()
    assert "| box | oracle | world |" in table and "scripted-aware" in table
    assert (out / "ablation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --resume keeps every row and runs nothing new.
    before = js.read_text()
    rc = main(
        [
            "ablate",
            "--preset",
            "quick",
            "--seeds",
            "1",
            "--perception",
            "oracle",
            "--episodes",
            "2",
            "--ppo-steps",
            "16",
            "--ppo-n-steps",
            "16",
            "--ppo-bc-episodes",
            "4",
            "--json",
            str(js),
            "--out",
            str(out),
            "--quiet",
            "--resume",
        ]
    )
    assert rc == 0
    assert json.loads(js.read_text())["results"] == json.loads(before)["results"]


def test_resume_keeps_only_rows_of_the_same_settings(capsys):
    from ambigrasp.cli_common import resumable_rows

    cfg = preset_config("quick", seed=0)
    doc = {
        "config": json.loads(json.dumps(dataclasses.asdict(cfg))),
        "results": [{"perception": "oracle"}, {"perception": "single"}, {"perception": "multi"}],
    }
    rows, note = resumable_rows(doc, cfg, "a.json")
    assert rows == doc["results"] and note is None
    # More cells (another seed) keep the rows; other episodes per cell would mix measurements.
    assert resumable_rows(doc, dataclasses.replace(cfg, seeds=(0, 1, 2, 3)), "a.json")[0] == rows
    with pytest.raises(ValueError, match=r"--resume: a.json was run with episodes=.* \(now 3\)"):
        resumable_rows(doc, dataclasses.replace(cfg, episodes=3), "a.json")
    # Another multi checkpoint: its rows run again, the others are kept.
    other = dataclasses.replace(cfg, checkpoints=(("multi", "runs/x/multi"),))
    rows, note = resumable_rows(doc, other, "a.json")
    assert [r["perception"] for r in rows] == ["oracle", "single"]
    assert note is not None and "multi checkpoint differs" in note and "1 rows" in note


def test_missing_estimator_checkpoints_are_reported(monkeypatch, tmp_path, capsys):
    import ambigrasp.envs.estimator_perception as ep

    monkeypatch.setattr(ep, "shipped_checkpoint", lambda kind: None)
    rc = main(["ablate", "--preset", "quick", "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "single:" in err and "multi:" in err and "--perception oracle" in err
    assert not (tmp_path / "ablation.json").exists()


def test_presets_and_validation():
    quick = preset_config("quick", seed=4)
    assert quick.seeds == (4, 5, 6)
    assert {"cube", "box"} <= set(quick.objects)
    full = preset_config("full")
    from ambigrasp.envs.objects import OBJECT_NAMES

    assert set(full.objects) == set(OBJECT_NAMES)
    assert full.ppo_bc_episodes == 800 and quick.ppo_bc_episodes == 16
    with pytest.raises(ValueError, match="ppo_bc_episodes must be an int >= 0, got -1"):
        AblationConfig(preset="quick", objects=("box",), ppo_bc_episodes=-1)
    with pytest.raises(ValueError, match="preset must be one of"):
        preset_config("huge")
    with pytest.raises(ValueError, match="perceptions must be a non-empty subset"):
        AblationConfig(preset="quick", objects=("box",), perceptions=("lidar",))
    with pytest.raises(ValueError, match="episodes must be an int >= 1"):
        AblationConfig(preset="quick", objects=("box",), episodes=0)


def test_episode_seeds_are_shared_by_arms_and_differ_by_seed():
    assert ablation.episode_seeds(0, 3) == ablation.episode_seeds(0, 3)
    assert not set(ablation.episode_seeds(0, 5)) & set(ablation.episode_seeds(1, 5))


def test_parallel_workers_give_the_same_rows(tmp_path):
    cfg = AblationConfig(
        preset="quick",
        objects=("box",),
        perceptions=("oracle",),
        policies=("scripted-naive",),
        seeds=(0, 1),
        episodes=2,
    )
    serial = ablation.run_ablation(cfg, tmp_path / "a", tmp_path / "a.json", progress=False)
    parallel = ablation.run_ablation(
        cfg, tmp_path / "b", tmp_path / "b.json", progress=False, workers=2
    )
    assert serial["results"] == parallel["results"]
    assert len(serial["results"]) == 4  # 2 frames x 2 seeds
    with pytest.raises(ValueError, match="workers must be an int >= 1, got 0"):
        ablation.run_ablation(cfg, tmp_path / "c", tmp_path / "c.json", workers=0)


def _schema(row_type) -> dict:
    return typing.get_type_hints(row_type)


def test_rows_are_their_typed_dicts_in_the_committed_json_order():
    from ambigrasp.policies.active_ablation import ActiveAblationRow, _episodes_row

    assert set(_schema(ablation.AblationRow)) == ROW_KEYS
    row = ablation.make_row("box", "multi", "object", "ppo", 2, 3, 4)
    assert list(row) == list(_schema(ablation.AblationRow))  # the JSON's key order
    assert row["success_rate"] == 0.75 and row["successes"] == 3 and row["episodes"] == 4
    lo, hi = row["ci95"]
    assert isinstance(row["ci95"], list) and 0.0 < lo < 0.75 < hi < 1.0
    eps = [
        {"success": True, "first_view_hides_task": False, "looks": 0, "diverged": False},
        {"success": False, "first_view_hides_task": False, "looks": 2, "diverged": True},
    ]
    active = _episodes_row("cup", "handle", "multi", "nbv", 0, eps)
    assert list(active) == list(_schema(ActiveAblationRow))
    assert active["hidden_episodes"] == 0 and active["hidden_successes"] == 0
    assert active["hidden_success_rate"] is None and active["hidden_mean_looks"] is None
    assert active["shown_success_rate"] == 0.5 and active["mean_looks"] == 1.0
    assert active["looked_share"] == 0.5 and active["diverged"] == 1
    hidden = {"success": True, "first_view_hides_task": True, "looks": 3, "diverged": False}
    active = _episodes_row("cup", "handle", "multi", "nbv", 0, [*eps, hidden])
    assert active["hidden_success_rate"] == 1.0 and active["hidden_mean_looks"] == 3.0
    # The published results have exactly these keys, in this order.
    results = Path(__file__).resolve().parents[2] / "benchmarks" / "results"
    for name, row_type in (
        ("ablation_full.json", ablation.AblationRow),
        ("ablation_active_full.json", ActiveAblationRow),
    ):
        rows = json.loads((results / name).read_text())["results"]
        assert rows and all(list(r) == list(_schema(row_type)) for r in rows), name
