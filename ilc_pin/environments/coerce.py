"""Whatever a user passes as an environment, as an :class:`~.base.Environment`."""

from __future__ import annotations

from collections.abc import Callable

from ..errors import IlcPinError
from .base import Environment
from .callable import CallableEnvironment
from .free import NoEnvironment


def as_environment(env: Environment | Callable | None, dim: int) -> Environment:
    """An :class:`~.Environment` from one, a callable ``f(x, xdot, t)``, or None (free space)."""
    if env is None:
        return NoEnvironment(dim)
    if isinstance(env, Environment):
        return env
    if callable(env):
        return CallableEnvironment(env, dim)
    raise IlcPinError(f"expected an Environment, a callable f(x, xdot, t) or None; got {env!r}")
