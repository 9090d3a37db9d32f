"""ambigrasp.fileio: atomic writes leave whole files with the permissions open() would give."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np

from ambigrasp.fileio import write_bytes_atomic, write_json_atomic, write_text_atomic


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_new_files_get_the_umask_mode_and_existing_files_keep_theirs(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    os.umask(umask)
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what open() gives under this umask
    new = tmp_path / "sub" / "new.json"
    write_json_atomic(new, {"a": np.float32(1.5), "b": np.arange(2)})
    assert json.loads(new.read_text()) == {"a": 1.5, "b": [0, 1]}
    assert _mode(new) == _mode(plain) == 0o666 & ~umask
    kept = tmp_path / "kept.txt"
    kept.write_text("old")
    kept.chmod(0o640)
    write_text_atomic(kept, "new")
    assert kept.read_text() == "new" and _mode(kept) == 0o640
    write_bytes_atomic(kept, b"\x00\x01")
    assert kept.read_bytes() == b"\x00\x01" and _mode(kept) == 0o640
    assert not list(tmp_path.rglob("*.tmp"))  # no temporary file left behind
