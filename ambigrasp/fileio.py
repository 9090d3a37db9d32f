"""Atomic file writes shared by the library and the CLI (library code never imports the CLI).

Every file is written to a temporary file in the target folder and renamed into place, so a
reader never sees half a file and an interrupted write leaves the old one
(:mod:`ambigrasp.perception.atomic_write` is the one implementation; these report writers skip
its fsync).
"""

from __future__ import annotations

import json
import os
from typing import Any

from ambigrasp.perception.atomic_write import atomic_write_bytes

__all__ = ["write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename (parents created; the
    permissions ``open()`` would give; no fsync: see
    :func:`ambigrasp.perception.atomic_write.atomic_write`, the one implementation)."""
    atomic_write_bytes(path, data, durable=False, parents=True)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike[str], payload: Any) -> None:
    """Write ``payload`` as indented JSON (numpy arrays and scalars as lists and numbers) to
    ``path`` atomically."""
    write_text_atomic(path, json.dumps(payload, indent=2, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")
