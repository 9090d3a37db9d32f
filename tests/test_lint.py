"""ruff (lint + format) and mypy, configured in pyproject.toml, run with the tests."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TYPECHECK = ROOT / "tools" / "typecheck.py"
RUFF = shutil.which("ruff") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "ruff")


@pytest.mark.skipif(
    not Path(RUFF).exists(), reason="ruff is not installed (pip install -e '.[dev]')"
)
@pytest.mark.parametrize("args", [["check", "."], ["format", "--check", "."]])
def test_ruff(args):
    r = subprocess.run([RUFF, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def _typecheck():
    """tools/typecheck.py as a module (tools/ is no package)."""
    spec = importlib.util.spec_from_file_location("typecheck", TYPECHECK)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_mypy_reports_no_error():
    """mypy (configured in pyproject.toml) on the package as users import it:
    tools/typecheck.py lays out ambigrasp with envs, perception, policies and assets as its
    subpackages (setuptools' package-dir), so imports between them are checked, not Any."""
    pytest.importorskip("mypy", reason="mypy is not installed (pip install -e '.[dev]')")
    r = subprocess.run(
        [sys.executable, str(TYPECHECK)], cwd=ROOT, capture_output=True, text=True, timeout=900
    )
    assert r.returncode == 0, r.stdout[-5000:] + r.stderr[-2000:]
    assert "Success: no issues found" in r.stdout, r.stdout[-2000:]


def test_typecheck_tree_is_the_installed_layout(tmp_path):
    """The tree holds one top-level package, ambigrasp, and each of its subpackages is the
    repository folder that pyproject.toml's package-dir maps it to."""
    tc = _typecheck()
    dirs = tc.package_dirs(ROOT)
    assert set(dirs) == {
        "ambigrasp",
        "ambigrasp.envs",
        "ambigrasp.perception",
        "ambigrasp.policies",
        "ambigrasp.assets",
    }
    assert dirs["ambigrasp.envs"] == ROOT / "envs"
    tc.build_tree(tmp_path, ROOT)
    assert [p.name for p in tmp_path.iterdir()] == ["ambigrasp"]
    for name, folder in dirs.items():
        linked = tmp_path.joinpath(*name.split("."), "__init__.py")
        assert linked.resolve() == (folder / "__init__.py").resolve(), name
    # Every module of the repository's ambigrasp/ is there too.
    for src in (ROOT / "ambigrasp").glob("*.py"):
        assert (tmp_path / "ambigrasp" / src.name).resolve() == src.resolve()


def test_typecheck_sees_types_across_subpackages(tmp_path):
    """A deliberate error that needs ambigrasp.perception's and ambigrasp.envs' types (a probe
    module in the tree, not in the repository) is reported: those imports resolve."""
    pytest.importorskip("mypy", reason="mypy is not installed (pip install -e '.[dev]')")
    tc = _typecheck()
    prefixes = tc.build_tree(tmp_path, ROOT)
    probe = tmp_path / "ambigrasp" / "_typecheck_probe.py"
    probe.write_text(
        "from ambigrasp.envs.base import PerceivedObjectEnv\n"
        "from ambigrasp.perception.poseset import PoseSet\n"
        "\n"
        "\n"
        "def modes(p: PoseSet) -> str:\n"
        "    return p.num_modes\n"
        "\n"
        "\n"
        "def name(env: PerceivedObjectEnv) -> int:\n"
        "    return env.object_name\n"
    )
    r = tc.run_mypy(tmp_path, ["-m", "ambigrasp._typecheck_probe"], ROOT)
    out = tc.to_repo_paths(r.stdout, tmp_path, prefixes, ROOT)
    assert r.returncode == 1, out + r.stderr
    assert (
        'ambigrasp/_typecheck_probe.py:6: error: Incompatible return value type (got "int", '
        'expected "str")' in out
    ), out
    assert (
        "ambigrasp/_typecheck_probe.py:10: error: Incompatible return value type (got "
        '"str | None", expected "int")' in out
    ), out
