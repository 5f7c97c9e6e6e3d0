"""A small typed schema for TOML sections: dataclass fields and constructor arguments as keys.

A section of a scenario file is checked against the fields of a dataclass
(or the annotated arguments of a constructor, for the environment types and
the force sensor): every key must be one of them, every required one must be
there, and every value must be of the kind its annotation names. Errors are
one line, name the section and the key, suggest the nearest valid key and
list the valid ones. A key may also have a :class:`Limit`: the range its
numbers must lie in (a maximum says why it is there and what to change),
checked before anything is built from the value.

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
import functools
import inspect
import math
import reprlib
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
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float (10**400)
        return False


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
    try:
        return _cached_kind(annotation)
    except TypeError as e:  # an unhashable annotation: not cached
        if "unhashable" not in str(e):
            raise
        return _kind_of(annotation)


@functools.lru_cache(maxsize=512)
def _cached_kind(annotation: Any) -> Kind:
    return _kind_of(annotation)


@functools.lru_cache(maxsize=256)
def _type_hints(owner: Any) -> dict[str, Any]:
    """``typing.get_type_hints``, once per class or function (sweeps check many scenarios)."""
    return typing.get_type_hints(owner)


def _kind_of(annotation: Any) -> Kind:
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


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxdict = 3, 6, 4
_SHORT.maxstring, _SHORT.maxlong, _SHORT.maxother = 60, 40, 60


def show(value: Any) -> str:
    """``repr(value)`` cut short for a message: nested lists, long strings, huge ints.

    Always one line (strings are shown escaped) and never deep: reprlib stops
    at three levels, so a list nested 10⁴ deep is shown as ``[[[...]]]``.
    """
    return _SHORT.repr(value)


def number(value: float) -> str:
    """A number for a message: ``64``, ``1e+05``, ``0.001``."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) < 10**15:
        return str(value)
    try:
        return f"{float(value):g}"
    except OverflowError:
        return show(value)


@dataclass(frozen=True)
class Limit:
    """The range a key's numbers must lie in; every number of a list is checked.

    Attributes:
        low: Smallest valid value (None: no minimum).
        high: Largest valid value (None: no maximum).
        low_open: ``low`` itself is refused (``> low``, e.g. a positive step).
        high_open: ``high`` itself is refused (``< high``).
        why: Why the maximum is there, for the message (e.g. "each substep is
            unrolled into the compiled step").
        fix: What to change instead, for the message.
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    why: str = ""
    fix: str = ""

    def text(self) -> str:
        """The range in words: ``"from 1 to 64"``, ``"> 0 and at most 1"``, ``"at most 1e+05"``."""
        low = high = ""
        if self.low is not None:
            low = f"> {number(self.low)}" if self.low_open else f">= {number(self.low)}"
        if self.high is not None:
            high = f"< {number(self.high)}" if self.high_open else f"at most {number(self.high)}"
        if self.low is not None and self.high is not None and not (self.low_open or self.high_open):
            return f"from {number(self.low)} to {number(self.high)}"
        return " and ".join(t for t in (low, high) if t)

    def check(self, where: str, name: str, value: Any) -> None:
        """Raise one line if a number of ``value`` is out of the range (other values pass)."""
        for v in _numbers(value):
            high = self.high
            if high is not None and (v >= high if self.high_open else v > high):
                why = f" ({self.why})" if self.why else ""
                fix = f"; {self.fix}" if self.fix else ""
                raise ConfigError(
                    f"{where} {name} = {number(v)} is above its maximum: it must be "
                    f"{self.text()}{why}{fix}"
                )
            low = self.low
            if low is not None and (v <= low if self.low_open else v < low):
                raise ConfigError(f"{where} {name} must be {self.text()}, got {number(v)}")


def _numbers(value: Any) -> list[float]:
    """The numbers of a scalar, a list or a list of lists (what the kinds here accept).

    Integers of any size count (``10**400`` is compared exactly, never as a float).
    """
    if isinstance(value, list):
        return [v for item in value for v in _numbers(item)]
    is_int = isinstance(value, int) and not isinstance(value, bool)
    return [value] if is_int or _is_number(value) else []


def limit(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    why: str = "",
    fix: str = "",
) -> dict[str, Limit]:
    """Field metadata giving a field its :class:`Limit`: ``field(metadata=limit(1, 64))``."""
    return {"limit": Limit(low, high, low_open, high_open, why, fix)}


@dataclass(frozen=True)
class Key:
    """One key of a section: its kind, default (:data:`REQUIRED` if it must be given) and limit."""

    kind: Kind
    default: Any = REQUIRED
    limit: Limit | None = None


def dataclass_keys(cls: type, limits: Mapping[str, Limit] | None = None) -> dict[str, Key]:
    """The keys of a section held by dataclass ``cls``: its init fields.

    A field's :class:`Limit` comes from its metadata (:func:`limit`), or from ``limits``.
    """
    hints = _type_hints(cls)
    limits = limits or {}
    keys = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        default = f.default
        if default is dataclasses.MISSING:
            default = (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else REQUIRED
            )
        bound = limits.get(f.name, f.metadata.get("limit"))
        keys[f.name] = Key(kind_of(hints[f.name]), default, bound)
    return keys


def signature_keys(
    function: Callable,
    parameters: Mapping[str, inspect.Parameter] | None = None,
    limits: Mapping[str, Limit] | None = None,
) -> dict[str, Key]:
    """The keys of a section made of the annotated arguments of ``function`` (a constructor)."""
    hints = _type_hints(function)
    parameters = parameters if parameters is not None else inspect.signature(function).parameters
    limits = limits or {}
    return {
        name: Key(kind_of(hints[name]), p.default, limits.get(name))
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
        ConfigError: Not a table, an unknown key, a missing key, a value of the
            wrong kind, or a number outside its key's :class:`Limit`.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {show(table)}")
    valid = ", ".join(sorted(keys)) or "none"
    for key in sorted(set(table) - set(keys), key=str):
        near = difflib.get_close_matches(str(key), list(keys), n=1)
        hint = f"did you mean {near[0]!r}? " if near else ""
        of = f" for {what}" if what else ""
        raise ConfigError(f"{where} has an unknown key {show(key)}; {hint}valid keys{of}: {valid}")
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
            raise ConfigError(
                f"{where} {name} must be {_expected(key)}, got {show(value)}{_hint(key, value)}"
            )
        if key.limit is not None:
            key.limit.check(where, name, value)
        values[name] = value
    return values


def _expected(key: Key) -> str:
    """What a key accepts, with its range: ``"an integer (from 1 to 64)"``."""
    bound = key.limit.text() if key.limit is not None else ""
    return f"{key.kind.name} ({bound})" if bound else key.kind.name


def _hint(key: Key, value: Any) -> str:
    """The nearest choice to a wrong value, or how to write a whole number given as a float."""
    if key.kind.choices:
        near = difflib.get_close_matches(
            show(value).strip("'"), [str(c) for c in key.kind.choices], n=1
        )
        return f"; did you mean {near[0]!r}?" if near else ""
    if key.kind.name.startswith(INTEGER.name) and isinstance(value, float):
        if abs(value) < 1e15 and value == int(value):
            return f" (a float: write it as an integer, {int(value)}, with no '.' or exponent)"
    return ""


def suggest(name: str, valid: Sequence[str], kind: str) -> str:
    """``"unknown {kind} 'x'; did you mean 'y'? known: ..."``, for a name not in ``valid``."""
    near = difflib.get_close_matches(name, list(valid), n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return f"unknown {kind} {name!r}; {hint}known: {', '.join(valid)}"
