"""RL Baselines3 Zoo trains on our ids with the shipped hyperparameter files (a client we did
not write: gym.make through --gym-packages, its own VecEnv and Monitor wrappers, our
DeepSets extractor through policy_kwargs)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from importlib.resources import files
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

ZOO = Path(str(files("ambigrasp.assets"))) / "zoo"


@pytest.mark.parametrize(("algo", "steps"), [("ppo", 128), ("sac", 64)])
def test_rl_zoo_trains_and_saves_on_grasp(tmp_path: Path, algo: str, steps: int) -> None:
    cmd = [
        sys.executable, "-m", "rl_zoo3.train",
        "--algo", algo,
        "--gym-packages", "ambigrasp",
        "--env", "ambigrasp/Grasp-v0",
        "--conf-file", str(ZOO / f"{algo}.yml"),
        "-n", str(steps),
        "--hyperparams", "n_steps:128" if algo == "ppo" else "learning_starts:16",
        "--env-kwargs", "perception:'oracle'", "action_frame:'object'", "object:'box'",
        "--eval-freq", "-1",
        "--seed", "0",
        "-f", str(tmp_path / "logs"),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    run = tmp_path / "logs" / algo / "ambigrasp-Grasp-v0_1"
    assert (run / "ambigrasp-Grasp-v0.zip").stat().st_size > 10_000
    # The zoo's Monitor saw one-step episodes with 0/1 rewards, as our env defines them.
    rows = []
    for f in run.glob("*.monitor.csv"):
        with f.open() as fh:
            next(fh)  # the Monitor's JSON header line
            rows += list(csv.DictReader(fh))
    assert len(rows) >= steps - 1
    assert {int(float(r["l"])) for r in rows} == {1}
    assert {float(r["r"]) for r in rows} <= {0.0, 1.0}
