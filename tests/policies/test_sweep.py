"""The sweep executor: in-process, local pool and Ray give the same results in cell order;
the ablation and multi-seed train-policy give the same rows / policies on Ray as locally;
a missing ray is a clear error. The Ray tests share one local instance (2 CPUs)."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ambigrasp.cli import main
from ambigrasp.policies import ablation, sweep
from ambigrasp.policies.ablation import AblationConfig
from ambigrasp.policies.sweep import RayNotInstalledError, run_cells
from ambigrasp.policies.train import TrainConfig, train_seeds


def _square(value: int) -> int:
    return value * value


def _square_after_one(cell: tuple[int, str]) -> int:
    """Cell 0 finishes only once cell 1 has run: any executor running two cells at once
    completes them out of order (each other cell leaves a flag file in the folder)."""
    value, folder = cell
    flags = Path(folder)
    if value == 0:
        deadline = time.monotonic() + 60.0
        while not (flags / "1").exists():
            if time.monotonic() > deadline:
                raise TimeoutError("cell 1 never ran beside cell 0")
            time.sleep(0.01)
    else:
        (flags / str(value)).touch()
    return value * value


def _fail_on_three(value: int) -> int:
    if value == 3:
        raise ValueError(f"cell {value} is bad")
    return value


VALUES = list(range(6))
SQUARES = [v * v for v in VALUES]


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module; run_cells finds it connected and reuses it."""
    ray = pytest.importorskip("ray")
    # Ray pickles this module's functions by reference; its workers have no tests/ on sys.path.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


# ------------------------------------------------------------ the executor
def test_in_process_and_pool_keep_cell_order(tmp_path):
    finished: list[int] = []
    got = run_cells(_square, VALUES, progress=False, on_result=lambda i, _r: finished.append(i))
    assert got == SQUARES and finished == VALUES
    finished.clear()
    cells = [(v, str(tmp_path)) for v in VALUES]
    pooled = run_cells(
        _square_after_one,
        cells,
        workers=2,
        progress=False,
        on_result=lambda i, _r: finished.append(i),
    )
    assert pooled == SQUARES
    # Cell 0 completes only after cell 1 ran beside it (else TimeoutError); the order in which
    # the callbacks then arrive depends on polling and load, so only the set is checked.
    assert sorted(finished) == VALUES


def test_ray_keeps_cell_order_and_matches_local(ray_instance, tmp_path):
    finished: list[int] = []
    cells = [(v, str(tmp_path)) for v in VALUES]
    got = run_cells(
        _square_after_one,
        cells,
        ray="auto",
        progress=False,
        on_result=lambda i, _r: finished.append(i),
    )
    assert got == SQUARES == run_cells(_square, VALUES, progress=False)
    # Cell 0 completes only after cell 1 ran beside it (else TimeoutError); the order in which
    # the callbacks then arrive depends on polling and load, so only the set is checked.
    assert sorted(finished) == VALUES
    assert ray_instance.is_initialized()  # a connection it did not open is left open
    assert run_cells(_square, [], ray="auto", progress=False) == []


def test_ray_cell_errors_reach_the_caller(ray_instance):
    with pytest.raises(ValueError, match="cell 3 is bad"):
        run_cells(_fail_on_three, list(range(6)), ray="auto", progress=False)
    with pytest.raises(ValueError, match="cell 3 is bad"):
        run_cells(_fail_on_three, list(range(6)), progress=False)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(workers=0), "workers must be an int >= 1, got 0"),
        (dict(cpus_per_cell=0), "cpus_per_cell must be an int >= 1, got 0"),
        (dict(ray=""), "ray must be None \\(local\\), 'auto' or a Ray cluster address"),
        (dict(ray="auto", workers=2), "workers=2 sizes the local process pool"),
    ],
)
def test_bad_executor_arguments_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_cells(_square, VALUES, progress=False, **kwargs)


def test_missing_ray_is_a_clear_error(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(RayNotInstalledError, match=r'pip install "ambigrasp\[ray\]"'):
        run_cells(_square, VALUES, ray="auto", progress=False)
    assert issubclass(RayNotInstalledError, ImportError)
    assert sweep.RAY_INSTALL_HINT == 'pip install "ambigrasp[ray]"'
    rc = main(
        [
            "ablate",
            "--perception",
            "oracle",
            "--objects",
            "box",
            "--policies",
            "scripted-naive",
            "--seeds",
            "1",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "abl"),
            "--quiet",
            "--ray",
            "auto",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("ablate: ") and 'pip install "ambigrasp[ray]"' in err
    assert not (tmp_path / "abl" / "ablation.json").exists()


# ---------------------------------------------------------- the ablation
SMALL = AblationConfig(
    preset="quick",
    objects=("box", "cube"),
    perceptions=("oracle",),
    action_frames=("world",),
    policies=("scripted-naive", "scripted-aware"),
    seeds=(0, 1),
    episodes=3,
)


def test_ablation_rows_are_the_same_on_ray(ray_instance, tmp_path):
    local = ablation.run_ablation(SMALL, tmp_path / "a", tmp_path / "a.json", progress=False)
    on_ray = ablation.run_ablation(
        SMALL, tmp_path / "b", tmp_path / "b.json", progress=False, ray="auto"
    )
    assert len(local["results"]) == 2 * 2 * 2  # objects x policies x seeds, 2 cells
    assert on_ray["results"] == local["results"]
    assert json.loads((tmp_path / "b.json").read_text())["results"] == local["results"]
    assert (tmp_path / "b" / "ablation.md").read_text() == (
        tmp_path / "a" / "ablation.md"
    ).read_text()
    assert {(r["object"], r["seed"]) for r in on_ray["results"]} == {
        (o, s) for o in SMALL.objects for s in SMALL.seeds
    }


def test_ablate_cli_takes_ray(ray_instance, tmp_path):
    out = tmp_path / "abl"
    rc = main(
        [
            "ablate",
            "--perception",
            "oracle",
            "--objects",
            "box",
            "--action-frames",
            "world",
            "--policies",
            "scripted-naive",
            "--seeds",
            "1",
            "--episodes",
            "2",
            "--out",
            str(out),
            "--quiet",
            "--ray",
            "auto",
        ]
    )
    assert rc == 0
    rows = json.loads((out / "ablation.json").read_text())["results"]
    assert [(r["object"], r["policy"], r["seed"], r["episodes"]) for r in rows] == [
        ("box", "scripted-naive", 0, 2)
    ]
    assert rows[0]["success_rate"] == 1.0  # the naive planner lifts the box under oracle


# ------------------------------------------------------ multi-seed training
def _tiny(tmp_path, name: str) -> TrainConfig:
    return TrainConfig(
        object="box",
        total_timesteps=16,
        n_steps=16,
        batch_size=16,
        n_epochs=1,
        checkpoint_freq=0,
        eval_episodes=2,
        tensorboard=False,
        progress=False,
        out=str(tmp_path / name),
    )


def _policy_parameters(model_path) -> list[np.ndarray]:
    from ambigrasp.policies.rl import load_model

    model = load_model(model_path)
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


def test_train_seeds_on_ray_match_the_local_runs(ray_instance, tmp_path):
    local, local_summary = train_seeds(_tiny(tmp_path, "local"), [0, 1])
    remote, remote_summary = train_seeds(_tiny(tmp_path, "ray"), [0, 1], ray="auto")
    assert [r.run_dir.name for r in local] == ["seed_0", "seed_1"]
    assert [r.run_dir for r in remote] == [tmp_path / "ray" / "seed_0", tmp_path / "ray" / "seed_1"]
    for a, b in zip(local, remote, strict=True):
        assert a.timesteps == b.timesteps == 16
        pa, pb = _policy_parameters(a.model_path), _policy_parameters(b.model_path)
        assert all(np.allclose(x, y, rtol=0, atol=1e-6) for x, y in zip(pa, pb, strict=True))
        assert a.evaluation["per_object"] == b.evaluation["per_object"]
        assert a.evaluation["train_seed"] == int(a.run_dir.name.removeprefix("seed_"))
    # Different seeds trained different policies (the cell carries its seed).
    p0, p1 = _policy_parameters(local[0].model_path), _policy_parameters(local[1].model_path)
    assert not all(np.allclose(x, y) for x, y in zip(p0, p1, strict=True))
    assert local_summary["per_object"] == remote_summary["per_object"]
    assert local_summary["per_object"]["box"]["episodes"] == 4


def test_train_policy_cli_seeds(tmp_path, capsys):
    out = tmp_path / "runs"
    summary_path = tmp_path / "summary.json"
    argv = [
        "train-policy",
        "--object",
        "box",
        "--total-timesteps",
        "16",
        "--n-steps",
        "16",
        "--batch-size",
        "16",
        "--n-epochs",
        "1",
        "--checkpoint-freq",
        "0",
        "--eval-episodes",
        "1",
        "--no-tensorboard",
        "--no-progress",
        "--out",
        str(out),
        "--json",
        str(summary_path),
    ]
    assert main([*argv, "--seeds", "3,5"]) == 0
    for seed in (3, 5):
        run = out / f"seed_{seed}"
        assert (run / "final_model.zip").is_file()
        assert json.loads((run / "config.json").read_text())["seed"] == seed
        assert json.loads((run / "eval.json").read_text())["train_seed"] == seed
    summary = json.loads((out / "seeds.json").read_text())
    assert summary == json.loads(summary_path.read_text())
    assert summary["seeds"] == [3, 5] and [r["seed"] for r in summary["runs"]] == [3, 5]
    assert summary["per_object"]["box"]["episodes"] == 2
    assert "pooled over seeds [3, 5]" in capsys.readouterr().out

    assert main([*argv, "--ray", "auto"]) == 2
    assert "--ray and --workers run several seeds" in capsys.readouterr().err
    assert main([*argv, "--seeds", "1,2", "--seed", "4"]) == 2
    assert "replaces --seed" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*argv, "--seeds", "a,b"])
    assert "not a comma-separated list of integer seeds" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("seeds", "kwargs", "match"),
    [
        ([], {}, r"seeds must be a non-empty list of ints, got \[\]"),
        ([1, 1], {}, r"seeds must be distinct .* got \[1\] twice"),
        ([0, 1], dict(run_name="mine"), "run_name names one run, got 'mine'"),
    ],
)
def test_train_seeds_validates(tmp_path, seeds, kwargs, match):
    cfg = _tiny(tmp_path, "x")
    with pytest.raises(ValueError, match=match):
        train_seeds(dataclasses.replace(cfg, **kwargs), seeds)
    assert not (tmp_path / "x").exists()
