"""Packaging and architecture contracts: layout, dependency direction, CLI."""

from __future__ import annotations

import subprocess
import sys

import pytest

import ambigrasp.perception as perception
from ambigrasp.cli import build_parser


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd="/", timeout=120
    )


@pytest.mark.parametrize("name", ["envs", "perception", "policies", "assets"])
def test_no_top_level_subpackage_is_importable(name):
    r = _run(f"import {name}")
    assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr


def test_perception_imports_neither_mujoco_nor_sb3():
    code = (
        "import importlib, pkgutil, sys, ambigrasp.perception as p\n"
        "for m in pkgutil.iter_modules(p.__path__):\n"
        "    importlib.import_module('ambigrasp.perception.' + m.name)\n"
        "bad = [k for k in ('mujoco', 'stable_baselines3') if k in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_every_exported_perception_name_resolves():
    for name in perception.__all__:
        assert getattr(perception, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = perception.nope


def test_every_subcommand_has_help(capsys):
    parser = build_parser()
    subs = parser._subparsers._group_actions[0].choices
    assert {"demo", "render-dataset", "train-estimator", "eval-policy"} <= set(subs)
    for name in subs:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([name, "--help"])
        assert exc.value.code == 0
        assert "usage: ambigrasp " + name in capsys.readouterr().out


def test_bad_objects_argument_lists_allowed():
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval-policy", "--objects", "cube,banana"])
