"""Packages that name their public API without importing it: each name loads on first use.

A package's ``__init__`` imports its names under ``TYPE_CHECKING`` (for type
checkers, the docs and readers) and hands :func:`lazy_exports` where each
lives; ``import ilc_pin.app.cli`` then costs what the command line needs, not
Pinocchio and CasADi (``ilc-pin --help`` answers without them).

A package whose exported name is also one of its modules' names
(``ilc_pin.experiment.run``) cannot be lazy: importing the module would set
the package's attribute to the module. Such packages import eagerly.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Mapping


def lazy_exports(package: str, where: Mapping[str, str]) -> tuple[Callable, Callable]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` for the names in ``where``.

    Args:
        package: the package's ``__name__``.
        where: each exported name → the module that defines it, relative to
            ``package`` (``".arm"``).
    """

    def __getattr__(name: str) -> object:
        module = where.get(name)
        if module is None:  # a subpackage, as after an eager import (``ilc_pin.sim``)
            if not name.startswith("_") and importlib.util.find_spec(f"{package}.{name}"):
                return importlib.import_module(f"{package}.{name}")
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        setattr(importlib.import_module(package), name, value)  # looked up once
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(importlib.import_module(package)), *where})

    return __getattr__, __dir__
