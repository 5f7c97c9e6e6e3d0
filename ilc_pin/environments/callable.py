"""Any user function ``f(x, xdot, t)`` as an environment."""

from __future__ import annotations

import inspect
from collections.abc import Callable

import numpy as np

from ..errors import IlcPinError
from .base import Environment


class CallableEnvironment(Environment):
    """Any user function ``f(x, xdot, t) -> force`` as an environment.

    The function receives the full task vectors and returns a force of the
    task's dimension; it is checked on first use.

    Args:
        function: ``f(x, xdot, t)`` returning an array of the shape of ``x``.
        dim: Task dimension it is meant for.
    """

    def __init__(self, function: Callable[[np.ndarray, np.ndarray, float], np.ndarray], dim: int):
        try:
            signature = inspect.signature(function)
        except ValueError:  # built-in or compiled callables may have none: checked on use
            signature = None
        try:
            if signature is not None:
                signature.bind(np.zeros(dim), np.zeros(dim), 0.0)
        except TypeError as e:
            raise IlcPinError(
                f"an environment callable must accept (x, xdot, t); {function!r} does not: {e}"
            ) from e
        self.function = function
        self.dim = dim

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """The user's force, shape-checked (a batch is evaluated one row at a time)."""
        if p.ndim > 1:
            flat_p, flat_v = p.reshape(-1, self.dim), pdot.reshape(-1, self.dim)
            rows = [self.position_force(a, b, t) for a, b in zip(flat_p, flat_v, strict=True)]
            return np.array(rows).reshape(p.shape)
        f = np.asarray(self.function(p, pdot, t), dtype=float)
        if f.shape != (self.dim,):
            raise IlcPinError(
                f"environment callable returned shape {f.shape}, expected ({self.dim},)"
            )
        return f
