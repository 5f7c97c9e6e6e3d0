"""Geometric primitives that describe an environment for drawing, without drawing it.

The figures (matplotlib) and the viewer (Meshcat) each render these; an
environment only says what it looks like, so a new environment type draws
itself in both without either knowing it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Ball:
    """A disc (2D) or ball (3D): a field's region.

    Attributes:
        center: Centre [m], shape (2,) or (3,).
        radius: Radius [m].
        label: Legend text.
    """

    center: np.ndarray
    radius: float
    label: str = ""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the bounding box."""
        return self.center - self.radius, self.center + self.radius


@dataclass(frozen=True)
class Plane:
    """A flat surface through ``point`` with unit ``normal``: a wall, drawn ``size`` wide.

    Attributes:
        point: A point on the surface [m], shape (2,) or (3,).
        normal: Unit normal pointing into free space.
        size: Width of the drawn patch [m].
        label: Legend text.
    """

    point: np.ndarray
    normal: np.ndarray
    size: float = 0.3
    label: str = ""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the bounding box of the drawn patch."""
        half = 0.5 * self.size
        return self.point - half, self.point + half


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: a soft body.

    Attributes:
        lower: Lower corner [m], shape (2,) or (3,).
        upper: Upper corner [m].
        label: Legend text.
    """

    lower: np.ndarray
    upper: np.ndarray
    label: str = ""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners."""
        return self.lower, self.upper


Shape = Ball | Plane | Box
"""Any of the primitives."""
