"""A one-sided wall with stiffness and damping."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..arrays import Point
from ..errors import IlcPinError
from .base import Environment, check_material, checked_point
from .registry import register_environment
from .shapes import Plane, Shape


@register_environment("wall")
class Wall(Environment):
    """A one-sided wall (half-space) with stiffness and damping.

    With ``n̂`` the unit normal pointing out of the wall into free space and
    the penetration ``d = (p₀ − p)·n̂``, the force is
    ``max(0, K d − D ṗ·n̂) n̂`` when ``d > 0``: it pushes, never pulls.

    Args:
        point: A point ``p₀`` on the wall surface [m].
        normal: Outward normal (normalised here).
        stiffness: ``K`` [N/m].
        damping: ``D`` [N·s/m].
    """

    supports_symbolic = True

    def __init__(
        self,
        point: Point,
        normal: Point,
        stiffness: float,
        damping: float = 0.0,
    ):
        self.point = checked_point("Wall", "point", point)
        normal_array = checked_point("Wall", "normal", normal)
        self.dim = len(self.point)
        norm = np.linalg.norm(normal_array)
        if normal_array.shape != self.point.shape or norm == 0:
            raise IlcPinError(
                f"Wall needs a non-zero normal of the point's dimension {self.dim}; "
                f"got {normal_array.tolist()}"
            )
        check_material("Wall", stiffness, damping)
        self.normal = normal_array / norm
        self.stiffness = float(stiffness)
        self.damping = float(damping)

    def penetration(self, p: np.ndarray) -> np.ndarray:
        """Depth ``d`` of ``p`` behind the surface [m] (negative in free space), shape (...)."""
        return (self.point - p) @ self.normal

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """``max(0, K d − D ṗ·n̂) n̂`` in contact, else 0."""
        d = self.penetration(p)
        push = np.maximum(0.0, self.stiffness * d - self.damping * (pdot @ self.normal))
        return np.where(d > 0, push, 0.0)[..., None] * self.normal

    def parameter_vector(self) -> np.ndarray:
        """``[K, D, p₀, n̂]`` [N/m], [N·s/m], [m], unit normal, shape (2 + 2 dim,)."""
        return np.concatenate([[self.stiffness, self.damping], self.point, self.normal])

    def symbolic_position_force(self, p: ca.SX, pdot: ca.SX, params: ca.SX) -> ca.SX:
        """``max(0, K d − D ṗ·n̂) n̂`` for ``d > 0``, else 0 (``n̂`` taken as given, unit)."""
        stiffness, damping = params[0], params[1]
        point, normal = params[2 : 2 + self.dim], params[2 + self.dim :]
        d = ca.dot(point - p, normal)
        push = ca.fmax(0, stiffness * d - damping * ca.dot(pdot, normal))
        return ca.if_else(d > 0, push, 0) * normal

    def shapes(self) -> list[Shape]:
        """The surface."""
        return [Plane(self.point, self.normal, label="wall")]
