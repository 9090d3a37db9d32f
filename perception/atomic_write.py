"""Atomic file writes: the one implementation behind every file the package writes.

The file is written to a temporary file beside the target and renamed into place, so a reader
never sees half a file and an interrupted write leaves the old one. With ``durable=True`` (the
default here: exported estimators, training checkpoints, dataset shards and their
``meta.json``, the files a long run resumes from) it is flushed and fsynced before the rename,
so a crash leaves the old file or the new one. The file gets the permissions ``open(path,
"w")`` would give it: an existing file's mode is kept, a new one gets ``0o666`` less the umask
(``mkstemp`` alone would leave it readable by its owner only). ``ambigrasp.fileio`` (reports:
JSON, text, PNG) writes through it without the fsync.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_bytes"]


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _process_umask()  # read once, at import: os.umask can only be read by setting it


def atomic_write(
    path: str | os.PathLike[str],
    write: Callable[[BinaryIO], object],
    *,
    durable: bool = True,
    parents: bool = False,
) -> None:
    """Write ``path`` through ``write(file)`` (a binary file object) to a temporary file in its
    folder, then ``os.replace`` it into place; ``durable``: fsync before the rename;
    ``parents``: create missing parent folders (else the folder must exist)."""
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode = path.stat().st_mode & 0o7777
    except FileNotFoundError:
        mode = 0o666 & ~_UMASK
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            os.fchmod(f.fileno(), mode)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(
    path: str | os.PathLike[str], data: bytes, *, durable: bool = True, parents: bool = False
) -> None:
    """Write ``data`` to ``path`` as :func:`atomic_write` does."""
    atomic_write(path, lambda f: f.write(data), durable=durable, parents=parents)
