"""Gains and weights given as a scalar, a diagonal or a matrix, and the types that name them.

Scenario files and the library accept a gain of an ``m``-dimensional task as
a scalar (``s I``), a diagonal (``(m,)``) or a full ``(m, m)`` matrix; these
helpers turn any of them into the matrix and refuse what does not fit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import InputError

Point = Sequence[float]
"""A position or direction: a list of finite numbers, e.g. ``[0.05, 0.0]`` [m]."""

Vector = float | Sequence[float]
"""A scalar (the same on every axis) or one number per axis."""

Matrix = float | Sequence[float] | Sequence[Sequence[float]]
"""A scalar (``s I``), a diagonal, or a square matrix as a list of rows."""


def as_matrix(value: float | np.ndarray | Matrix, dim: int, name: str) -> np.ndarray:
    """A scalar, a diagonal (dim,) or a (dim, dim) matrix as a (dim, dim) matrix."""
    array = np.asarray(value, dtype=float)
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
