"""Environments: the task-space force ``f = force(x, ẋ, t)`` on the end effector.

Every environment acts on the position part of the task coordinates: the
first ``dim`` entries of ``x`` (2 for a planar field, 3 in space). The force
has the shape of ``x``; entries beyond ``dim`` (a pose task's orientation) are
zero. The built-in environments also take batches, ``x`` of shape (..., m),
so that many trials of the ideal plant run at once. Positions are in the
task frame of the simulation (the paper uses the end-effector position at
``q(0)`` as origin).

An environment may also have

* a CasADi form, :meth:`Environment.symbolic_force`, for a simulation
  compiled into one symbolic function: it takes the field's numbers
  (:meth:`Environment.parameter_vector`) as a symbolic input, so a function
  built once for a structure (:attr:`Environment.symbolic_key`) serves every
  stiffness, radius or position of a sweep;
* a drawing, :meth:`Environment.shapes` (and :attr:`Environment.draws_field`
  for arrows of the force), which the figures and the viewer render;
* a scenario form: registered under a ``type`` name (see
  :mod:`ilc_pin.environments.registry`), its constructor's arguments are the
  keys of a scenario's ``[environment]`` section.
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ..arrays import checked_number, floats, show
from ..errors import IlcPinError, InputError
from .shapes import Shape


class Environment(ABC):
    """A task-space force field ``f(x, ẋ, t)`` acting on the first ``dim`` coordinates.

    Attributes:
        dim: Number of task coordinates the field acts on (2 or 3).
        supports_symbolic: True if :meth:`symbolic_force` is available.
        draws_field: True if a drawing should show arrows of the force
            sampled over the extent of :meth:`shapes`.
    """

    dim: int
    supports_symbolic: bool = False
    draws_field: ClassVar[bool] = False

    @abstractmethod
    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """Force on positions ``p`` (shape (..., dim)) moving at ``ṗ`` [N], shape of ``p``."""

    def force(self, x: np.ndarray, xdot: np.ndarray, t: float) -> np.ndarray:
        """Task-space force at ``(x, ẋ, t)`` [N], shape of ``x`` ((m,) or a batch (..., m))."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] < self.dim:
            raise IlcPinError(
                f"{type(self).__name__} acts in {self.dim} dimensions but the task has "
                f"only {x.shape[-1]}; use a {x.shape[-1]}-dimensional environment"
            )
        if x.shape == (self.dim,):  # the common case: no padding needed
            return self.position_force(x, np.asarray(xdot, dtype=float), t)
        f = np.zeros(x.shape)
        f[..., : self.dim] = self.position_force(
            x[..., : self.dim], np.asarray(xdot, dtype=float)[..., : self.dim], t
        )
        return f

    @property
    def symbolic_key(self) -> str:
        """What a symbolic function of this field depends on (its class and ``dim``).

        Two fields with the same key differ only in :meth:`parameter_vector`.

        Raises:
            IlcPinError: If the field has no symbolic form.
        """
        self._require_symbolic()
        return f"{type(self).__name__}-{self.dim}d"

    def parameter_vector(self) -> np.ndarray:
        """The field's numbers, in the order :meth:`symbolic_force` reads them, shape (k,).

        Raises:
            IlcPinError: If the field has no symbolic form.
        """
        raise self._not_symbolic()

    def symbolic_position_force(self, p: ca.SX, pdot: ca.SX, params: ca.SX) -> ca.SX:
        """CasADi force on a position ``p`` (shape (dim,)) moving at ``ṗ`` [N], shape (dim,).

        Args:
            p: Position [m], shape (dim,).
            pdot: Velocity [m/s], shape (dim,).
            params: Field numbers, laid out as :meth:`parameter_vector`.

        Raises:
            IlcPinError: If the field has no symbolic form.
        """
        raise self._not_symbolic()

    def symbolic_force(self, x: ca.SX, xdot: ca.SX, params: ca.SX) -> ca.SX:
        """The CasADi counterpart of :meth:`force`, for one state (no time dependence).

        Args:
            x: Task coordinates, shape (m,) with ``m >= dim``.
            xdot: Task velocity, shape (m,).
            params: Symbolic field numbers, shape (k,); evaluate with
                :meth:`parameter_vector`.

        Returns:
            The force [N], shape (m,), zero beyond ``dim``.

        Raises:
            IlcPinError: If the field has no symbolic form, the task has fewer
                than ``dim`` coordinates or ``params`` has the wrong size.
        """
        self._require_symbolic()
        m = x.numel()
        if m < self.dim:
            raise IlcPinError(
                f"{type(self).__name__} acts in {self.dim} dimensions but the task has "
                f"only {m}; use a {m}-dimensional environment"
            )
        count = self.parameter_vector().size
        if params.numel() != count:
            raise IlcPinError(
                f"{self.symbolic_key} takes {count} parameters (see parameter_vector()), "
                f"got {params.numel()}"
            )
        f = self.symbolic_position_force(x[: self.dim], xdot[: self.dim], params)
        return ca.vertcat(f, ca.SX.zeros(m - self.dim))

    def _require_symbolic(self) -> None:
        if not self.supports_symbolic:
            raise self._not_symbolic()

    def _not_symbolic(self) -> IlcPinError:
        return IlcPinError(
            f"{type(self).__name__} has no symbolic (CasADi) form; use a built-in "
            "environment, or a simulation that calls force()"
        )

    def shapes(self) -> list[Shape]:
        """What a drawing of this environment shows (default: nothing)."""
        return []

    @classmethod
    def config_parameters(cls) -> Mapping[str, inspect.Parameter]:
        """The keys of this type's scenario section: its constructor's arguments."""
        parameters = dict(inspect.signature(cls.__init__).parameters)
        parameters.pop("self", None)
        return parameters

    @classmethod
    def from_config(cls, values: Mapping[str, Any], task_dim: int) -> Environment:
        """Build from a checked scenario section (``type`` removed) for a task of ``task_dim``."""
        return cls(**values)


def check_material(kind: str, stiffness: Any, damping: Any) -> None:
    """Refuse a stiffness or damping that is not a finite number >= 0.

    Raises:
        InputError: Naming the environment and the value.
    """
    checked_number(stiffness, f"{kind} stiffness [N/m]", low=0.0)
    checked_number(damping, f"{kind} damping [N·s/m]", low=0.0)


def checked_point(kind: str, name: str, value: Any) -> np.ndarray:
    """``value`` as a point or direction of the task space: 1 to 3 finite numbers [m].

    Raises:
        InputError: Not numbers, another shape, or not finite; naming the environment.
    """
    wanted = f"{kind} {name} must be 1 to 3 finite numbers [m]"
    point = floats(value, wanted)
    if point.ndim != 1 or not 1 <= point.size <= 3 or not np.all(np.isfinite(point)):
        raise InputError(f"{wanted}; got {show(value)}")
    return point
