"""Free space: no force."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from .base import Environment
from .registry import register_environment


@register_environment("none")
class NoEnvironment(Environment):
    """Free space: no force.

    Args:
        dim: Number of task coordinates it acts on (2 or 3).
    """

    supports_symbolic = True

    def __init__(self, dim: int = 2):
        self.dim = dim

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """Zero."""
        return np.zeros(p.shape)

    def parameter_vector(self) -> np.ndarray:
        """No parameters, shape (0,)."""
        return np.zeros(0)

    def symbolic_position_force(self, p: ca.SX, pdot: ca.SX, params: ca.SX) -> ca.SX:
        """Zero, shape (dim,)."""
        return ca.SX.zeros(self.dim)

    @classmethod
    def config_parameters(cls) -> dict:
        """No keys: free space takes its dimension from the task."""
        return {}

    @classmethod
    def from_config(cls, values: Mapping[str, Any], task_dim: int) -> NoEnvironment:
        """Free space over the task's position coordinates (at most 3)."""
        return cls(min(task_dim, 3))
