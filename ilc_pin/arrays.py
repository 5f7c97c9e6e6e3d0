"""Gains and weights given as a scalar, a diagonal or a matrix, and the types that name them.

Scenario files and the library accept a gain of an ``m``-dimensional task as
a scalar (``s I``), a diagonal (``(m,)``) or a full ``(m, m)`` matrix; these
helpers turn any of them into the matrix and refuse what does not fit.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import IlcPinError, InputError

Point = Sequence[float]
"""A position or direction, a list of finite numbers, e.g. ``[0.05, 0.0]`` [m]."""

Vector = float | Sequence[float]
"""A scalar (the same on every axis) or one number per axis."""

Matrix = float | Sequence[float] | Sequence[Sequence[float]]
"""A scalar (``s I``), a diagonal, or a square matrix as a list of rows."""


def as_matrix(value: float | np.ndarray | Matrix, dim: int, name: str) -> np.ndarray:
    """A scalar, a diagonal (dim,) or a (dim, dim) matrix as a (dim, dim) matrix.

    Raises:
        InputError: Not numbers, or another shape.
    """
    array = floats(
        value, f"{name} must be a number, a ({dim},) diagonal or a ({dim}, {dim}) matrix of numbers"
    )
    if array.ndim == 0:
        return float(array) * np.eye(dim)
    if array.shape == (dim,):
        return np.diag(array)
    if array.shape == (dim, dim):
        return array.copy()
    raise InputError(
        f"{name} must be a scalar, a ({dim},) diagonal or a ({dim}, {dim}) matrix; "
        f"got shape {array.shape}"
    )


def positive_definite(value: float | np.ndarray | Matrix, dim: int, name: str) -> np.ndarray:
    """:func:`as_matrix`, refused unless symmetric positive definite."""
    matrix = as_matrix(value, dim, name)
    if not (
        np.all(np.isfinite(matrix))
        and np.allclose(matrix, matrix.T)
        and np.linalg.eigvalsh(matrix)[0] > 0
    ):
        raise InputError(
            f"{name} must be symmetric positive definite (all eigenvalues > 0), got "
            f"{matrix.tolist()}; use a positive scalar or diagonal"
        )
    return matrix


def floats(value: Any, wanted: str, error: type[IlcPinError] = InputError) -> np.ndarray:
    """``value`` as an array of floats, or ``error`` saying ``wanted`` and what was given.

    Raises:
        IlcPinError: ``error("{wanted}; got ...")``, when ``value`` is not numbers.
    """
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{wanted}; got {show(value)}") from None


def show(value: Any, limit: int = 6) -> str:
    """A short description of a value for a message: its numbers, or its type."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        text = repr(value)
        return text if len(text) <= 60 else f"a {type(value).__name__}"
    if array.size > limit:
        return f"shape {array.shape}"
    return str(array.tolist()) if array.ndim else repr(float(array))


def checked_vector(value: Any, size: int, name: str, *, finite: bool = True) -> np.ndarray:
    """``value`` as a float vector of shape ``(size,)``.

    Args:
        value: A sequence of numbers.
        size: The length it must have.
        name: The argument, for the message.
        finite: Refuse NaN and inf.

    Raises:
        InputError: Another shape, something that is not numbers, or (with
            ``finite``) a NaN or inf; naming ``name``, the shape and what it got.
    """
    array = floats(value, f"{name} must be {size} numbers, shape ({size},)")
    if array.shape != (size,):
        raise InputError(
            f"{name} must have shape ({size},); got shape {array.shape}"
            + (f": {show(value)}" if array.size <= 6 else "")
        )
    if finite and not np.all(np.isfinite(array)):
        bad = int(np.flatnonzero(~np.isfinite(array))[0])
        raise InputError(
            f"{name} must be finite, shape ({size},); got {show(array)} "
            f"({array[bad]} at index {bad})"
        )
    return array.copy()


def checked_number(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    integer: bool = False,
    hint: str = "",
) -> float:
    """``value`` as a finite float in ``[low, high]`` (``(low, high]`` with ``low_open``).

    Raises:
        InputError: Not a real number (a bool is none), not finite, not an
            integer when ``integer``, or out of range; naming ``name``.
    """
    kind = "an integer" if integer else "a finite number"
    bounds = []
    if low is not None:
        bounds.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        bounds.append(f"<= {high:g}")
    want = f"{name} must be {kind}" + (f" {' and '.join(bounds)}" if bounds else "")
    want += f" ({hint})" if hint else ""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise InputError(f"{want}; got {show(value)}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{want}; got {show(value)}") from None
    if not math.isfinite(number) or (integer and number != int(number)):
        raise InputError(f"{want}; got {number!r}")
    below = low is not None and (number <= low if low_open else number < low)
    if below or (high is not None and number > high):
        raise InputError(f"{want}; got {number:g}")
    return number


def checked_duration(duration: Any, name: str = "duration") -> float:
    """A trial length [s]: a finite number > 0.

    Raises:
        InputError: Zero, negative, NaN, inf or not a number.
    """
    return checked_number(duration, f"{name} [s]", low=0.0, low_open=True)
