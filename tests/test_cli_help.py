"""The ``ambigrasp`` parser: every help text renders, and each subcommand lives in its
subject's module (ambigrasp/cli.py only assembles them)."""

from __future__ import annotations

import argparse

import pytest

from ambigrasp.cli import build_parser

SUBJECT_MODULE = {
    "demo": "ambigrasp.cli_system",
    "bench": "ambigrasp.cli_system",
    "render-dataset": "ambigrasp.cli_estimator",
    "train-estimator": "ambigrasp.cli_estimator",
    "train-pose-stage": "ambigrasp.cli_estimator",
    "calibrate-estimator": "ambigrasp.cli_estimator",
    "eval-estimator": "ambigrasp.cli_estimator",
    "eval-policy": "ambigrasp.cli_policy",
    "export-policy": "ambigrasp.cli_policy",
    "train-policy": "ambigrasp.cli_policy",
    "ablate": "ambigrasp.cli_policy",
    "ablate-active": "ambigrasp.cli_active",
}


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_top_level_help_lists_every_subcommand() -> None:
    text = build_parser().format_help()  # a bare '%' in a subcommand's help= breaks this
    assert text.startswith("usage: ambigrasp")
    for name in SUBJECT_MODULE:
        assert f"    {name}" in text, name


def test_the_subcommands_are_the_documented_set() -> None:
    assert sorted(_subparsers(build_parser())) == sorted(SUBJECT_MODULE)


@pytest.mark.parametrize("name", sorted(SUBJECT_MODULE))
def test_subcommand_help_renders_and_runs_from_its_subject_module(name: str) -> None:
    sub = _subparsers(build_parser())[name]
    assert sub.format_help().startswith(f"usage: ambigrasp {name}")
    assert sub.get_default("func").__module__ == SUBJECT_MODULE[name]
