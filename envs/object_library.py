"""Deprecated alias of :mod:`ambigrasp.assets.build_objects` (the object-library build tool).

The generator moved beside the assets it builds; every name of it is still readable here, the
same object, with a ``DeprecationWarning`` naming the new spelling, and ``python -m
ambigrasp.envs.object_library`` still runs it. The runtime loader stays in
:mod:`ambigrasp.envs.objects`.
"""

from __future__ import annotations

import sys
import warnings

from ambigrasp._deprecation import moved_module
from ambigrasp.assets import build_objects as _build_objects

_WHY = "the object-library build tool moved beside the assets"

__getattr__, __dir__ = moved_module(__name__, _build_objects, _WHY)

if __name__ == "__main__":
    warnings.warn(
        f"python -m ambigrasp.envs.object_library is deprecated: {_WHY}; use python -m "
        "ambigrasp.assets.build_objects",
        DeprecationWarning,
        stacklevel=1,
    )
    sys.exit(_build_objects.main())
