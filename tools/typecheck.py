"""mypy on the package as users import it: ``python tools/typecheck.py [MYPY_ARGS...]``.

The repository keeps the subpackages in top-level folders (``envs/``, ``perception/``,
``policies/``, ``assets/``) that setuptools maps into ``ambigrasp`` (``package-dir`` in
pyproject.toml). mypy knows nothing of that mapping: pointed at the folders, it takes each for
a top-level package of its own, and every ``ambigrasp.envs`` / ``ambigrasp.perception`` /
``ambigrasp.policies`` import between them resolves to ``Any``. So this script builds, in a
temporary directory, the tree that the installed package has, out of symlinks to the
repository's files (derived from pyproject.toml's ``packages`` and ``package-dir``), runs
``python -m mypy -p ambigrasp`` there with the repository's ``[tool.mypy]`` configuration and
cache, and reports the errors under the repository's own paths (``envs/base.py:12: ...``).

Exit status: mypy's (0: no error). Extra arguments go to mypy unchanged.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "ambigrasp"

# Not source: never linked into the tree.
_SKIP = {"__pycache__", ".mypy_cache"}


def package_dirs(root: Path = ROOT) -> dict[str, Path]:
    """Dotted package name -> the folder that holds it, from pyproject.toml's
    ``[tool.setuptools]`` ``packages`` and ``package-dir`` (a package without an entry lives
    where its dotted name says, below its parent's folder)."""
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping: dict[str, str] = cfg.get("package-dir", {})
    out: dict[str, Path] = {}
    for name in sorted(cfg["packages"], key=lambda n: n.count(".")):
        if name in mapping:
            out[name] = root / mapping[name]
        elif "." in name:
            parent, leaf = name.rsplit(".", 1)
            out[name] = out[parent] / leaf
        else:
            out[name] = root / name
    for name, folder in out.items():
        if not (folder / "__init__.py").is_file():
            raise ValueError(f"package {name!r} maps to {folder}, which has no __init__.py")
    return out


def build_tree(dest: Path, root: Path = ROOT) -> dict[Path, Path]:
    """Lay the installed package's tree out under ``dest`` as symlinks into ``root``.

    A package whose subpackages all live inside its own folder is one symlink to that folder;
    a package with subpackages mapped from elsewhere (``ambigrasp``) becomes a real folder of
    symlinks to its entries, with each mapped subpackage linked in beside them.

    Returns ``{tree prefix: repository folder}`` for every package, to map reported paths back.
    """
    dirs = package_dirs(root)
    prefixes: dict[Path, Path] = {}
    for name, folder in dirs.items():
        target = dest.joinpath(*name.split("."))
        prefixes[target] = folder
        subs = {
            n.rsplit(".", 1)[1]: d
            for n, d in dirs.items()
            if "." in n and n.rsplit(".", 1)[0] == name
        }
        if all(d == folder / leaf for leaf, d in subs.items()):
            if not target.exists():  # not already inside a linked parent
                target.parent.mkdir(parents=True, exist_ok=True)
                target.symlink_to(folder, target_is_directory=True)
            continue
        # Each subpackage is linked in by its own turn of the loop (parents come first).
        target.mkdir(parents=True, exist_ok=True)
        for entry in sorted(folder.iterdir()):
            if entry.name not in _SKIP and entry.name not in subs:
                (target / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    return prefixes


def to_repo_paths(text: str, tree: Path, prefixes: dict[Path, Path], root: Path = ROOT) -> str:
    """``text`` with every path inside the tree (as mypy prints them: relative to the tree)
    replaced by the repository path it links to, relative to ``root``."""
    # Longest prefix first: ambigrasp/envs/ before ambigrasp/.
    order = sorted(prefixes, key=lambda p: len(p.parts), reverse=True)
    lines = []
    for line in text.splitlines(keepends=True):
        for prefix in order:
            rel = prefix.relative_to(tree).as_posix() + "/"
            if line.startswith(rel):
                repo = prefixes[prefix].relative_to(root).as_posix()
                line = (f"{repo}/" if repo != "." else "") + line[len(rel) :]
                break
        lines.append(line)
    return "".join(lines)


def run_mypy(
    tree: Path, args: Sequence[str] = (), root: Path = ROOT, timeout_s: float = 900.0
) -> subprocess.CompletedProcess[str]:
    """``python -m mypy -p ambigrasp`` in ``tree`` with the repository's configuration and
    cache (``root/.mypy_cache``: the installed libraries' analysis is reused between runs)."""
    cmd = [
        sys.executable,
        "-m",
        "mypy",
        "--config-file",
        str(root / "pyproject.toml"),
        "--cache-dir",
        str(root / ".mypy_cache"),
        *args,
    ]
    if not any(a in ("-p", "--package", "-m", "--module") for a in args):
        cmd += ["-p", PACKAGE]
    # mypy finds the package through the current directory; MYPYPATH would add the repository's
    # own folders back as top-level packages.
    env = {k: v for k, v in os.environ.items() if k != "MYPYPATH"}
    return subprocess.run(cmd, cwd=tree, capture_output=True, text=True, timeout=timeout_s, env=env)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    with tempfile.TemporaryDirectory(prefix="ambigrasp-typecheck-") as tmp:
        tree = Path(tmp)
        prefixes = build_tree(tree)
        r = run_mypy(tree, args)
    sys.stdout.write(to_repo_paths(r.stdout, tree, prefixes))
    sys.stderr.write(to_repo_paths(r.stderr, tree, prefixes))
    return r.returncode


if __name__ == "__main__":
    sys.exit(main())
