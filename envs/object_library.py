"""Deprecated alias of :mod:`ambigrasp.assets.build_objects` (the object-library build tool).

The generator moved beside the assets it builds; every name of it is still readable here, the
same object, with a ``DeprecationWarning`` naming the new spelling, and ``python -m
ambigrasp.envs.object_library`` still runs it. The runtime loader stays in
:mod:`ambigrasp.envs.objects`.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

from ambigrasp.assets import build_objects as _build_objects

_NEW = "ambigrasp.assets.build_objects"


def _warn(old: str, new: str, stacklevel: int) -> None:
    warnings.warn(
        f"{old} is deprecated: the object-library build tool moved beside the assets; use {new}",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:
        value = getattr(_build_objects, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    _warn(f"ambigrasp.envs.object_library.{name}", f"{_NEW}.{name}", stacklevel=3)
    return value


def __dir__() -> list[str]:
    return sorted(n for n in vars(_build_objects) if not n.startswith("__"))


if __name__ == "__main__":
    _warn("python -m ambigrasp.envs.object_library", f"python -m {_NEW}", stacklevel=2)
    sys.exit(_build_objects.main())
