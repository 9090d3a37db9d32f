"""Dataclass configs as command-line flags: the one convention of the training entry points.

A run is driven by one frozen dataclass (CleanRL style) and every field is a ``--flag``
(underscores become dashes):

* its help is the field's documentation: its attribute docstring (the string literal right
  after the field, as in :class:`~.train.EstimatorTrainConfig`) or ``metadata["help"]``;
* its choices are the values of its ``Literal`` annotation (a closed set defined once, beside
  its owner), or ``metadata["choices"]`` where the set is not a ``Literal``;
* ``bool`` becomes ``--flag/--no-flag``; ``X | None`` parses as ``X``.

The same closed sets validate the config (:func:`check_choices`), so a flag and a constructor
accept the same values. Standard library only, so that perception, policies and the CLI share
it without layering trouble.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import textwrap
import types
from collections.abc import Iterable, Mapping
from typing import (
    TYPE_CHECKING,
    Any,
    Literal,
    TypeVar,
    Union,
    get_args,
    get_origin,
    get_type_hints,
)

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "add_config_arguments",
    "check_choices",
    "config_from_args",
    "field_choices",
    "field_docs",
]

_C = TypeVar("_C", bound="DataclassInstance")


_DOCS: dict[type, dict[str, str]] = {}
_CHOICES: dict[type, dict[str, tuple[Any, ...]]] = {}


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> its attribute docstring (whitespace collapsed), over ``cls`` and its bases;
    empty where the source cannot be read. Cached per class: do not mutate the result."""
    if cls not in _DOCS:
        _DOCS[cls] = _read_docs(cls)
    return _DOCS[cls]


def _read_docs(cls: type) -> dict[str, str]:
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object:
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        node = ast.parse(source).body[0]
        if not isinstance(node, ast.ClassDef):
            continue
        for stmt, nxt in itertools.pairwise(node.body):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                out[stmt.target.id] = " ".join(nxt.value.value.split())
    return out


def _members(annotation: Any) -> tuple[list[Any], bool]:
    """``(the types of X, optional?)`` of ``X`` or ``X | None``, a union split into its types."""
    if get_origin(annotation) in (Union, types.UnionType):
        args = list(get_args(annotation))
        members = [a for a in args if a is not type(None)]
        return members, len(members) < len(args)
    return [annotation], False


def _literal_values(members: list[Any]) -> tuple[Any, ...] | None:
    """The values of ``Literal`` members (several are joined), or None if any is not one."""
    if not all(get_origin(m) is Literal for m in members):
        return None
    return tuple(v for m in members for v in get_args(m))


def field_choices(cls: type) -> dict[str, tuple[Any, ...]]:
    """Field name -> its allowed values, for the fields with a closed set (a ``Literal``
    annotation, or ``metadata["choices"]``); an optional field also allows None. Cached per
    class: do not mutate the result."""
    if cls in _CHOICES:
        return _CHOICES[cls]
    hints = get_type_hints(cls)
    out: dict[str, tuple[Any, ...]] = {}
    for f in dataclasses.fields(cls):
        members, optional = _members(hints[f.name])
        values = (
            tuple(f.metadata["choices"]) if "choices" in f.metadata else _literal_values(members)
        )
        if values is not None:
            out[f.name] = (*values, None) if optional else values
    _CHOICES[cls] = out
    return out


def check_choices(config: Any) -> None:
    """ValueError naming the field, its value and the allowed ones for the first field of the
    dataclass instance ``config`` outside its closed set (see :func:`field_choices`)."""
    for name, allowed in field_choices(type(config)).items():
        value = getattr(config, name)
        if value not in allowed:
            raise ValueError(f"{name}={value!r}; allowed: {list(allowed)}")


def _flag_type(name: str, members: list[Any]) -> Any:
    """What argparse converts a flag's text with (``bool``: a ``--flag/--no-flag`` pair)."""
    literal = _literal_values(members)
    if literal is not None:
        kinds = {type(v) for v in literal}
        if len(kinds) == 1:
            return kinds.pop()
    elif len(members) == 1 and members[0] in (bool, int, float, str):
        return members[0]
    raise TypeError(f"config field {name!r} has an annotation without a flag type: {members!r}")


def add_config_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    exclude: Iterable[str] = (),
    aliases: Mapping[str, Iterable[str]] | None = None,
    base: Any = None,
    base_label: str = "default",
) -> None:
    """Add one ``--flag`` per field of the dataclass ``cls`` (see the module docstring).

    Args:
        parser: the parser (or argument group) to add to.
        cls: the config dataclass.
        exclude: fields that get no flag (the caller handles them).
        aliases: further option strings per field, e.g. ``{"num_hypotheses": ["--hypotheses"]}``.
        base: None: each flag defaults to its field's default, so the parsed namespace holds
            every field. An instance of ``cls``: flags default to ``argparse.SUPPRESS`` (only
            the given ones reach the namespace, to override a base chosen at parse time, e.g.
            a preset) and the help shows the base's values, labelled ``base_label``.
        base_label: how the help names the values of ``base``.
    """
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    choices = field_choices(cls)
    skip = set(exclude)
    extra = dict(aliases or {})
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        kind = _flag_type(f.name, _members(hints[f.name])[0])
        text = (f.metadata.get("help") or docs.get(f.name, "")).replace("%", "%%")
        if base is not None:
            text += f" ({base_label}: {getattr(base, f.name)})".replace("%", "%%")
        elif kind is not bool:  # BooleanOptionalAction appends its default itself
            text += f" (default: {default})".replace("%", "%%")
        flags = ["--" + f.name.replace("_", "-"), *extra.get(f.name, ())]
        kwargs: dict[str, Any] = {
            "dest": f.name,
            "default": default if base is None else argparse.SUPPRESS,
            "help": text.strip(),
        }
        if kind is bool:
            parser.add_argument(*flags, action=argparse.BooleanOptionalAction, **kwargs)
            continue
        allowed = choices.get(f.name)
        if allowed is not None:
            kwargs["choices"] = [v for v in allowed if v is not None]
        parser.add_argument(*flags, type=kind, **kwargs)


def config_from_args(
    args: argparse.Namespace | Mapping[str, Any], cls: type[_C], base: _C | None = None
) -> _C:
    """The ``cls`` config of parsed flags (:func:`add_config_arguments`): ``cls(**values)``, or
    ``base`` with the given values replaced; validated by the config's ``__post_init__``.
    Entries that are not fields of ``cls`` are ignored."""
    values = vars(args) if isinstance(args, argparse.Namespace) else dict(args)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    given = {k: v for k, v in values.items() if k in names}
    if base is None:
        return cls(**given)
    return dataclasses.replace(base, **given)
