"""The layering of DESIGN.md, checked on every import statement (module level and inside
functions) and every ``importlib.import_module("...")`` of a literal name: perception is
numpy/torch/scikit-learn only (and never imports the asset build tool); envs never import SB3 or
policies; the asset build tool (assets/) may use envs but no policy; no library module imports
the CLI (ambigrasp.cli and its ambigrasp.cli_* subject modules)."""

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
        "ambigrasp.assets.build_objects",
    ),
    "envs": ("stable_baselines3", "sb3_contrib", "ambigrasp.policies", "ambigrasp.cli"),
    "policies": ("ambigrasp.cli",),
    "ambigrasp": ("ambigrasp.cli",),
    "assets": ("stable_baselines3", "sb3_contrib", "ambigrasp.policies", "ambigrasp.cli"),
}

# Deprecated old spellings that forward to a module the layering forbids, read lazily (module
# __getattr__, at attribute access, never at import): (file, module). Each goes with its alias.
DEPRECATED_FORWARDS: frozenset[tuple[str, str]] = frozenset(
    {("envs/lift.py", "ambigrasp.policies.scripted")}  # scripted_lift_action, moved to policies
)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every absolute import in ``path``; ``from ambigrasp.x import y``
    also counts as ``ambigrasp.x.y`` (``y`` may be a module), and
    ``importlib.import_module("m")`` with a literal name as ``m``."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            if node.module.split(".")[0] == "ambigrasp":
                out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and _is_import_module(node.func) and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append((node.lineno, arg.value))
    return out


def _is_import_module(func: ast.expr) -> bool:
    if isinstance(func, ast.Attribute):
        return func.attr == "import_module"
    return isinstance(func, ast.Name) and func.id == "import_module"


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
        rel = f.relative_to(ROOT).as_posix()
        for line, mod in imported_modules(f):
            if (rel, mod) in DEPRECATED_FORWARDS:
                continue
            for banned in FORBIDDEN[folder]:
                if is_banned(mod, banned):
                    bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    return bad


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_layering(folder: str) -> None:
    assert violations(folder) == []


def test_the_checker_sees_function_level_imports(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text(
        "import importlib\n"
        "def g():\n"
        "    from ambigrasp.cli import main\n"
        "    import mujoco.viewer\n"
        "    from ambigrasp.assets import build_objects\n"
        "    importlib.import_module('ambigrasp.policies.scripted')\n"
    )
    assert sorted(imported_modules(f)) == [
        (1, "importlib"),
        (3, "ambigrasp.cli"),
        (3, "ambigrasp.cli.main"),
        (4, "mujoco.viewer"),
        (5, "ambigrasp.assets"),
        (5, "ambigrasp.assets.build_objects"),
        (6, "ambigrasp.policies.scripted"),
    ]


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


def test_every_deprecated_forward_is_still_there() -> None:
    # An allowance outlives its alias only by mistake: each must name a forward that exists.
    for rel, mod in DEPRECATED_FORWARDS:
        assert mod in {m for _, m in imported_modules(ROOT / rel)}, (rel, mod)
