"""Deprecated alias modules: an old module path that forwards every name to where it moved.

An alias module imports the new module and sets
``__getattr__, __dir__ = moved_module(__name__, new_module, why)``: each name read from the
old path is the new module's own object, with a ``DeprecationWarning`` that names the new
spelling (warned on every read, so a test or a user sees it whatever was imported before).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from types import ModuleType
from typing import Any


def moved_module(
    old: str, new: ModuleType, why: str
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for the alias module ``old`` of ``new``.

    Args:
        old: the alias module's name (``__name__``).
        new: the module the names live in now.
        why: what moved, for the warning (e.g. "the bench is a whole-system command").
    """

    def __getattr__(name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        try:
            value = getattr(new, name)
        except AttributeError:
            raise AttributeError(f"module {old!r} has no attribute {name!r}") from None
        warnings.warn(
            f"{old}.{name} is deprecated: {why}; use {new.__name__}.{name}",
            DeprecationWarning,
            stacklevel=2,
        )
        return value

    def __dir__() -> list[str]:
        return sorted(n for n in vars(new) if not n.startswith("__"))

    return __getattr__, __dir__
