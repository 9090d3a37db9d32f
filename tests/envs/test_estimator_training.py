"""train-estimator: the CLI end to end (smoke preset); the threshold calibration's unit tests
are tests/perception/test_calibration.py."""

from __future__ import annotations

import json

import pytest

from ambigrasp.cli import main
from ambigrasp.perception.checkpoint import load_estimator


def test_train_estimator_cli_smoke(tmp_path, capsys):
    out = tmp_path / "run"
    export = tmp_path / "exported" / "multi"
    rc = main(
        [
            "train-estimator", "--preset", "smoke", "--hypotheses", "4", "--out", str(out),
            "--pose-hidden", "8", "--export", str(export), "--on-the-fly-images", "64", "--quiet",
            "--json", str(tmp_path / "result.json"),
        ]
    )  # fmt: skip
    assert rc == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["step"] == 20 and not result["interrupted"]
    est = load_estimator(export)
    assert est.num_hypotheses == 4 and est.config.pose_hidden == (8,)
    doc = json.loads(export.with_suffix(".json").read_text())
    assert doc["metrics"]["ambiguity_threshold"] == est.config.ambiguity_threshold
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert {x["kind"] for x in lines} == {"train", "val"}
    assert doc["metrics"]["cluster_unambiguous"] == est.config.cluster_unambiguous

    # calibrate-estimator re-runs the calibration in place: same weights, config and metrics
    # updated, the command recorded.
    from ambigrasp.envs.dataset import DatasetConfig, render_dataset

    val = tmp_path / "val"
    render_dataset(val, "val", 6, 0, DatasetConfig(ground_truth=True), progress=False)
    weights = export.with_suffix(".safetensors").read_bytes()
    rc = main(
        [
            "calibrate-estimator", "--checkpoint", str(export), "--val", str(val),
            "--images", "6", "--json", str(tmp_path / "calib.json"),
        ]
    )  # fmt: skip
    assert rc == 0
    figures = json.loads((tmp_path / "calib.json").read_text())
    assert export.with_suffix(".safetensors").read_bytes() == weights
    again = load_estimator(export)
    assert again.config.ambiguity_threshold == figures["ambiguity_threshold"]
    assert again.config.cluster_unambiguous == figures["cluster_unambiguous"]
    meta = json.loads(export.with_suffix(".json").read_text())
    assert (
        meta["metrics"]["ambiguity_calibration_objects"] == figures["ambiguity_calibration_objects"]
    )
    assert meta["command"] == doc["command"]
    # --ambiguity-test render needs detections to compare modes; 20 smoke steps give none, so
    # it stops with an error naming why and leaves the checkpoint as it was.
    before = export.with_suffix(".json").read_bytes()
    capsys.readouterr()
    status = main(
        [
            "calibrate-estimator", "--checkpoint", str(export), "--val", str(val),
            "--images", "6", "--ambiguity-test", "render", "--views", "1",
        ]
    )  # fmt: skip
    assert status == 2
    assert "no validation view had a detection" in capsys.readouterr().err
    assert export.with_suffix(".json").read_bytes() == before
    with pytest.raises(SystemExit):
        main(
            ["calibrate-estimator", "--checkpoint", str(export), "--val", str(val), "--images", "0"]
        )
    assert "'0'; allowed: an integer >= 1" in capsys.readouterr().err


def test_train_estimator_rejects_a_bad_pose_hidden(capsys):
    with pytest.raises(SystemExit):
        main(["train-estimator", "--preset", "smoke", "--pose-hidden", "64,x"])
    assert "'64,x' is not a comma-separated list of integers" in capsys.readouterr().err
