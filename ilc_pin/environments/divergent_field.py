"""The paper's divergent force field (eq. 45)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..arrays import Point, checked_number
from ..errors import IlcPinError
from .base import Environment, checked_point
from .registry import register_environment
from .shapes import Ball, Shape


@register_environment("divergent_field")
class DivergentField(Environment):
    """The paper's divergent force field (eq. 45), a disc in 2D or a ball in 3D.

    ``f = K_s (r₀ − r) n̂`` for ``r ≤ r₀``, else 0, where ``r = |p − c|`` and
    ``n̂ = (p − c) / r`` points from the centre outwards. At the centre itself
    ``n̂`` is undefined and the force is taken as 0.

    Args:
        center: Centre ``c`` [m], shape (2,) or (3,).
        radius: Radius ``r₀`` [m].
        stiffness: ``K_s`` [N/m].
    """

    supports_symbolic = True
    draws_field = True

    def __init__(self, center: Point, radius: float, stiffness: float):
        self.center = checked_point("DivergentField", "center", center)
        checked_number(radius, "DivergentField radius [m]", low=0.0, low_open=True)
        checked_number(stiffness, "DivergentField stiffness [N/m]", low=0.0)
        self.dim = len(self.center)
        if self.dim not in (2, 3) or not 0 < radius < np.inf or not 0 <= stiffness < np.inf:
            raise IlcPinError(
                f"DivergentField needs a 2D or 3D centre, radius > 0 and stiffness >= 0; got "
                f"centre {self.center.tolist()}, radius {radius}, stiffness {stiffness}"
            )
        self.radius = float(radius)
        self.stiffness = float(stiffness)

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """``K_s (r₀ − r) n̂`` inside the field (eq. 45)."""
        d = p - self.center
        if d.ndim == 1:  # one point, the plant's inner loop: scalar arithmetic
            r = math.sqrt(float(d @ d))
            if 0.0 < r <= self.radius:
                return (self.stiffness * (self.radius - r) / r) * d
            return np.zeros_like(d)
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        inside = (r <= self.radius) & (r > 0.0)
        return np.where(inside, self.stiffness * (self.radius - r) * d / np.where(r > 0, r, 1), 0.0)

    def parameter_vector(self) -> np.ndarray:
        """``[K_s, r₀, c]`` [N/m], [m], [m], shape (2 + dim,)."""
        return np.concatenate([[self.stiffness, self.radius], self.center])

    def symbolic_position_force(self, p: ca.SX, pdot: ca.SX, params: ca.SX) -> ca.SX:
        """``K_s (r₀ − r) n̂`` for ``0 < r ≤ r₀``, else 0 (eq. 45)."""
        stiffness, radius, center = params[0], params[1], params[2:]
        d = p - center
        r = ca.sqrt(ca.dot(d, d))
        inside = ca.logic_and(r <= radius, r > 0)
        safe_r = ca.if_else(r > 0, r, 1)  # keeps 0/0 out of the graph and its derivatives
        return ca.if_else(inside, (stiffness * (radius - r) / safe_r) * d, ca.SX.zeros(self.dim))

    def shapes(self) -> list[Shape]:
        """The field's boundary."""
        return [Ball(self.center, self.radius, "field boundary")]
