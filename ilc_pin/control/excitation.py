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

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..errors import IlcPinError
from ..threads import one_blas_thread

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
        self._implicit: tuple[float, Excitation, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.reset(0.0, np.zeros((n, r)))

    def reset(self, t0: float, Y_p0: np.ndarray) -> None:
        """Start a trial at ``t0``: empty filters and window; the frozen data stays.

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
            tau_held: The torque the plant held since the last tick, (n,).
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
        self.record(t, dt * (W.T @ W), dt * (W.T @ self.y))

    def record(self, t: float, dQ: np.ndarray, dr: np.ndarray, count: int = 1) -> bool:
        """Add window samples ending at ``t`` (eq. 33); freeze ``Q_e, r_e`` once excited (eq. 32).

        Args:
            t: Time of the last sample [s].
            dQ: ``Σ dt WᵀW`` of the samples, shape (r, r).
            dr: ``Σ dt Wᵀy`` of the samples, shape (r,).
            count: Number of samples (ticks) summed in ``dQ, dr``.

        Returns:
            True if excitation was reached at this check.
        """
        self.window.push(dQ, dr, count)
        if t < self.next_check - TIME_TOLERANCE:
            return False
        self.next_check += self.check_period
        if not excited(self.window.Q, self.threshold):
            return False
        self.excitation = Excitation(t - self.t0, self.window.Q.copy(), self.window.r.copy())
        return True

    def blocks(self, dt: float) -> tuple[int, bool]:
        """How compiled ticks feed the window: ``(ticks per block, whole blocks?)``.

        A block ends at every excitation check; when the check period is a
        whole number of ticks that divides the window, the window takes each
        block's sums at once (:meth:`record_rows`), else tick by tick.
        """
        ticks = self.check_period / dt
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            return 1, False
        stride = int(round(ticks))
        return stride, self.window.length % stride == 0

    def record_rows(self, times: np.ndarray, rows: np.ndarray, dt: float, whole: bool) -> bool:
        """Window samples of consecutive compiled ticks, from their ``regression`` outputs.

        Args:
            times: Tick times [s], (k,).
            rows: One ``regression`` output ``[vec W, y]`` per tick, (k, n·r + n).
            dt: Control period [s].
            whole: Push the ticks as one block (see :meth:`blocks`).

        Returns:
            True if excitation was reached at a check among them.
        """
        n, r = self.n, self.r
        count = len(rows)
        W = rows[:, : n * r].reshape(count, r, n)  # Wᵀ of each tick (W is stored column-major)
        y = rows[:, n * r :]
        if whole:
            A = W.transpose(1, 0, 2).reshape(r, count * n)
            with one_blas_thread():  # the r × r product and the check, once per block
                return self.record(
                    times[-1], dt * (A @ A.T), dt * np.einsum("krn,kn->r", W, y), count
                )
        reached = False
        for i in range(count):
            reached |= self.record(times[i], dt * (W[i] @ W[i].T), dt * (W[i] @ y[i]))
        return reached

    def implicit_step(self, dt: float, gain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``((I + dt G Q_e)⁻¹, dt G r_e)`` for the diagonal ``G = K₂ Γ⁻¹`` (shape (r,)).

        The prediction-error term of eq. (34), ``−Γ⁻¹ K₂ (Q_e Ψ̂ − r_e)``, is
        linear in Ψ̂ and stiff (``Q_e`` grows with the excitation), so it is
        integrated implicitly: ``(I + dt G Q_e) Ψ̂⁺ = Ψ̂ + dt (… + G r_e)``,
        stable for any ``dt`` and with the same fixed point. Identity and 0
        before excitation.
        """
        e = self.excitation
        if e is None:
            return np.eye(self.r), np.zeros(self.r)
        cached = self._implicit  # one per period, excitation and gain: a trial reuses it
        if (
            cached is None
            or cached[1] is not e
            or abs(cached[0] - dt) > 1e-12 * dt
            or not np.array_equal(cached[2], gain)
        ):
            A = np.eye(self.r) + dt * gain[:, None] * e.Q_e
            cached = self._implicit = (dt, e, gain.copy(), np.linalg.inv(A), dt * gain * e.r_e)
        return cached[3], cached[4]

    def filter_values(self) -> dict[str, np.ndarray]:
        """The filters as the compiled update's state names them (after a first tick)."""
        if self.previous is None:
            raise IlcPinError("the controller has not ticked yet: no filter state to pack")
        Y_p, Y_b, tau_ext = self.previous
        return dict(
            W_p=self.W_p, W_b=self.W_b, y=self.y, Y_p_prev=Y_p, Y_b_prev=Y_b, tau_ext_prev=tau_ext
        )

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


def excited(Q: np.ndarray, threshold: float) -> bool:
    """``λ_min(Q) ≥ λ̄`` (eq. 31), as ``Q − λ̄ I`` having a Cholesky factor (cheaper than eigh)."""
    try:
        with one_blas_thread():
            np.linalg.cholesky(0.5 * (Q + Q.T) - threshold * np.eye(len(Q)))
    except np.linalg.LinAlgError:
        return False
    return True


def lambda_min(Q: np.ndarray) -> float:
    """Smallest eigenvalue of the (symmetrised) window integral ``Q`` of eq. (33)."""
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0])
