"""ruff (lint + format) and mypy, configured in pyproject.toml, run with the tests."""

from __future__ import annotations

import importlib.util
import io
import re
import shutil
import subprocess
import sys
import tokenize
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


# ------------------------------------------------- every ``type: ignore`` says why (issue 14)
# The folders of the package (pyproject's package-dir) and tools/.
_IGNORE_SCAN_DIRS = ("ambigrasp", "envs", "perception", "policies", "assets", "tools")
_IGNORE_RE = re.compile(r"type:\s*ignore")
# ``# type: ignore[code, code]  # reason``: narrow codes, then a comment that says why (a bare
# lint directive is no reason).
_EXPLAINED_IGNORE_RE = re.compile(
    r"#\s*type:\s*ignore\[[a-z][a-z0-9-]*(?:,\s*[a-z][a-z0-9-]*)*\]\s+#\s*(?P<reason>\S.*)$"
)
_NOT_A_REASON_RE = re.compile(r"^(?:noqa|pragma|type:|fmt:)", re.IGNORECASE)


def unexplained_ignores(source: str) -> list[tuple[int, str]]:
    """``(line, comment)`` of every ``type: ignore`` comment in ``source`` (Python) that has
    no error code in brackets or no ``# reason`` after it. Comments only (tokenize): the
    words inside a string do not count."""
    bad = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type != tokenize.COMMENT or not _IGNORE_RE.search(tok.string):
            continue
        m = _EXPLAINED_IGNORE_RE.search(tok.string)
        if m is None or _NOT_A_REASON_RE.match(m.group("reason")):
            bad.append((tok.start[0], tok.string))
    return bad


def _ignore_scan_files() -> list[Path]:
    return sorted(
        p
        for d in _IGNORE_SCAN_DIRS
        for p in (ROOT / d).rglob("*.py")
        if not {"__pycache__", ".mypy_cache"} & set(p.parts)
    )


def test_unexplained_ignores_catches_bare_and_reasonless():
    """The check fails on a bare ignore, one without a code, one without a reason and one
    whose "reason" is a lint directive; it passes an explained one and the words in a string."""
    cases = {
        "x = f()  # type: ignore\n": 1,
        "x = f()  # type:ignore  # the stubs lack f\n": 1,
        "x = f()  # type: ignore[attr-defined]\n": 1,
        "x = f()  # type: ignore[attr-defined]  #\n": 1,
        "x = f()  # type: ignore[attr-defined]  # noqa: E501\n": 1,
        "x = f()  # type: ignore[]  # the stubs lack f\n": 1,
        "x = f()  # type: ignore[attr-defined]  # mujoco's stubs lack MjData.warning\n": 0,
        "x = f()  # type: ignore[arg-type, misc]  # torch's Dataset has no __len__\n": 0,
        's = "# type: ignore"\n': 0,
        "x = 1  # a plain comment\n": 0,
    }
    for source, expected in cases.items():
        assert len(unexplained_ignores(source)) == expected, source
    two = "a = f()  # type: ignore\nb = g()  # type: ignore[misc]  # why\nc = h()  # type: ignore[misc]\n"
    assert unexplained_ignores(two) == [(1, "# type: ignore"), (3, "# type: ignore[misc]")]


def test_every_type_ignore_has_a_code_and_a_reason():
    """Issue 14: mypy at zero errors "with stubs or narrow ignores that say why". Every
    ``type: ignore`` in the package's folders and tools/ names its error code(s) and says, in
    a comment after it, why it must stay (e.g. which third-party stubs are wrong)."""
    files = _ignore_scan_files()
    assert any(p.relative_to(ROOT).as_posix() == "envs/base.py" for p in files)
    found = 0
    problems = []
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text()
        found += len(_IGNORE_RE.findall(text))
        for lineno, comment in unexplained_ignores(text):
            problems.append(f"{rel}:{lineno}: {comment}")
    assert found > 0, "no type: ignore found: is the scan looking in the right folders?"
    assert not problems, "type: ignore without [code] and '# reason':\n" + "\n".join(problems)
