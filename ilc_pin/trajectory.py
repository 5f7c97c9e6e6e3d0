"""Task trajectories and parameterised references ``x_r(t; θ)`` (paper §III.B, eq. 8–9, 42–43).

Every reference here is affine in its parameters: ``x_r(t; θ) = a(t) + B(t) θ``.
Learners only need ``x_r(t; θ)``; the trial-efficient learner also uses the
basis ``B(t)`` to predict, from the target impedance, how θ moves the arm.

The checks at the end (:func:`~.arrays.checked_vector`, :func:`~.arrays.checked_number`,
:func:`checked_samples`) turn a value of the wrong shape, not finite or out
of range, passed anywhere in the library, into a one-line
:class:`~ilc_pin.errors.InputError` that names the argument, what it should
be and what it was.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from math import comb
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .arrays import checked_duration, checked_number, floats, show
from .errors import InputError

MAX_DEGREE = 1000
"""Highest Bézier degree; above it the binomial coefficients overflow a float."""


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
        theta = self.checked_theta(theta, batch=True)
        t = checked_times(t)
        a, B = self.offset(t), self.basis(t)
        if theta.ndim == 1:
            return a + B @ theta
        return a[:, None, :] + np.einsum("kmp,bp->kbm", B, theta, optimize=True)  # 60× faster

    def checked_theta(self, theta: ArrayLike, batch: bool = False) -> np.ndarray:
        """θ as floats, shape (n_params,) (or (P, n_params) with ``batch``), all finite.

        Raises:
            InputError: θ of another size, or not finite.
        """
        array = floats(theta, f"θ must be {self.n_params} numbers for this reference")
        if array.ndim not in ((1, 2) if batch else (1,)) or array.shape[-1] != self.n_params:
            raise InputError(
                f"this reference has {self.n_params} parameters: θ must have shape "
                f"({self.n_params},){' or (P, ' + str(self.n_params) + ')' if batch else ''}; "
                f"got shape {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            raise InputError(f"θ must be finite; got {show(array)}")
        return array

    def fit(self, trajectory: PointToPoint, samples: int = 201) -> np.ndarray:
        """θ whose reference is closest to ``trajectory`` in least squares over time.

        For the paper's eq. (42) this is θ = 0, the reference equal to the task.

        Raises:
            InputError: A trajectory of another dimension, or fewer than 2 samples.
        """
        samples = int(checked_number(samples, "samples", low=2, integer=True))
        if getattr(trajectory, "dim", self.dim) != self.dim:
            raise InputError(
                f"the trajectory is {trajectory.dim}-dimensional, the reference {self.dim}"
            )
        t = np.linspace(0.0, self.duration, samples)
        B = self.basis(t).reshape(-1, self.n_params)
        rhs = (trajectory.sample(t) - self.offset(t)).ravel()
        return np.linalg.lstsq(B, rhs, rcond=None)[0]

    def at(self, theta: np.ndarray) -> FixedReference:
        """``x_r(·; θ)`` as a trajectory (a function of time), for the simulators.

        Raises:
            InputError: θ of another size, or not finite.
        """
        return FixedReference(self, self.checked_theta(theta))


class FixedReference:
    """A reference with its θ fixed: ``t ↦ x_r(t; θ)``, also vectorised by :meth:`sample`."""

    def __init__(self, reference: Reference, theta: np.ndarray):
        self.reference = reference
        self.theta = theta

    @property
    def duration(self) -> float:
        """``t_f − t₀`` [s] of the reference."""
        return self.reference.duration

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
    [0, 0.5], t_f = 4 s: ``x_r = (t/2 − t²/8) θ + t²/16 · [0, 0.5]``. Eq. (8)
    counts every control point in θ; docs/method.md §9 says why the ends are fixed.

    Args:
        start: ``P_0`` [m], shape (m,).
        end: ``P_N`` [m], shape (m,).
        degree: N ≥ 2.
        duration: ``t_f − t₀`` [s].
    """

    def __init__(self, start: ArrayLike, end: ArrayLike, degree: int, duration: float):
        self.start, self.end = end_points(start, end, "Bézier reference")
        try:
            self.degree = int(
                checked_number(degree, "degree", low=2, high=MAX_DEGREE, integer=True)
            )
        except InputError:
            raise InputError(
                f"a Bézier reference needs degree >= 2 (a free control point), a whole number "
                f"up to {MAX_DEGREE}; got degree {show(degree)}"
            ) from None
        self.dim = len(self.start)
        self.n_params = (self.degree - 1) * self.dim
        self.duration = checked_duration(duration)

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
    The paper uses base [0.60, 0], direction [0.05, 0], t_f = 5 s, θ₀ = 1: its
    base is the task's end, not its start (docs/method.md §9).
    θ is a scalar (one parameter).

    Args:
        base: Offset [m], shape (m,).
        direction: Displacement per unit θ [m], shape (m,).
        duration: ``t_f`` [s].
    """

    def __init__(self, base: ArrayLike, direction: ArrayLike, duration: float):
        self.base, self.direction = end_points(base, direction, "QuinticBlend", "base", "direction")
        self.dim = len(self.base)
        self.n_params = 1
        self.duration = checked_duration(duration)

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
        self.start, self.end = end_points(start, end, "PointToPoint")
        if not isinstance(profile, str) or profile not in self.PROFILES:
            raise InputError(f"unknown profile {profile!r}; use one of {self.PROFILES}")
        self.dim = len(self.start)
        self.duration = checked_duration(duration)
        self.profile = profile

    def progress(self, t: np.ndarray) -> np.ndarray:
        """Fraction of the way done at ``t``, shape of ``t``."""
        s = np.clip(checked_times(t, keep_shape=True) / self.duration, 0.0, 1.0)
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


def checked_times(t: Any, keep_shape: bool = False) -> np.ndarray:
    """Sample times [s] as floats, (K,) (a scalar becomes (1,) unless ``keep_shape``), finite.

    Raises:
        InputError: Times that are not numbers, not finite, or not a vector.
    """
    times = floats(t, "sample times must be numbers [s]")
    if not keep_shape:
        if times.ndim > 1:
            raise InputError(f"sample times must be a vector (K,); got shape {times.shape}")
        times = np.atleast_1d(times)
    if not np.all(np.isfinite(times)):
        raise InputError(f"sample times must be finite; got {show(times)}")
    return times


def checked_samples(
    trajectory: Callable[[float], np.ndarray], times: np.ndarray, dim: int, name: str
) -> np.ndarray:
    """``trajectory`` sampled at ``times`` (K,), checked: shape (K, dim), all finite.

    Raises:
        InputError: Not callable, another shape, or a NaN or inf sample (with its time).
    """
    if not callable(trajectory):
        raise InputError(f"{name} must be a function of time t -> ({dim},); got {show(trajectory)}")
    try:
        samples = np.asarray(vectorised(trajectory)(times), dtype=float)
    except (TypeError, ValueError) as e:
        raise InputError(f"{name} must give ({dim},) numbers at each time: {e}") from None
    if samples.shape != (len(times), dim):
        shape = samples.shape[1:] if samples.shape[:1] == (len(times),) else samples.shape
        raise InputError(f"{name} must give shape ({dim},) at each time; got {shape}")
    finite = np.isfinite(samples).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise InputError(
            f"{name} is not finite at t = {times[k]:.6g} s: {show(samples[k])}; "
            "give a trajectory of finite numbers (a finite θ)"
        )
    return samples


def end_points(
    start: ArrayLike, end: ArrayLike, kind: str, first: str = "start", second: str = "end"
) -> tuple[np.ndarray, np.ndarray]:
    """Two finite vectors of one length (at least 1), for the constructors above.

    Raises:
        InputError: Not numbers, not vectors, of different lengths, or not finite.
    """
    arrays = []
    for name, value in ((first, start), (second, end)):
        array = floats(value, f"{kind} {name} must be a vector of numbers")
        if array.ndim != 1 or array.size == 0:
            raise InputError(f"{kind} {name} must be a non-empty vector; got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise InputError(f"{kind} {name} must be finite; got {show(array)}")
        arrays.append(array)
    if arrays[0].shape != arrays[1].shape:
        raise InputError(
            f"{kind} needs {first} and {second} of one length; got {arrays[0].shape} and "
            f"{arrays[1].shape}"
        )
    return arrays[0], arrays[1]
