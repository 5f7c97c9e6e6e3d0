"""Composite learning under interval excitation (paper eq. 29–35).

The prediction error ``e_p = Q_e Ψ̂ − r_e`` of the update law (eq. 34) is
built from a filtered regression that needs no joint acceleration. With
``p = M(q) q̇`` and ``Ṁ = C + Cᵀ``, ``M q̈ + C q̇ + G = ṗ − Cᵀ q̇ + G``; with
the momentum regressor ``Y_p Ψ = M q̇`` and the bias regressor
``Y_b Ψ = −Cᵀ q̇ + G``, the low-pass ``φ = α / (s + α)`` of eq. (29) gives

* ``W = α (Y_p − W_p) − α e^{−α t} Y_p(0) + W_b`` (eq. 30), where ``W_p``,
  ``W_b`` are ``Y_p``, ``Y_b`` passed through ``φ``, and
* ``y = φ * (τ + Jᵀ f_ext)``, so that ``W Ψ = y``.

The window integrals ``Q(t) = ∫_{t−τ_d}^{t} WᵀW`` and
``r(t) = ∫_{t−τ_d}^{t} Wᵀy`` (eq. 33, 35) are frozen into ``Q_e, r_e`` at the
first check time ``T_e`` with ``λ_min(Q) ≥ λ̄`` (eq. 31–32); before ``T_e``
the prediction error is zero.

Filters are integrated exactly over each control period with trapezoidal
inputs, except the torque, which the plant holds (zero-order hold).

The paper gives ``W`` no construction and ``e_p`` as ``Q_e Ψ̃``, which needs
the unknown Ψ; docs/method.md §5–6 explain the forms used here.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..threads import libraries_loaded, one_blas_thread

TIME_TOLERANCE = 1e-9
"""Clock jitter [s] below which a tick counts as on time for an excitation check."""


@dataclass(frozen=True)
class Excitation:
    """The frozen interval-excitation data of eq. (31–35).

    Attributes:
        T_e: Time excitation was reached [s] (trial time of that trial).
        Q_e: ``Q(T_e)``, shape (r, r).
        r_e: ``r(T_e)``, shape (r,).
    """

    T_e: float
    Q_e: np.ndarray
    r_e: np.ndarray


@dataclass
class ExcitationWindow:
    """Sliding-window integrals ``Q = ∫ WᵀW``, ``r = ∫ Wᵀy`` over the last ``length`` samples.

    Samples come one at a time or as blocks (a block's sums and its sample
    count); a block leaves the window whole, so blocks must tile ``length``.
    """

    length: int
    Q: np.ndarray
    r: np.ndarray
    blocks: deque = field(default_factory=deque)
    count: int = 0

    @classmethod
    def empty(cls, length: int, r: int) -> ExcitationWindow:
        """A window of ``length`` samples for ``r`` parameters, holding nothing."""
        return cls(max(1, length), np.zeros((r, r)), np.zeros(r))

    def push(self, dQ: np.ndarray, dr: np.ndarray, count: int = 1) -> None:
        """Add a sample (or a block of ``count``) and drop what fell out of the window."""
        self.Q += dQ
        self.r += dr
        self.blocks.append((dQ, dr, count))
        self.count += count
        while self.count - self.blocks[0][2] >= self.length:
            old_Q, old_r, old_count = self.blocks.popleft()
            self.Q -= old_Q
            self.r -= old_r
            self.count -= old_count

    def copy(self) -> ExcitationWindow:
        """An independent copy (the blocks are never modified in place)."""
        return ExcitationWindow(
            self.length, self.Q.copy(), self.r.copy(), deque(self.blocks), self.count
        )


class CompositeLearning:
    """The filtered regression, its sliding window and the frozen excitation data of one controller.

    Window samples are summed tick by tick into a block, and each block
    enters the window whole at the excitation check that ends it (every
    ``check_period``), so the window holds whole check periods: with the
    defaults (1 s, 20 ms) exactly the last second. A tick here adds its
    sample to the block; compiled ticks hand their samples over as rows at
    the check (:meth:`add_rows`), so their own work stays a fixed amount, and
    the block's product and the check's Cholesky factor are the only matrix
    work, once per check period.

    Args:
        n: Joints.
        r: Base parameters.
        alpha: Filter cut-off ``α`` [1/s].
        window_samples: Window length ``τ_d`` in control ticks.
        threshold: ``λ̄`` of eq. (31).
        check_period: Time between excitation checks [s].

    Attributes:
        excitation: The frozen data, or None before ``T_e``.
        window: The sliding window of the current trial.
        block_Q, block_r, block_count: The sums ``Σ dt WᵀW`` (r, r), ``Σ dt Wᵀy``
            (r,) of the ticks since the last check, and their number.
    """

    def __init__(
        self,
        n: int,
        r: int,
        alpha: float,
        window_samples: int,
        threshold: float,
        check_period: float,
    ):
        self.n, self.r = n, r
        self.alpha = alpha
        self.window_samples = window_samples
        self.threshold = threshold
        self.check_period = check_period
        self.excitation: Excitation | None = None
        self._factors: tuple[Excitation, np.ndarray, tuple] | None = None
        self.reset(0.0, np.zeros((n, r)))

    def reset(self, t0: float, Y_p0: np.ndarray) -> None:
        """Start a trial at ``t0``: empty filters, block and window; the frozen data stays.

        Args:
            t0: Trial start [s].
            Y_p0: ``Y_p(0)`` of eq. (30), shape (n, r).
        """
        self.t0 = float(t0)
        self.Y_p0 = Y_p0
        self.W_p = np.zeros((self.n, self.r))
        self.W_b = np.zeros((self.n, self.r))
        self.y = np.zeros(self.n)
        self.previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # Y_p, Y_b, τ_ext
        self.window = ExcitationWindow.empty(self.window_samples, self.r)
        self.block_Q, self.block_r = np.zeros((self.r, self.r)), np.zeros(self.r)
        self.block_count = 0
        self.next_check = self.t0 + self.check_period

    def update(
        self,
        t: float,
        dt: float,
        Y_p: np.ndarray,
        Y_b: np.ndarray,
        tau_ext: np.ndarray,
        tau_held: np.ndarray,
    ) -> None:
        """Advance the filters to ``t`` and, before ``T_e``, add the window sample (eq. 29–33).

        Args:
            t: Tick time [s].
            dt: Time since the last tick [s] (0 on the first).
            Y_p: Momentum regressor at this tick, (n, r).
            Y_b: Bias regressor at this tick, (n, r).
            tau_ext: ``Jᵀ f_ext`` at this tick, (n,).
            tau_held: The joint torque the plant held since the last tick, (n,).
        """
        if self.previous is not None and dt > 0:
            a = np.exp(-self.alpha * dt)
            Y_p_prev, Y_b_prev, tau_ext_prev = self.previous
            self.W_p = a * self.W_p + (1 - a) * 0.5 * (Y_p_prev + Y_p)
            self.W_b = a * self.W_b + (1 - a) * 0.5 * (Y_b_prev + Y_b)
            self.y = a * self.y + (1 - a) * (tau_held + 0.5 * (tau_ext_prev + tau_ext))
        self.previous = (Y_p, Y_b, tau_ext)
        if self.excitation is not None or dt == 0:
            return  # Q_e, r_e are frozen (or no time has passed): nothing to integrate
        decay = np.exp(-self.alpha * (t - self.t0))
        W = self.alpha * (Y_p - self.W_p) - self.alpha * decay * self.Y_p0 + self.W_b  # eq. (30)
        self.block_Q += dt * (W.T @ W)
        self.block_r += dt * (W.T @ self.y)
        self.block_count += 1
        self.check(t)

    def add_rows(self, rows: np.ndarray) -> None:
        """Window samples of compiled ticks into the open block, from their ``regression`` outputs.

        Args:
            rows: One ``regression`` output ``√dt [W, y]`` per tick, (k, n·r + n)
                (W row by row), so that ``Σ (√dt W)ᵀ(√dt W) = Σ dt WᵀW``.
        """
        dQ, dr = block_sums(rows, self.n, self.r)
        self.block_Q += dQ
        self.block_r += dr
        self.block_count += len(rows)

    def due(self, t: float) -> bool:
        """Whether a tick at ``t`` ends the current block (an excitation check is due)."""
        return t >= self.next_check - TIME_TOLERANCE

    def check(self, t: float) -> bool:
        """At a check time, push the block into the window; freeze ``Q_e, r_e`` once excited.

        The check of eq. (31) at ``t``; ``Q_e, r_e`` are frozen at the first
        check with ``λ_min(Q) ≥ λ̄`` (eq. 32).

        Args:
            t: Time of the tick [s].

        Returns:
            True if excitation was reached at this check.
        """
        if self.excitation is not None or not self.due(t):
            return False
        self.next_check += self.check_period
        if self.next_check <= t:  # a tick later than a whole check period: the next one after it
            self.next_check = t + self.check_period
        if self.block_count:
            self.window.push(self.block_Q.copy(), self.block_r.copy(), self.block_count)
            self.block_Q[:] = 0.0
            self.block_r[:] = 0.0
            self.block_count = 0
        if not excited(self.window.Q, self.threshold):
            return False
        self.excitation = Excitation(t - self.t0, self.window.Q.copy(), self.window.r.copy())
        return True

    def implicit_factors(
        self, gain: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The factors of the implicit prediction-error step of eq. (34), for any period.

        The prediction-error term ``−Γ⁻¹ K₂ (Q_e Ψ̂ − r_e)`` is linear in Ψ̂
        and stiff (``Q_e`` grows with the excitation), so it is integrated
        implicitly: ``(I + dt G Q_e) Ψ̂⁺ = Ψ̂ + dt (… + G r_e)`` with the
        diagonal ``G = K₂ Γ⁻¹``, stable for any ``dt`` and with the same fixed
        point. With ``G^½ Q_e G^½ = U Λ Uᵀ`` (symmetric, so one eigen-
        decomposition at ``T_e``), ``(I + dt G Q_e)⁻¹ = G^½ U (I + dt Λ)⁻¹ Uᵀ G^-½``:
        a tick of any length costs two (r, r) products and no factorisation.

        Args:
            gain: The diagonal of ``G``, (r,).

        Returns:
            ``(G^½ U, Uᵀ G^-½, Λ, G r_e)``: (r, r), (r, r), (r,), (r,); the
            identity, the identity, zeros and zeros before excitation.
        """
        e, r = self.excitation, self.r
        if e is None or not np.all(gain > 0):  # K₂ = 0: no prediction-error term
            return np.eye(r), np.eye(r), np.zeros(r), np.zeros(r)
        cached = self._factors  # one per excitation and gain: every later trial reuses it
        if cached is None or cached[0] is not e or not np.array_equal(cached[1], gain):
            root = np.sqrt(gain)
            with one_blas_thread():
                lam, U = np.linalg.eigh(root[:, None] * (0.5 * (e.Q_e + e.Q_e.T)) * root)
            factors = (root[:, None] * U, U.T / root, np.maximum(lam, 0.0), gain * e.r_e)
            cached = self._factors = (e, gain.copy(), factors)
        return cached[2]

    def implicit_step(self, v: np.ndarray, dt: float, gain: np.ndarray) -> np.ndarray:
        """``(I + dt G Q_e)⁻¹ (v + dt G r_e)``: Ψ̂ after the implicit step (``v`` before; eq. 34).

        Args:
            v: ``Ψ̂ + dt Ψ̂̇`` of the explicit terms, (r,).
            dt: The period [s].
            gain: The diagonal of ``G = K₂ Γ⁻¹``, (r,).
        """
        left, right, lam, b = self.implicit_factors(gain)
        return left @ ((right @ (v + dt * b)) / (1.0 + dt * lam))

    def filter_values(self) -> dict[str, np.ndarray]:
        """The filters as the compiled update's state names them.

        Before the first tick of a trial every entry is zero (the first tick,
        with nothing to propagate, leaves the filters empty).
        """
        n, r = self.n, self.r
        Y_p, Y_b, tau_ext = self.previous or (np.zeros((n, r)), np.zeros((n, r)), np.zeros(n))
        return dict(
            W_p=self.W_p, W_b=self.W_b, y=self.y, Y_p_prev=Y_p, Y_b_prev=Y_b, tau_ext_prev=tau_ext
        )  # fmt: skip

    def load_filter_values(self, values: dict[str, np.ndarray]) -> None:
        """Take back the filters a compiled update left (the inverse of :meth:`filter_values`)."""
        n, r = self.n, self.r
        self.W_p, self.W_b = values["W_p"].reshape(r, n).T, values["W_b"].reshape(r, n).T
        self.y = values["y"]
        Y_p, Y_b = values["Y_p_prev"].reshape(r, n).T, values["Y_b_prev"].reshape(r, n).T
        self.previous = (Y_p, Y_b, values["tau_ext_prev"])

    def prediction_error(self, psi: np.ndarray) -> np.ndarray:
        """``e_p = Q_e Ψ̂ − r_e`` (zero before excitation), shape (r,)."""
        if self.excitation is None:
            return np.zeros(self.r)
        return self.excitation.Q_e @ psi - self.excitation.r_e

    @property
    def level(self) -> float:
        """``λ_min(Q)`` of the current window (of ``Q_e`` once frozen)."""
        return lambda_min(self.window.Q if self.excitation is None else self.excitation.Q_e)


@dataclass(frozen=True)
class EstimateBound:
    """The set the estimate is kept in: ``(Ψ̂ − Ψ̂₀)ᵀ Γ (Ψ̂ − Ψ̂₀) ≤ ρ² γ̄``.

    ``γ̄`` is the mean of Γ's diagonal, so for a scalar Γ it is the ball
    ``|Ψ̂ − Ψ̂₀| ≤ ρ``. A guard against divergence, not a prior.

    Attributes:
        center: Ψ̂₀, shape (r,).
        metric: ``Γ / γ̄`` (a diagonal), shape (r,).
        radius: ρ.
    """

    center: np.ndarray
    metric: np.ndarray
    radius: float

    @classmethod
    def around(
        cls, psi0: np.ndarray, adaptation: np.ndarray, radius: float | None = None
    ) -> EstimateBound:
        """The bound around Ψ̂₀ for the adaptation rates Γ⁻¹; ρ defaults to ``100 max(|Ψ̂₀|, 1)``."""
        if radius is None:
            radius = 100.0 * max(float(np.linalg.norm(psi0)), 1.0)
        gamma = 1.0 / np.asarray(adaptation, dtype=float)
        return cls(np.array(psi0, dtype=float), gamma / np.mean(gamma), float(radius))

    def project(self, psi: np.ndarray) -> tuple[np.ndarray, bool]:
        """``Ψ̂`` brought back into the set, and whether it had to be.

        The set is a Γ-ellipsoid, so this is the projection in the Γ metric
        (a radial pull towards Ψ̂₀). A projection onto a convex set is
        non-expansive in its metric: when the true Ψ is in the set, it never
        increases ``Ψ̃ᵀ Γ Ψ̃``, so the Lyapunov argument of eq. (36–37) still
        holds, and a diverging adaptation (noise, too large Γ⁻¹) stays bounded.
        """
        d = psi - self.center
        size = float(np.sqrt(d @ (self.metric * d)))
        if size <= self.radius:
            return psi, False
        return self.center + d * (self.radius / size), True


def block_sums(rows: np.ndarray, n: int, r: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Σ dt WᵀW, Σ dt Wᵀy)`` of compiled ticks' ``regression`` outputs ``√dt [W, y]``.

    With W stored row by row, the rows of a block stack into one (k·n, r)
    matrix A and one vector Y of k·n: the sums are ``AᵀA`` and ``AᵀY``, two
    BLAS calls on views, nothing copied.

    Args:
        rows: One output per tick, (k, n·r + n), C-contiguous.
        n: Joints.
        r: Base parameters.

    Returns:
        (r, r) and (r,).
    """
    count = len(rows)
    A = rows[:, : n * r].reshape(count * n, r)
    Y = rows[:, n * r :].reshape(count * n)
    with one_blas_thread():
        return A.T @ A, A.T @ Y


def excited(Q: np.ndarray, threshold: float) -> bool:
    """``λ_min(Q) ≥ λ̄`` (eq. 31), as ``Q − λ̄ I`` having a Cholesky factor (cheaper than eigh).

    LAPACK's ``dpotrf`` on the upper triangle of a copy: about 10 µs for
    r = 43, no more than the factorisation itself.
    """
    A = np.array(Q, dtype=float, order="F")
    A.flat[:: len(A) + 1] -= threshold
    with one_blas_thread():
        info = cholesky_factor()(A, lower=0, clean=0, overwrite_a=1)[1]
    return info == 0


@functools.cache
def cholesky_factor() -> Callable:
    """LAPACK's ``dpotrf`` (SciPy), imported when first used: ``import ilc_pin`` needs no SciPy."""
    from scipy.linalg.lapack import dpotrf

    libraries_loaded()  # SciPy's LAPACK has its own BLAS pool: limits cover it from now on
    return dpotrf


def lambda_min(Q: np.ndarray) -> float:
    """Smallest eigenvalue of the (symmetrised) window integral ``Q`` of eq. (33)."""
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0])
