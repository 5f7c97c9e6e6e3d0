"""Task trajectories and parameterised references ``x_r(t; θ)`` (paper §III.B, eq. 8–9, 42–43).

Every reference here is affine in its parameters: ``x_r(t; θ) = a(t) + B(t) θ``.
Learners only need ``x_r(t; θ)``; the trial-efficient learner also uses the
basis ``B(t)`` to predict, from the target impedance, how θ moves the arm.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from math import comb

import numpy as np
from numpy.typing import ArrayLike

from .errors import IlcPinError


class Reference(ABC):
    """A reference ``x_r(t; θ) = a(t) + B(t) θ`` over ``[t₀, t_f]``.

    Attributes:
        dim: Task dimension ``m``.
        n_params: Number of parameters θ.
        duration: ``t_f − t₀`` [s].
    """

    dim: int
    n_params: int
    duration: float

    @abstractmethod
    def offset(self, t: np.ndarray) -> np.ndarray:
        """``a(t)`` for sample times ``t`` (K,), shape (K, m)."""

    @abstractmethod
    def basis(self, t: np.ndarray) -> np.ndarray:
        """``B(t)`` for sample times ``t`` (K,), shape (K, m, n_params)."""

    def __call__(self, t: float, theta: np.ndarray) -> np.ndarray:
        """``x_r(t; θ)``, shape (m,)."""
        return self.sample(np.array([t]), theta)[0]

    def sample(self, t: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """``x_r`` at times ``t`` (K,) for θ (n_params,) or a batch (P, n_params).

        Returns:
            Shape (K, m), or (K, P, m) for a batch of θ.
        """
        theta = np.asarray(theta, dtype=float)
        if theta.shape[-1] != self.n_params:
            raise IlcPinError(
                f"this reference has {self.n_params} parameters, got θ of shape {theta.shape}"
            )
        t = np.asarray(t, dtype=float)
        a, B = self.offset(t), self.basis(t)
        if theta.ndim == 1:
            return a + B @ theta
        return a[:, None, :] + np.einsum("kmp,bp->kbm", B, theta)

    def fit(self, trajectory: PointToPoint, samples: int = 201) -> np.ndarray:
        """θ whose reference is closest to ``trajectory`` in least squares over time.

        For the paper's eq. (42) this is θ = 0, the reference equal to the task.
        """
        t = np.linspace(0.0, self.duration, samples)
        B = self.basis(t).reshape(-1, self.n_params)
        rhs = (trajectory.sample(t) - self.offset(t)).ravel()
        return np.linalg.lstsq(B, rhs, rcond=None)[0]

    def at(self, theta: np.ndarray) -> FixedReference:
        """``x_r(·; θ)`` as a trajectory (a function of time), for the simulators."""
        return FixedReference(self, np.asarray(theta, dtype=float))


class FixedReference:
    """A reference with its θ fixed: ``t ↦ x_r(t; θ)``, also vectorised by :meth:`sample`."""

    def __init__(self, reference: Reference, theta: np.ndarray):
        self.reference = reference
        self.theta = theta

    def __call__(self, t: float) -> np.ndarray:
        """``x_r(t; θ)``, shape (m,)."""
        return self.reference(t, self.theta)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """``x_r`` at times ``t`` (K,), shape (K, m)."""
        return self.reference.sample(t, self.theta)


class Bezier(Reference):
    """Bézier reference of degree N with fixed end points (eq. 8–9).

    ``x_r(t) = Σ_{i=0}^{N} P_i C(N, i) ρ^i (1 − ρ)^{N−i}``,
    ``ρ = (t − t₀)/(t_f − t₀)``, with ``P_0 = start`` and ``P_N = end`` fixed
    and θ the free control points ``P_1 … P_{N−1}`` stacked, ``(N − 1) · m``
    parameters. The paper's simulation (eq. 42) is N = 2, start 0, end
    [0, 0.5], t_f = 4 s: ``x_r = (t/2 − t²/8) θ + t²/16 · [0, 0.5]``.

    Args:
        start: ``P_0`` [m], shape (m,).
        end: ``P_N`` [m], shape (m,).
        degree: N ≥ 2.
        duration: ``t_f − t₀`` [s].
    """

    def __init__(self, start: ArrayLike, end: ArrayLike, degree: int, duration: float):
        self.start = np.asarray(start, dtype=float)
        self.end = np.asarray(end, dtype=float)
        if self.start.shape != self.end.shape or self.start.ndim != 1:
            raise IlcPinError(
                f"start and end must be vectors of one dimension, got {self.start.shape} "
                f"and {self.end.shape}"
            )
        if degree < 2 or duration <= 0:
            raise IlcPinError(
                f"a Bézier reference needs degree >= 2 (a free control point) and a positive "
                f"duration; got degree {degree}, duration {duration}"
            )
        self.degree = int(degree)
        self.dim = len(self.start)
        self.n_params = (self.degree - 1) * self.dim
        self.duration = float(duration)

    def _bernstein(self, t: np.ndarray) -> np.ndarray:
        rho = np.clip(np.asarray(t, dtype=float) / self.duration, 0.0, 1.0)[:, None]
        i = np.arange(self.degree + 1)[None, :]
        coefficients = np.array([comb(self.degree, k) for k in range(self.degree + 1)])
        return coefficients * rho**i * (1 - rho) ** (self.degree - i)  # (K, N + 1)

    def offset(self, t: np.ndarray) -> np.ndarray:
        """The fixed end points' share, shape (K, m)."""
        b = self._bernstein(t)
        return b[:, :1] * self.start + b[:, -1:] * self.end

    def basis(self, t: np.ndarray) -> np.ndarray:
        """Bernstein weights of the free control points, shape (K, m, (N − 1) m)."""
        b = self._bernstein(t)[:, 1:-1]  # (K, N − 1)
        eye = np.eye(self.dim)
        return np.einsum("ki,mn->kmin", b, eye).reshape(len(b), self.dim, self.n_params)


class QuinticBlend(Reference):
    """The paper's experiment reference ``x_r = base + p(t) θ · direction`` (§VI.A).

    ``p(t) = 6 s⁵ − 15 s⁴ + 10 s³`` with ``s = t / t_f``: a smooth 0 → 1 blend.
    The paper uses base [0.60, 0], direction [0.05, 0], t_f = 5 s, θ₀ = 1.
    θ is a scalar (one parameter).

    Args:
        base: Offset [m], shape (m,).
        direction: Displacement per unit θ [m], shape (m,).
        duration: ``t_f`` [s].
    """

    def __init__(self, base: ArrayLike, direction: ArrayLike, duration: float):
        self.base = np.asarray(base, dtype=float)
        self.direction = np.asarray(direction, dtype=float)
        if self.base.shape != self.direction.shape or duration <= 0:
            raise IlcPinError("QuinticBlend needs base and direction of one shape, duration > 0")
        self.dim = len(self.base)
        self.n_params = 1
        self.duration = float(duration)

    def blend(self, t: np.ndarray) -> np.ndarray:
        """``p(t)``, shape (K,)."""
        s = np.clip(np.asarray(t, dtype=float) / self.duration, 0.0, 1.0)
        return 6 * s**5 - 15 * s**4 + 10 * s**3

    def offset(self, t: np.ndarray) -> np.ndarray:
        """``base``, shape (K, m)."""
        return np.broadcast_to(self.base, (len(np.atleast_1d(t)), self.dim)).copy()

    def basis(self, t: np.ndarray) -> np.ndarray:
        """``p(t) · direction``, shape (K, m, 1)."""
        return (self.blend(t)[:, None] * self.direction)[:, :, None]


class PointToPoint:
    """A task trajectory from ``start`` to ``end`` over ``duration``.

    ``profile`` is ``"quadratic"`` (the paper's ``x_t = start + (end − start)
    (t/t_f)²``, eq. 43 with start 0, end [0, 0.5], t_f = 4 s), ``"linear"``
    (the experiment's uniform motion) or ``"quintic"`` (zero velocity and
    acceleration at both ends).

    Args:
        start: Start point [m], shape (m,).
        end: End point [m], shape (m,).
        duration: [s].
        profile: Time law, see above.
    """

    PROFILES = ("quadratic", "linear", "quintic")

    def __init__(
        self,
        start: ArrayLike,
        end: ArrayLike,
        duration: float,
        profile: str = "quadratic",
    ):
        self.start = np.asarray(start, dtype=float)
        self.end = np.asarray(end, dtype=float)
        if profile not in self.PROFILES:
            raise IlcPinError(f"unknown profile {profile!r}; use one of {self.PROFILES}")
        if self.start.shape != self.end.shape or duration <= 0:
            raise IlcPinError("PointToPoint needs start and end of one shape, duration > 0")
        self.dim = len(self.start)
        self.duration = float(duration)
        self.profile = profile

    def progress(self, t: np.ndarray) -> np.ndarray:
        """Fraction of the way done at ``t``, shape of ``t``."""
        s = np.clip(np.asarray(t, dtype=float) / self.duration, 0.0, 1.0)
        if self.profile == "quadratic":
            return s**2
        if self.profile == "linear":
            return s
        return 6 * s**5 - 15 * s**4 + 10 * s**3

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Positions at times ``t`` (K,), shape (K, m)."""
        return self.start + self.progress(np.asarray(t))[..., None] * (self.end - self.start)

    def __call__(self, t: float) -> np.ndarray:
        """Position at time ``t``, shape (m,)."""
        return self.sample(np.array([t]))[0]


def vectorised(trajectory: Callable[[float], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """A trajectory as a function of an array of times: its own ``sample`` if it has one."""
    sample = getattr(trajectory, "sample", None)
    if callable(sample):
        return sample
    return lambda times: np.array([trajectory(t) for t in times])
