"""Mistakes in the command line's input end in a message that names the bad value and what is
allowed (status 2, no traceback), before any work and without leaving files behind."""

from __future__ import annotations

import json

import pytest

from ambigrasp.cli import main


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    capsys.readouterr()
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    prefixes = (f"ambigrasp {argv[0]}: ", f"{argv[0]}: ")  # the ablations name themselves
    assert err.startswith(prefixes), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["demo", "--seed", "-1"], "'-1'; allowed: an integer >= 0"),
        (["eval-policy", "--episodes", "0"], "'0'; allowed: an integer >= 1"),
        (["eval-estimator", "--num-images", "0"], "'0'; allowed: an integer >= 1"),
        (["eval-estimator", "--threads", "0"], "'0'; allowed: an integer >= 1"),
        (["render-dataset", "--seed", "x"], "'x'; allowed: an integer >= 0"),
        (["eval-estimator", "--score-threshold", "1.5"], "'1.5'; allowed: a number in [0, 1]"),
        (["ablate", "--seeds", "0"], "'0'; allowed: an integer >= 1"),
        (["ablate", "--episodes", "0"], "'0'; allowed: an integer >= 1"),
        (["ablate", "--seed", "-5"], "'-5'; allowed: an integer >= 0"),
        (["ablate-active", "--episodes", "-1"], "'-1'; allowed: an integer >= 1"),
    ],
)
def test_counts_and_seeds_are_checked_by_the_parser(argv, needle, capsys) -> None:
    with pytest.raises(SystemExit):
        main(argv)
    assert needle in capsys.readouterr().err


def test_an_output_below_a_file_is_refused_before_any_work(tmp_path, capsys) -> None:
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    out = tmp_path / "data"
    _fails(
        ["render-dataset", "--num-images", "1", "--out", str(out), "--json", f"{blocker}/x.json"],
        capsys,
        "--json",
        "is a file; allowed: a path in a folder",
    )
    assert not out.exists()  # nothing rendered
    _fails(["demo", "--out", str(blocker)], capsys, f"--out {blocker} is a file")
    _fails(["eval-policy", "--json", str(tmp_path)], capsys, "is a folder; allowed: a file path")


def test_missing_data_and_checkpoints_are_named(tmp_path, capsys) -> None:
    nodata = tmp_path / "nodata"
    _fails(
        ["calibrate-estimator", "--checkpoint", "multi", "--val", str(nodata)],
        capsys,
        f"shard directory {nodata} does not exist",
        "render-dataset",
    )
    _fails(
        [
            "train-pose-stage",
            "--data",
            str(nodata),
            "--val",
            str(nodata),
            "--out",
            str(tmp_path / "r"),
        ],
        capsys,
        "does not exist",
    )
    assert not (tmp_path / "r").exists()  # no empty run folder
    _fails(["eval-estimator", "--checkpoint", str(tmp_path / "none")], capsys, "does not exist")


def test_eval_policy_refuses_what_cannot_apply(capsys) -> None:
    _fails(
        ["eval-policy", "--perception", "oracle", "--checkpoint", "somewhere", "--objects", "cube"],
        capsys,
        "--checkpoint somewhere with --perception oracle",
    )
    _fails(
        [
            "eval-policy",
            "--env",
            "ambigrasp/Lift-v0",
            "--objects",
            "cube",
            "--episodes",
            "1",
            "--quiet",
        ],
        capsys,
        "'detection'",
        "a trained policy",
    )
    _fails(
        ["eval-policy", "--env", "nowhere/Nothing-v0", "--objects", "cube", "--quiet"],
        capsys,
        "nowhere",
    )


def test_train_policy_leaves_no_run_folder_on_a_bad_setting(tmp_path, capsys) -> None:
    out = tmp_path / "policies"
    _fails(
        ["train-policy", "--env", "ambigrasp/Grasp-v0", "--in-hand-start", "0.5",
         "--total-timesteps", "8", "--out", str(out)],
        capsys,
        "in_hand_start",
    )  # fmt: skip
    assert not list(out.rglob("config.json"))
    _fails(
        ["train-policy", "--checkpoint", "x", "--total-timesteps", "8", "--out", str(out)],
        capsys,
        "perception='oracle', which uses none",
    )
    assert not list(out.rglob("config.json"))


def test_ablate_resume_and_checkpoints_are_checked(tmp_path, capsys) -> None:
    listed = tmp_path / "list.json"
    listed.write_text(json.dumps([1, 2]))
    base = ["--objects", "cube", "--episodes", "1", "--out", str(tmp_path / "a")]
    _fails(["ablate", *base, "--resume", "--json", str(listed)], capsys, "holds no ablate results")
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    _fails(["ablate", *base, "--resume", "--json", str(broken)], capsys, "is not JSON")
    plain = tmp_path / "afile"
    plain.write_text("x")
    _fails(
        ["ablate", *base, "--perception", "multi", "--multi-checkpoint", str(plain)],
        capsys,
        f"multi: {plain} (given)",
    )
    assert not (tmp_path / "a").exists()
