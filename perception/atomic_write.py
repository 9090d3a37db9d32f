"""Durable atomic writes of perception's files: exported estimators, training checkpoints,
dataset shards and their ``meta.json``.

The file is written to a temporary file beside the target, flushed and fsynced, then renamed
into place: a reader never sees half a file, and an interrupted write or a crash leaves the
old file or the new one. ``ambigrasp.fileio`` is the package's version for reports; it does
not fsync, which these files, the ones a long run resumes from, need.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_bytes"]


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], object]) -> None:
    """Write ``path`` through ``write(file)`` (a binary file object) to a temporary file in its
    folder (which must exist), fsync it, then ``os.replace`` it into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` as :func:`atomic_write` does."""
    atomic_write(path, lambda f: f.write(data))
