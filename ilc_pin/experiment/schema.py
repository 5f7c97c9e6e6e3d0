"""A small typed schema for TOML sections: dataclass fields and constructor arguments as keys.

A section of a scenario file is checked against the fields of a dataclass
(or the annotated arguments of a constructor, for the environment types and
the force sensor): every key must be one of them, every required one must be
there, and every value must be of the kind its annotation names. Errors are
one line, name the section and the key, suggest the nearest valid key and
list the valid ones.

Why not pydantic, msgspec or cattrs: their errors are multi-line or do not
list the valid keys, so each would need rewriting into our one-line form;
the sections here hold flat scalars, lists and small matrices, whose kinds
take a hundred lines to check; and a dependency would sit below the whole
package for that. Kinds come from the annotations in
:mod:`ilc_pin.arrays` (``Point``, ``Vector``, ``Matrix``), ``Literal`` for
choices and the builtins.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..errors import ConfigError

REQUIRED = inspect.Parameter.empty
"""The default of a key that must be given."""


@dataclass(frozen=True)
class Kind:
    """What values a key accepts.

    Attributes:
        name: The description in messages, e.g. ``"a list of finite numbers"``.
        check: True for an accepted value.
    """

    name: str
    check: Callable[[Any], bool]
    choices: tuple = ()


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_point(value: Any) -> bool:
    return isinstance(value, list) and len(value) > 0 and all(_is_number(v) for v in value)


def _is_square(value: Any) -> bool:
    return (
        isinstance(value, list)
        and len(value) > 0
        and all(
            isinstance(r, list) and len(r) == len(value) and all(map(_is_number, r)) for r in value
        )
    )


TEXT = Kind("a string", lambda v: isinstance(v, str))
TEXT_LIST = Kind(
    "a list of strings", lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)
)
BOOL = Kind("true or false", lambda v: isinstance(v, bool))
INTEGER = Kind("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool))
NUMBER = Kind("a finite number", _is_number)
POINT = Kind("a list of finite numbers", _is_point)
VECTOR = Kind(
    "a finite number or a list of finite numbers", lambda v: _is_number(v) or _is_point(v)
)
MATRIX = Kind(
    "a finite number, a list of them (a diagonal) or a square list of lists",
    lambda v: _is_number(v) or _is_point(v) or _is_square(v),
)


SQUARE = Kind("a square list of lists of finite numbers", _is_square)
_COMBINED = {
    frozenset({NUMBER.name, POINT.name}): VECTOR,
    frozenset({NUMBER.name, POINT.name, SQUARE.name}): MATRIX,
}


def kind_of(annotation: Any) -> Kind:
    """The :class:`Kind` an annotation names (``Point``, ``Vector``, ``Matrix``, ``Literal``, ...).

    NumPy arrays in a union are left out: they are what the library accepts
    beside the TOML form.
    """
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Literal:
        return Kind(f"one of {', '.join(repr(a) for a in args)}", lambda v: v in args, args)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in args if a is not type(None) and a is not np.ndarray]
        kinds = [kind_of(a) for a in members]
        kind = kinds[0] if len(kinds) == 1 else _COMBINED.get(frozenset(k.name for k in kinds))
        if kind is None:
            kind = Kind(
                " or ".join(k.name for k in kinds), lambda v: any(k.check(v) for k in kinds)
            )
        if type(None) not in args:
            return kind
        inner = kind
        return Kind(f"{inner.name} (or left out)", lambda v: v is None or inner.check(v))
    simple = {str: TEXT, bool: BOOL, int: INTEGER, float: NUMBER}
    if annotation in simple:
        return simple[annotation]
    if origin in (list, tuple, Sequence):
        inner = kind_of(args[0]) if args else NUMBER
        return {TEXT.name: TEXT_LIST, NUMBER.name: POINT, POINT.name: SQUARE}[inner.name]
    raise TypeError(f"no schema kind for the annotation {annotation!r}")


@dataclass(frozen=True)
class Key:
    """One key of a section: its kind and default (:data:`REQUIRED` if it must be given)."""

    kind: Kind
    default: Any = REQUIRED


def dataclass_keys(cls: type) -> dict[str, Key]:
    """The keys of a section held by dataclass ``cls``: its init fields."""
    hints = typing.get_type_hints(cls)
    keys = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        default = f.default
        if default is dataclasses.MISSING:
            default = (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else REQUIRED
            )
        keys[f.name] = Key(kind_of(hints[f.name]), default)
    return keys


def signature_keys(
    function: Callable, parameters: Mapping[str, inspect.Parameter] | None = None
) -> dict[str, Key]:
    """The keys of a section made of the annotated arguments of ``function`` (a constructor)."""
    hints = typing.get_type_hints(function)
    parameters = parameters if parameters is not None else inspect.signature(function).parameters
    return {
        name: Key(kind_of(hints[name]), p.default)
        for name, p in parameters.items()
        if name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }


def check_table(where: str, table: Any, keys: Mapping[str, Key], what: str = "") -> dict[str, Any]:
    """The values of ``table`` checked against ``keys``; raises one line on the first problem.

    Args:
        where: The section, e.g. ``"[arm]"``.
        table: The section's table as read from TOML.
        keys: Its valid keys.
        what: How to name the section's kind in messages, e.g. ``"a wall"``.

    Returns:
        The given values, and the defaults of the keys not given.

    Raises:
        ConfigError: Not a table, an unknown key, a missing key, or a value of the wrong kind.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {table!r}")
    valid = ", ".join(sorted(keys)) or "none"
    for key in sorted(set(table) - set(keys)):
        near = difflib.get_close_matches(key, list(keys), n=1)
        hint = f"did you mean {near[0]!r}? " if near else ""
        of = f" for {what}" if what else ""
        raise ConfigError(f"{where} has an unknown key {key!r}; {hint}valid keys{of}: {valid}")
    values = {}
    for name, key in keys.items():
        if name not in table:
            if key.default is REQUIRED:
                of = f" for {what}" if what else ""
                raise ConfigError(f"{where} needs {name!r}{of} ({key.kind.name})")
            values[name] = key.default
            continue
        value = table[name]
        if not key.kind.check(value):
            near = difflib.get_close_matches(str(value), [str(c) for c in key.kind.choices], n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ConfigError(f"{where} {name} must be {key.kind.name}, got {value!r}{hint}")
        values[name] = value
    return values


def suggest(name: str, valid: Sequence[str], kind: str) -> str:
    """``"unknown {kind} 'x'; did you mean 'y'? known: ..."``, for a name not in ``valid``."""
    near = difflib.get_close_matches(name, list(valid), n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return f"unknown {kind} {name!r}; {hint}known: {', '.join(valid)}"
