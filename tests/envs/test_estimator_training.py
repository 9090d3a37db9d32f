"""train-estimator: threshold calibration and the CLI end to end (smoke preset)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ambigrasp.cli import main
from ambigrasp.envs.estimator_training import calibrate_threshold
from ambigrasp.perception.checkpoint import load_estimator


def test_calibration_separates_the_classes():
    sigma2 = np.array([0.01, 0.02, 0.05, 0.30, 0.40, 0.65])
    labels = np.array([False, False, False, True, True, True])
    t, acc = calibrate_threshold(sigma2, labels)
    assert 0.05 < t < 0.30 and acc == 1.0


def test_calibration_balances_unequal_classes():
    # One ambiguous view among many unambiguous ones must still count half.
    sigma2 = np.array([0.01] * 20 + [0.25, 0.5])
    labels = np.array([False] * 20 + [False, True])
    t, acc = calibrate_threshold(sigma2, labels)
    assert 0.25 <= t < 0.5 and acc == 1.0


def test_calibration_rejects_bad_input():
    with pytest.raises(ValueError, match="equal non-empty 1-D arrays"):
        calibrate_threshold(np.zeros(3), np.zeros(2, bool))


def test_train_estimator_cli_smoke(tmp_path):
    out = tmp_path / "run"
    export = tmp_path / "exported" / "multi"
    rc = main(
        [
            "train-estimator", "--preset", "smoke", "--hypotheses", "4", "--out", str(out),
            "--export", str(export), "--on-the-fly-images", "64", "--quiet",
            "--json", str(tmp_path / "result.json"),
        ]
    )  # fmt: skip
    assert rc == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["step"] == 20 and not result["interrupted"]
    est = load_estimator(export)
    assert est.num_hypotheses == 4
    doc = json.loads(export.with_suffix(".json").read_text())
    assert doc["metrics"]["ambiguity_threshold"] == est.config.ambiguity_threshold
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert {x["kind"] for x in lines} == {"train", "val"}


def test_calibration_ignores_numerical_noise():
    # M = 1: sigma_2 is ~1e-9 whatever the view; no threshold below the floor is chosen.
    t, _ = calibrate_threshold(np.array([1e-9, 2e-9, 3e-9]), np.array([True, False, True]))
    assert t >= 0.05
