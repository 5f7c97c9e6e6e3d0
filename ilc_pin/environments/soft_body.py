"""A soft box (Kelvin–Voigt material), like the toy of the paper's experiment."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..arrays import Point
from ..errors import IlcPinError
from .base import Environment, check_material, checked_point
from .registry import register_environment
from .shapes import Box, Shape


@register_environment("soft_body")
class SoftBody(Environment):
    """A soft box (Kelvin–Voigt material), like the toy of the paper's experiment.

    Inside the box ``[lower, upper]`` the body pushes the end effector out
    through the nearest face: with ``d`` the depth below that face and
    ``n̂`` its outward normal, ``f = max(0, K d − D ṗ·n̂) n̂``.

    Args:
        lower: Lower corner [m], shape (2,) or (3,).
        upper: Upper corner [m].
        stiffness: ``K`` [N/m].
        damping: ``D`` [N·s/m].
    """

    supports_symbolic = True

    def __init__(
        self,
        lower: Point,
        upper: Point,
        stiffness: float,
        damping: float = 0.0,
    ):
        self.lower = checked_point("SoftBody", "lower", lower)
        self.upper = checked_point("SoftBody", "upper", upper)
        self.dim = len(self.lower)
        if self.upper.shape != self.lower.shape or np.any(self.upper <= self.lower):
            raise IlcPinError(
                f"SoftBody needs upper > lower on every axis; got lower {self.lower.tolist()}, "
                f"upper {self.upper.tolist()}"
            )
        check_material("SoftBody", stiffness, damping)
        self.stiffness = float(stiffness)
        self.damping = float(damping)

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """Kelvin–Voigt push through the nearest face, 0 outside the box."""
        inside = np.all(p > self.lower, axis=-1) & np.all(p < self.upper, axis=-1)
        depths = np.concatenate([p - self.lower, self.upper - p], axis=-1)  # (..., 2 dim)
        face = np.argmin(depths, axis=-1)
        depth = np.take_along_axis(depths, face[..., None], axis=-1)[..., 0]
        normals = np.concatenate([-np.eye(self.dim), np.eye(self.dim)])  # outward, per face
        normal = normals[face]
        push = np.maximum(0.0, self.stiffness * depth - self.damping * np.sum(pdot * normal, -1))
        return np.where(inside, push, 0.0)[..., None] * normal

    def parameter_vector(self) -> np.ndarray:
        """``[K, D, lower, upper]`` [N/m], [N·s/m], [m], [m], shape (2 + 2 dim,)."""
        return np.concatenate([[self.stiffness, self.damping], self.lower, self.upper])

    def symbolic_position_force(self, p: ca.SX, pdot: ca.SX, params: ca.SX) -> ca.SX:
        """Kelvin–Voigt push through the nearest face, 0 outside the box.

        The nearest face is the first minimum of the ``2 dim`` depths
        ``[p − lower, upper − p]``, as ``np.argmin`` picks it: a face replaces
        the best so far only if strictly shallower.
        """
        stiffness, damping = params[0], params[1]
        lower, upper = params[2 : 2 + self.dim], params[2 + self.dim :]
        inside = ca.SX(1)
        for i in range(self.dim):
            inside = ca.logic_and(inside, ca.logic_and(p[i] > lower[i], p[i] < upper[i]))
        depths = [p[i] - lower[i] for i in range(self.dim)]
        depths += [upper[i] - p[i] for i in range(self.dim)]
        normals = [ca.DM(row) for row in np.concatenate([-np.eye(self.dim), np.eye(self.dim)])]
        depth, normal = depths[0], ca.SX(normals[0])
        for face in range(1, 2 * self.dim):
            shallower = depths[face] < depth
            depth = ca.if_else(shallower, depths[face], depth)
            normal = ca.if_else(shallower, normals[face], normal)
        push = ca.fmax(0, stiffness * depth - damping * ca.dot(pdot, normal))
        return ca.if_else(inside, push, 0) * normal

    def shapes(self) -> list[Shape]:
        """The box."""
        return [Box(self.lower, self.upper, "soft body")]
