"""Deprecated alias of :mod:`ambigrasp.bench` (``ambigrasp bench``, a whole-system command).

Every name is still readable here, the same object, with a ``DeprecationWarning`` naming the
new spelling.
"""

from __future__ import annotations

from ambigrasp import bench as _bench
from ambigrasp._deprecation import moved_module

__getattr__, __dir__ = moved_module(
    __name__, _bench, "the bench is a whole-system command in the top-level package"
)
