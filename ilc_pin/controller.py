"""Adaptive impedance controller with composite learning (paper §IV, DESIGN items 2–8).

The controller is written in the joint-space Slotine–Li form, which works for
square and redundant arms alike (DESIGN item 8). Symbols (``n`` joints,
``m`` task dimensions, ``r`` base parameters):

* task coordinates ``x = φ(q) − x₀`` (``x₀`` the task origin), ``ẋ = J q̇``;
* auxiliary filter ``ẋ_a = −Ω x_a + G' x_r + F' f_ext`` (eq. 16, corrected);
* impedance error ``ε = ẋ + Ξ x − x_a`` (eq. 18), reference velocity
  ``x_e = x_a − Ξ x``;
* joint reference velocity ``q̇_r = J⁺ x_e + N q̇₀`` with the Moore–Penrose
  ``J⁺ = Jᵀ (J Jᵀ)⁻¹``, ``N = I − J⁺ J`` and the posture term
  ``q̇₀ = −k₀ (q − q_rest)``; ``q̈_r`` is its exact time derivative, by
  CasADi's forward-mode AD along ``(q̇, ẋ_a)``;
* sliding variable ``s = q̇ − q̇_r``, so that ``J s = ε``;
* torque ``τ = Y(q, q̇, q̇_r, q̈_r) Ψ̂ − Jᵀ f_ext − Jᵀ K₁ J s − K_N s``; for a
  square ``J`` and ``K_N = 0`` this is ``Jᵀ u`` with the paper's eq. (27);
* update law ``Ψ̂̇ = −Γ⁻¹ (Yᵀ s + K₂ e_p)`` (eq. 34 in joint-space form) on
  the base parameters Ψ_b (DESIGN item 7), with the prediction error
  ``e_p = Q_e Ψ̂ − r_e`` (eq. 32, 35) built from the filtered regression
  ``W Ψ = y`` (eq. 29–30; DESIGN item 6, no accelerations):
  ``W = α (Y_p − W_p) − α e^{−αt} Y_p(0) + W_b``, ``y = φ * (τ + Jᵀ f_ext)``,
  ``Q(t) = ∫_{t−τ_d}^{t} WᵀW``, ``r(t) = ∫_{t−τ_d}^{t} Wᵀy`` (eq. 33, 35),
  frozen into ``Q_e, r_e`` at the first time ``T_e`` with
  ``λ_min(Q) ≥ λ̄`` (eq. 31–32).

With this law ``L = ½ sᵀ M s + ½ Ψ̃ᵀ Γ Ψ̃`` satisfies
``L̇ = −sᵀ (Jᵀ K₁ J + K_N) s − K₂ Ψ̃ᵀ Q_e Ψ̃ ≤ 0`` (eq. 36–37).

The paper leaves α, τ_d, λ̄ and Γ open; :class:`ControllerGains` documents
the defaults chosen here. The controller sees only ``q, q̇``, the measured
force, the reference and its own estimate: never the true parameters.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import IlcPinError, ParameterError
from .impedance import TargetImpedance, as_matrix, positive_definite
from .robot import Arm
from .symbolic import Evaluator, Regressors

TICK_VERSION = "2"
"""Bumped whenever :func:`build_tick` changes, so that cached ticks are rebuilt."""


@dataclass(frozen=True)
class ControllerGains:
    """Gains of :class:`AdaptiveImpedanceController`.

    Attributes:
        K1: Task-space damping ``K₁`` of eq. (27), scalar or (m, m) [N·s/m].
            The paper uses 1.
        K2: Weight ``K₂`` of the prediction error in eq. (34); 0 disables
            composite learning. The paper uses 1.
        adaptation: ``Γ⁻¹``, the adaptation rate, scalar or (r,) diagonal.
        null_damping: ``K_N``, damping of the null-space motion [N·m·s/rad];
            None means 0 for a square Jacobian and 1 for a redundant arm.
        posture_gain: ``k₀`` of the posture term ``q̇₀ = −k₀ (q − q_rest)`` [1/s].
        alpha: Cut-off ``α`` of the low-pass ``α / (s + α)`` of eq. (29) [1/s].
        window: Length ``τ_d`` of the sliding window of eq. (33) [s].
        excitation_threshold: ``λ̄``: excitation is reached when
            ``λ_min(Q) ≥ λ̄``.
        excitation_check_period: How often ``λ_min(Q)`` is computed [s].
        rate: Control rate [Hz] (the plant holds each torque for ``1 / rate``).
        estimate_radius: ``ρ`` of the set the estimate is kept in,
            ``(Ψ̂ − Ψ̂₀)ᵀ Γ (Ψ̂ − Ψ̂₀) ≤ ρ² γ̄`` (``γ̄`` the mean of Γ's
            diagonal, so for a scalar Γ it is the ball ``|Ψ̂ − Ψ̂₀| ≤ ρ``);
            None means ``100 · max(|Ψ̂₀|, 1)``: a guard against divergence,
            not a prior. See
            :meth:`AdaptiveImpedanceController.project`.
    """

    K1: float | np.ndarray = 1.0
    K2: float = 1.0
    adaptation: float | np.ndarray = 1.0
    null_damping: float | None = None
    posture_gain: float = 1.0
    alpha: float = 10.0
    window: float = 1.0
    excitation_threshold: float = 1e-2
    excitation_check_period: float = 0.02
    rate: float = 1000.0
    estimate_radius: float | None = None

    def __post_init__(self) -> None:
        positive = {
            "rate": self.rate,
            "alpha": self.alpha,
            "window": self.window,
            "excitation_check_period": self.excitation_check_period,
            "estimate_radius": 1.0 if self.estimate_radius is None else self.estimate_radius,
        }
        for name, value in positive.items():
            if not value > 0:
                raise IlcPinError(f"controller {name} must be positive, got {value}")
        non_negative = {
            "K2": self.K2,
            "posture_gain": self.posture_gain,
            "null_damping": self.null_damping or 0.0,
            "excitation_threshold": self.excitation_threshold,
        }
        for name, value in non_negative.items():
            if not value >= 0:
                raise IlcPinError(f"controller {name} must be >= 0, got {value}")
        if not np.all(np.asarray(self.adaptation, dtype=float) > 0):
            raise IlcPinError(
                f"controller adaptation (Γ⁻¹) must be positive, got {self.adaptation}: "
                "a non-positive rate makes the estimate diverge"
            )
        K1 = np.asarray(self.K1, dtype=float)
        if not np.all(np.isfinite(K1)) or (K1.ndim < 2 and np.any(K1 <= 0)):
            raise IlcPinError(f"controller K1 must be positive definite, got {self.K1}")


def build_tick(reg: Regressors, n: int, m: int) -> ca.Function:
    """The algebra of one controller tick as a CasADi function.

    Inputs: ``q, dq`` (n), ``f, x_r, x_a, origin`` (m), ``psi`` (r),
    ``q_rest`` (n), ``gains`` = ``[vec Ξ, vec Ω, vec G', vec F', vec K₁,
    vec K_N, k₀]``. Outputs: ``tau`` (n, before saturation), ``eps`` (m),
    ``s`` (n), ``dx_a`` (m), ``Y`` (n, r), ``Y_p`` (n, r), ``Y_b`` (n, r),
    ``J`` (m, n), ``x`` (m), ``dx`` (m), ``qdot_r`` (n), ``qddot_r`` (n).
    """
    r = reg.n_base
    q, dq, q_rest = (ca.SX.sym(k, n) for k in ("q", "dq", "q_rest"))
    f, x_r, x_a, origin = (ca.SX.sym(k, m) for k in ("f", "x_r", "x_a", "origin"))
    psi = ca.SX.sym("psi", r)
    gains = ca.SX.sym("gains", 5 * m * m + n * n + 1)
    blocks = [ca.reshape(gains[i * m * m : (i + 1) * m * m], m, m) for i in range(5)]
    Xi, Omega, G_prime, F_prime, K1 = blocks
    K_N = ca.reshape(gains[5 * m * m : 5 * m * m + n * n], n, n)
    k0 = gains[-1]

    x = reg.symbolic_function("task_position")(q) - origin
    J = reg.symbolic_function("task_jacobian")(q)
    dx = ca.mtimes(J, dq)
    dx_a = -ca.mtimes(Omega, x_a) + ca.mtimes(G_prime, x_r) + ca.mtimes(F_prime, f)  # eq. (16)
    eps = dx + ca.mtimes(Xi, x) - x_a  # eq. (18)
    x_e = x_a - ca.mtimes(Xi, x)  # x_e = ẋ − ε
    J_pinv = ca.solve(ca.mtimes(J, J.T), J).T  # Jᵀ (J Jᵀ)⁻¹
    N = ca.SX.eye(n) - ca.mtimes(J_pinv, J)
    qdot_0 = -k0 * (q - q_rest)
    qdot_r = ca.mtimes(J_pinv, x_e) + ca.mtimes(N, qdot_0)  # DESIGN item 8
    qddot_r = ca.jtimes(qdot_r, ca.vertcat(q, x_a), ca.vertcat(dq, dx_a))  # exact d/dt
    s = dq - qdot_r
    Y = reg.symbolic_function("slotine_li_base")(q, dq, qdot_r, qddot_r)
    tau = (
        ca.mtimes(Y, psi)
        - ca.mtimes(J.T, f)
        - ca.mtimes(J.T, ca.mtimes(K1, ca.mtimes(J, s)))
        - ca.mtimes(K_N, s)
    )
    Y_p = reg.symbolic_function("momentum_base")(q, dq)
    Y_b = reg.symbolic_function("filtered_bias_base")(q, dq)
    return ca.Function(
        "controller_tick",
        [q, dq, f, x_r, x_a, origin, psi, q_rest, gains],
        [tau, eps, s, dx_a, Y, Y_p, Y_b, J, x, dx, qdot_r, qddot_r],
        ["q", "dq", "f", "x_r", "x_a", "origin", "psi", "q_rest", "gains"],
        ["tau", "eps", "s", "dx_a", "Y", "Y_p", "Y_b", "J", "x", "dx", "qdot_r", "qddot_r"],
    )


@dataclass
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
class _Window:
    """Sliding-window integrals ``Q = ∫ WᵀW``, ``r = ∫ Wᵀy`` over the last τ_d seconds."""

    length: int
    Q: np.ndarray
    r: np.ndarray
    samples: deque = field(default_factory=deque)

    def push(self, W: np.ndarray, y: np.ndarray, dt: float) -> None:
        dQ, dr = dt * (W.T @ W), dt * (W.T @ y)
        self.Q += dQ
        self.r += dr
        self.samples.append((dQ, dr))
        if len(self.samples) > self.length:
            old_Q, old_r = self.samples.popleft()
            self.Q -= old_Q
            self.r -= old_r


class AdaptiveImpedanceController:
    """The adaptive impedance controller of paper §IV for any arm.

    Args:
        arm: The arm: only its kinematics, regressor structure and effort
            limits are used, never its inertial parameters.
        impedance: Target impedance (eq. 6) of the task dimension.
        initial_parameters: The controller's initial estimate: the full π̂
            (10 per body) or base parameters Ψ̂_b.
        gains: Controller gains.
        origin: Task origin ``x₀`` [m], shape (m,); default 0 (world frame).
        regressors: Regressors to use; default ``arm.regressors()``.

    Attributes (readable state, updated by :meth:`step`):
        psi: Base-parameter estimate Ψ̂_b, shape (r,).
        eps: Impedance error ε, shape (m,).
        s: Joint sliding variable, shape (n,).
        x, xdot: Task position and velocity, shape (m,).
        x_a: Auxiliary filter state, shape (m,).
        tau: Last torque sent (after saturation), shape (n,).
        tick_function: The CasADi function of one tick (see :func:`build_tick`).
        gain_vector: Its ``gains`` input for this controller.
        saturated: Whether the last torque hit an effort limit.
        sensor_fault: Whether the last force sample was not finite (NaN or
            inf). The controller then uses the last finite force (zero before
            the first), so the torque stays a feedback of ``q, q̇``, and the
            estimate does not learn from that sample.
        projected: Ticks of this trial at which :meth:`project` pulled the
            estimate back.
        excitation: The frozen excitation data, or None before ``T_e``.
    """

    def __init__(
        self,
        arm: Arm,
        impedance: TargetImpedance,
        initial_parameters: np.ndarray,
        gains: ControllerGains | None = None,
        origin: np.ndarray | None = None,
        regressors: Regressors | None = None,
    ):
        self.gains = gains or ControllerGains()
        g = self.gains
        if impedance.dim != arm.task_dim:
            raise IlcPinError(
                f"the impedance is {impedance.dim}-dimensional but the arm's task "
                f"{arm.task!r} has {arm.task_dim} dimensions"
            )
        self.n, self.m = arm.nv, arm.task_dim
        self.reg = regressors or arm.regressors()
        self.r = self.reg.n_base
        self.impedance = impedance
        self.dt = 1.0 / g.rate
        self.origin = np.zeros(self.m) if origin is None else np.asarray(origin, dtype=float)
        self.effort_limit = np.where(arm.effort_limit > 0, arm.effort_limit, np.inf)
        self.psi_initial = self._as_base(initial_parameters)
        self.adaptation = self._adaptation_vector(g.adaptation)
        radius = g.estimate_radius
        if radius is None:
            radius = 100.0 * max(float(np.linalg.norm(self.psi_initial)), 1.0)
        self.estimate_radius = float(radius)
        self._metric = (1.0 / self.adaptation) / np.mean(1.0 / self.adaptation)  # Γ / γ̄
        K_N = g.null_damping if g.null_damping is not None else (1.0 if arm.is_redundant else 0.0)
        self.gain_vector = np.concatenate(
            [
                impedance.Xi.ravel(order="F"),
                impedance.Omega.ravel(order="F"),
                impedance.G_prime.ravel(order="F"),
                impedance.F_prime.ravel(order="F"),
                positive_definite(g.K1, self.m, "K1").ravel(order="F"),
                as_matrix(K_N, self.n, "null_damping").ravel(order="F"),
                [g.posture_gain],
            ]
        )
        self.tick_function = self.reg.derived_function(
            f"controller_tick_v{TICK_VERSION}", lambda: build_tick(self.reg, self.n, self.m)
        )
        self._tick = Evaluator(self.tick_function)
        self._omega_eig = np.linalg.eig(impedance.Omega)
        self.psi = self.psi_initial.copy()
        self.excitation: Excitation | None = None
        self.q_rest = np.zeros(self.n)
        self.reset(np.zeros(self.n), np.zeros(self.n))

    # ------------------------------------------------------------- set-up

    def _as_base(self, parameters: np.ndarray) -> np.ndarray:
        p = np.asarray(parameters, dtype=float).ravel()
        if p.size == self.reg.n_params:
            return self.reg.base.project(p)
        if p.size == self.r:
            return p.copy()
        raise ParameterError(
            f"initial parameters must have {self.reg.n_params} entries (full π) or "
            f"{self.r} (base Ψ_b); got {p.size}"
        )

    def _adaptation_vector(self, adaptation: float | np.ndarray) -> np.ndarray:
        a = np.asarray(adaptation, dtype=float)
        if a.ndim == 0:
            a = np.full(self.r, float(a))
        if a.shape != (self.r,) or np.any(a <= 0):
            raise IlcPinError(
                f"adaptation (Γ⁻¹) must be a positive scalar or ({self.r},) vector; "
                f"got {np.asarray(adaptation).tolist()}"
            )
        return a

    @property
    def Gamma(self) -> np.ndarray:
        """The adaptation gain Γ of the Lyapunov function (DESIGN item 3), shape (r, r)."""
        return np.diag(1.0 / self.adaptation)

    def reset(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        t: float = 0.0,
        keep_estimate: bool = True,
        keep_excitation: bool = True,
        q_rest: np.ndarray | None = None,
    ) -> None:
        """Start a trial at ``(q, q̇)``.

        The auxiliary filter starts at ``x_a = ẋ + Ξ x`` so that ε(0) = 0; the
        regression filters and the sliding window start empty.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            t: Trial start time [s].
            keep_estimate: Keep Ψ̂ from the previous trial (else restart from
                the initial estimate).
            keep_excitation: Keep the frozen ``Q_e, r_e`` of an earlier trial,
                so the prediction-error term acts from the start.
            q_rest: Rest posture of the null-space term; default ``q``.
        """
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        if not keep_estimate:
            self.psi = self.psi_initial.copy()
        if not keep_excitation:
            self.excitation = None
        self.q_rest = q.copy() if q_rest is None else np.asarray(q_rest, dtype=float)
        self.x = self.reg.task_position(q) - self.origin
        self.xdot = self.reg.task_jacobian(q) @ dq
        self.x_a = self.xdot + self.impedance.Xi @ self.x
        self.eps = np.zeros(self.m)
        self.s = np.zeros(self.n)
        self.tau = np.zeros(self.n)
        self.tau_unsaturated = np.zeros(self.n)
        self.saturated = False
        self.sensor_fault = False
        self.projected = 0
        self._last_force = np.zeros(self.m)
        self._t = float(t)
        self._t0 = float(t)
        self._x_a_input = self.impedance.Omega @ self.x_a  # ẋ_a = 0 until the first tick
        self._psi_rate = np.zeros(self.r)
        self._implicit: tuple[float, np.ndarray, np.ndarray] | None = None
        self._W_p = np.zeros((self.n, self.r))
        self._W_b = np.zeros((self.n, self.r))
        self._y = np.zeros(self.n)
        self._Y_p0 = self.reg.momentum_base(q, dq)
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._window = _Window(
            max(1, round(self.gains.window / self.dt)),
            np.zeros((self.r, self.r)),
            np.zeros(self.r),
        )
        self._next_check = float(t)

    def snapshot(self) -> tuple[np.ndarray, Excitation | None]:
        """What a trial may change and a failed trial must undo: Ψ̂ and the excitation data."""
        return self.psi.copy(), self.excitation

    def restore(self, snapshot: tuple[np.ndarray, Excitation | None]) -> None:
        """Undo a trial: restore Ψ̂ and the excitation data from :meth:`snapshot`."""
        self.psi = snapshot[0].copy()
        self.excitation = snapshot[1]
        self._implicit = None

    # --------------------------------------------------------------- tick

    def _propagate(self, dt: float) -> None:
        """Advance x_a exactly (its input held) and Ψ̂ by one step of eq. (34), from the last tick.

        The regressor term ``−Γ⁻¹ Yᵀ s`` is integrated explicitly; the
        prediction-error term ``−Γ⁻¹ K₂ (Q_e Ψ̂ − r_e)`` is linear in Ψ̂ and
        stiff (``Q_e`` grows with the excitation), so it is integrated
        implicitly: ``(I + dt Γ⁻¹ K₂ Q_e) Ψ̂⁺ = Ψ̂ + dt (−Γ⁻¹ Yᵀ s + Γ⁻¹ K₂ r_e)``,
        stable for any ``dt`` and with the same fixed point.
        """
        omega, V = self._omega_eig
        decay = np.exp(-omega * dt)
        Vinv_x = np.linalg.solve(V, self.x_a)
        Vinv_u = np.linalg.solve(V, self._x_a_input)
        self.x_a = np.real(V @ (decay * Vinv_x + (1 - decay) / omega * Vinv_u))
        rhs = self.psi + dt * self._psi_rate
        if self.excitation is None or self.gains.K2 == 0:
            self.psi = self.project(rhs)
            return
        if self._implicit is None or self._implicit[0] != dt:
            gain = self.gains.K2 * self.adaptation[:, None]
            A = np.eye(self.r) + dt * gain * self.excitation.Q_e
            self._implicit = (dt, np.linalg.inv(A), dt * gain[:, 0] * self.excitation.r_e)
        _, A_inv, b = self._implicit
        self.psi = self.project(A_inv @ (rhs + b))

    def project(self, psi: np.ndarray) -> np.ndarray:
        """``Ψ̂`` brought back into the set ``(Ψ̂ − Ψ̂₀)ᵀ Γ (Ψ̂ − Ψ̂₀) ≤ ρ² γ̄``.

        The set is a Γ-ellipsoid, so this is the projection in the Γ metric
        (a radial pull towards Ψ̂₀). A projection onto a convex set is
        non-expansive in its metric: when the true Ψ is in the set, it never
        increases ``Ψ̃ᵀ Γ Ψ̃``, so the Lyapunov argument of eq. (36–37) still
        holds, and a diverging adaptation (noise, too large Γ⁻¹) stays bounded.
        """
        d = psi - self.psi_initial
        size = float(np.sqrt(d @ (self._metric * d)))
        if size <= self.estimate_radius:
            return psi
        self.projected += 1
        return self.psi_initial + d * (self.estimate_radius / size)

    def step(
        self, t: float, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray, x_r: np.ndarray
    ) -> np.ndarray:
        """One control tick: the torque to apply until the next tick.

        Args:
            t: Time [s]; must not decrease.
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            f_ext: Measured task-space force on the end effector, shape (m,).
            x_r: Reference ``x_r(t)`` of the target impedance, shape (m,).

        Returns:
            Joint torques, saturated at the URDF effort limits, shape (n,).
        """
        dt = t - self._t
        if dt < 0:
            raise IlcPinError(f"time went backwards: step at t = {t} after t = {self._t}")
        if dt > 0:
            self._propagate(dt)
        f_ext = np.asarray(f_ext, dtype=float)
        self.sensor_fault = not bool(np.all(np.isfinite(f_ext)))
        if self.sensor_fault:  # hold the last finite force; the estimate skips this sample
            f_ext = self._last_force
        self._last_force = f_ext
        x_r = np.asarray(x_r, dtype=float)
        tau, eps, s, _, Y, Y_p, Y_b, J, x, dx, _, _ = self._tick(
            q, dq, f_ext, x_r, self.x_a, self.origin, self.psi, self.q_rest, self.gain_vector
        )
        tau_ext = J.T @ f_ext
        self._update_regression(t, dt, Y_p, Y_b, tau_ext)
        # eq. (34) without K₂ e_p (see _propagate)
        self._psi_rate = np.zeros(self.r) if self.sensor_fault else -self.adaptation * (Y.T @ s)
        self._x_a_input = self.impedance.G_prime @ x_r + self.impedance.F_prime @ f_ext
        tau_sat = np.clip(tau, -self.effort_limit, self.effort_limit)
        self.saturated = bool(np.any(tau_sat != tau))
        self.tau_unsaturated = tau
        self.tau = tau_sat
        self.eps, self.s, self.x, self.xdot = eps, s, x, dx
        self._previous = (Y_p, Y_b, tau_ext)
        self._t = t
        return tau_sat

    def _update_regression(
        self, t: float, dt: float, Y_p: np.ndarray, Y_b: np.ndarray, tau_ext: np.ndarray
    ) -> None:
        """Filters, filtered regression W, y (eq. 29–30), window (eq. 33, 35), T_e (eq. 32)."""
        alpha = self.gains.alpha
        if self._previous is not None and dt > 0:
            a = np.exp(-alpha * dt)
            Y_p_prev, Y_b_prev, tau_ext_prev = self._previous
            # trapezoidal inputs, except the torque, which is held (ZOH) over the interval
            self._W_p = a * self._W_p + (1 - a) * 0.5 * (Y_p_prev + Y_p)
            self._W_b = a * self._W_b + (1 - a) * 0.5 * (Y_b_prev + Y_b)
            self._y = a * self._y + (1 - a) * (self.tau + 0.5 * (tau_ext_prev + tau_ext))
        if self.excitation is not None or dt == 0:
            return  # Q_e, r_e are frozen (or no time has passed): nothing to integrate
        decay = np.exp(-alpha * (t - self._t0))
        W = alpha * (Y_p - self._W_p) - alpha * decay * self._Y_p0 + self._W_b
        self._window.push(W, self._y, dt)
        if t >= self._next_check:
            self._next_check = t + self.gains.excitation_check_period
            Q = self._window.Q
            if _lambda_min(Q) >= self.gains.excitation_threshold:
                self.excitation = Excitation(t - self._t0, Q.copy(), self._window.r.copy())
                self._implicit = None

    @property
    def prediction_error(self) -> np.ndarray:
        """``e_p = Q_e Ψ̂ − r_e`` (zero before excitation), shape (r,)."""
        if self.excitation is None:
            return np.zeros(self.r)
        return self.excitation.Q_e @ self.psi - self.excitation.r_e

    @property
    def excitation_level(self) -> float:
        """``λ_min(Q)`` of the current window (of ``Q_e`` once frozen)."""
        return _lambda_min(self._window.Q if self.excitation is None else self.excitation.Q_e)


def _lambda_min(Q: np.ndarray) -> float:
    """Smallest eigenvalue of the (symmetrised) window integral ``Q`` of eq. (33)."""
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0])
