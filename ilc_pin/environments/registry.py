"""Environment types by the ``type`` name a scenario's ``[environment]`` section gives.

A new environment type is one file: a subclass of
:class:`~ilc_pin.environments.base.Environment` decorated with
:func:`register_environment`. Its constructor's arguments become the keys of
the scenario section (checked against their annotations), its
:meth:`~ilc_pin.environments.base.Environment.shapes` draw it in the figures
and the viewer, and, if it has a CasADi form, trials of it run compiled.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from ..errors import ConfigError
from .base import Environment

E = TypeVar("E", bound=type[Environment])

ENVIRONMENT_TYPES: dict[str, type[Environment]] = {}
"""Registered environment classes by ``type`` name."""


def register_environment(name: str) -> Callable[[E], E]:
    """Class decorator: make an environment class available as ``type = name`` in scenarios.

    Raises:
        ConfigError: If another class already has that name.
    """

    def register(cls: E) -> E:
        known = ENVIRONMENT_TYPES.get(name)
        if known is not None and known is not cls:
            raise ConfigError(f"environment type {name!r} is already {known.__name__}")
        ENVIRONMENT_TYPES[name] = cls
        return cls

    return register


def environment_type(name: str) -> type[Environment]:
    """The class registered as ``name``.

    Raises:
        ConfigError: An unknown name, with the known ones.
    """
    if name not in ENVIRONMENT_TYPES:
        raise ConfigError(
            f"unknown environment type {name!r}; use {', '.join(sorted(ENVIRONMENT_TYPES))}"
        )
    return ENVIRONMENT_TYPES[name]
