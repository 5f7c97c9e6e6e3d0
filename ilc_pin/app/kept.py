"""Work done once per object while it lives: what the output process prepares for a run.

The output process (:mod:`ilc_pin.app.output_workers`) makes, while the
trials run, what the outputs will need of the run's arm and setup (the
arm's meshes, the plant's base parameters); the outputs then find it here.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def kept(cache: dict[int, T], owner: object, make: Callable[[], T]) -> T:
    """``make()`` once per ``owner`` alive, by identity, kept in ``cache`` until it is gone."""
    key = id(owner)
    if key not in cache:
        cache[key] = make()
        weakref.finalize(owner, cache.pop, key, None)
    return cache[key]
