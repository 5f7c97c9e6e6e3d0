"""Environments: the task-space force ``f = force(x, ẋ, t)`` on the end effector.

Every environment acts on the position part of the task coordinates: the
first ``dim`` entries of ``x`` (2 for a planar field, 3 in space). The force
has the shape of ``x``; entries beyond ``dim`` (a pose task's orientation) are
zero. The built-in environments also take batches, ``x`` of shape (..., m),
so that many trials of the ideal plant run at once. Positions are in the
task frame of the simulation (the paper uses the end-effector position at
``q(0)`` as origin).

The built-in fields also have a CasADi form, :meth:`Environment.symbolic_force`,
for a simulation compiled into one symbolic function: it takes the field's
numbers (:meth:`Environment.parameter_vector`) as a symbolic input, so a
function built once for a structure (:attr:`Environment.symbolic_key`) serves
every stiffness, radius or position of a sweep. User callables have no such
form (:attr:`Environment.supports_symbolic` is False).

A :class:`ForceSensor` turns the true force into the measured one (bias and
seeded Gaussian noise); the plant always feels the true force.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np

from .errors import IlcPinError


class Environment(ABC):
    """A task-space force field ``f(x, ẋ, t)`` acting on the first ``dim`` coordinates.

    Attributes:
        dim: Number of task coordinates the field acts on (2 or 3).
        supports_symbolic: True if :meth:`symbolic_force` is available.
    """

    dim: int
    supports_symbolic: bool = False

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
        """What a symbolic function of this field depends on: its class and ``dim``.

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
            f"{type(self).__name__} has no symbolic (CasADi) form; use NoEnvironment, "
            "DivergentField, Wall or SoftBody, or a simulation that calls force()"
        )


class NoEnvironment(Environment):
    """Free space: no force."""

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

    def __init__(self, center: Sequence[float], radius: float, stiffness: float):
        self.center = np.asarray(center, dtype=float)
        self.dim = len(self.center)
        if self.dim not in (2, 3) or radius <= 0 or stiffness < 0:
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
        point: Sequence[float],
        normal: Sequence[float],
        stiffness: float,
        damping: float = 0.0,
    ):
        self.point = np.asarray(point, dtype=float)
        normal_array = np.asarray(normal, dtype=float)
        self.dim = len(self.point)
        norm = np.linalg.norm(normal_array)
        if normal_array.shape != self.point.shape or norm == 0:
            raise IlcPinError(
                f"Wall needs a non-zero normal of the point's dimension {self.dim}; "
                f"got {normal_array.tolist()}"
            )
        _check_material("Wall", stiffness, damping)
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
        lower: Sequence[float],
        upper: Sequence[float],
        stiffness: float,
        damping: float = 0.0,
    ):
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.dim = len(self.lower)
        if self.upper.shape != self.lower.shape or np.any(self.upper <= self.lower):
            raise IlcPinError(
                f"SoftBody needs upper > lower on every axis; got lower {self.lower.tolist()}, "
                f"upper {self.upper.tolist()}"
            )
        _check_material("SoftBody", stiffness, damping)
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


class CallableEnvironment(Environment):
    """Any user function ``f(x, xdot, t) -> force`` as an environment.

    The function receives the full task vectors and returns a force of the
    task's dimension; it is checked on first use.

    Args:
        function: ``f(x, xdot, t)`` returning an array of the shape of ``x``.
        dim: Task dimension it is meant for.
    """

    def __init__(self, function: Callable[[np.ndarray, np.ndarray, float], np.ndarray], dim: int):
        try:
            signature = inspect.signature(function)
        except ValueError:  # built-in or compiled callables may have none: checked on use
            signature = None
        try:
            if signature is not None:
                signature.bind(np.zeros(dim), np.zeros(dim), 0.0)
        except TypeError as e:
            raise IlcPinError(
                f"an environment callable must accept (x, xdot, t); {function!r} does not: {e}"
            ) from e
        self.function = function
        self.dim = dim

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """The user's force, shape-checked (a batch is evaluated one row at a time)."""
        if p.ndim > 1:
            flat_p, flat_v = p.reshape(-1, self.dim), pdot.reshape(-1, self.dim)
            rows = [self.position_force(a, b, t) for a, b in zip(flat_p, flat_v, strict=True)]
            return np.array(rows).reshape(p.shape)
        f = np.asarray(self.function(p, pdot, t), dtype=float)
        if f.shape != (self.dim,):
            raise IlcPinError(
                f"environment callable returned shape {f.shape}, expected ({self.dim},)"
            )
        return f


def _check_material(kind: str, stiffness: float, damping: float) -> None:
    if stiffness < 0 or damping < 0:
        raise IlcPinError(f"{kind} stiffness and damping must be >= 0, got {stiffness}, {damping}")


def as_environment(env: Environment | Callable | None, dim: int) -> Environment:
    """An :class:`Environment` from an environment, a callable or None (free space)."""
    if env is None:
        return NoEnvironment(dim)
    if isinstance(env, Environment):
        return env
    if callable(env):
        return CallableEnvironment(env, dim)
    raise IlcPinError(f"expected an Environment, a callable f(x, xdot, t) or None; got {env!r}")


class ForceSensor:
    """Measured force = true force + bias + Gaussian noise (seeded).

    Args:
        noise_std: Standard deviation of the noise per axis [N].
        bias: Constant bias, scalar or per axis [N].
        seed: Seed of the noise generator; :meth:`reset` restarts it.
    """

    def __init__(
        self, noise_std: float = 0.0, bias: float | Sequence[float] = 0.0, seed: int | None = 0
    ):
        if noise_std < 0:
            raise IlcPinError(f"noise_std must be >= 0, got {noise_std}")
        self.noise_std = float(noise_std)
        self.bias = np.asarray(bias, dtype=float)
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Restart the noise sequence, so that a trial is reproducible."""
        self.rng = np.random.default_rng(self.seed)

    def measure(self, f: np.ndarray) -> np.ndarray:
        """The sensor's reading of the true force ``f``."""
        if self.noise_std == 0.0:
            return f + self.bias
        return f + self.bias + self.noise_std * self.rng.standard_normal(np.shape(f))
