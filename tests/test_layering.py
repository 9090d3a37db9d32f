"""The layering of DESIGN.md, checked on every import statement (module level and inside
functions): perception is numpy/torch/scikit-learn only; envs never import SB3 or policies;
no library module imports the CLI (ambigrasp.cli and its ambigrasp.cli_* subject modules)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FORBIDDEN: dict[str, tuple[str, ...]] = {
    "perception": (
        "mujoco",
        "gymnasium",
        "stable_baselines3",
        "sb3_contrib",
        "ambigrasp.envs",
        "ambigrasp.policies",
        "ambigrasp.cli",
    ),
    "envs": ("stable_baselines3", "sb3_contrib", "ambigrasp.policies", "ambigrasp.cli"),
    "policies": ("ambigrasp.cli",),
    "ambigrasp": ("ambigrasp.cli",),
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every absolute import in ``path``."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            if node.module == "ambigrasp":
                out += [(node.lineno, f"ambigrasp.{a.name}") for a in node.names]
    return out


def is_banned(mod: str, banned: str) -> bool:
    """``mod`` is ``banned`` or inside it; banning ``ambigrasp.cli`` also bans the CLI's
    subject modules ``ambigrasp.cli_*``."""
    if mod == banned or mod.startswith(banned + "."):
        return True
    return banned == "ambigrasp.cli" and mod.startswith("ambigrasp.cli_")


def is_cli_file(folder: str, f: Path) -> bool:
    """The command line's own modules (cli.py, cli_*.py), which may import one another."""
    return folder == "ambigrasp" and (f.name == "cli.py" or f.name.startswith("cli_"))


def violations(folder: str) -> list[str]:
    bad = []
    for f in sorted((ROOT / folder).glob("*.py")):
        if is_cli_file(folder, f):
            continue
        for line, mod in imported_modules(f):
            for banned in FORBIDDEN[folder]:
                if is_banned(mod, banned):
                    bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    return bad


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_layering(folder: str) -> None:
    assert violations(folder) == []


def test_the_checker_sees_function_level_imports(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from ambigrasp.cli import main\n    import mujoco.viewer\n")
    assert imported_modules(f) == [(2, "ambigrasp.cli"), (3, "mujoco.viewer")]


@pytest.mark.parametrize(
    ("mod", "banned"),
    [
        ("ambigrasp.cli", True),
        ("ambigrasp.cli_estimator", True),
        ("ambigrasp.cli_common", True),
        ("ambigrasp.cli.sub", True),
        ("ambigrasp.client", False),
        ("ambigrasp.fileio", False),
    ],
)
def test_the_cli_rule_covers_the_subject_modules(mod: str, banned: bool) -> None:
    assert is_banned(mod, "ambigrasp.cli") is banned
