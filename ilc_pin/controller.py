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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import IlcPinError, ParameterError
from .impedance import TargetImpedance, as_matrix, positive_definite
from .robot import Arm
from .symbolic import Evaluator, Kernel, Regressors
from .trajectory import vectorised

TICK_VERSION = "3"
"""Bumped whenever :func:`build_tick` or :func:`build_update` changes, so caches are rebuilt."""

_TIME_TOLERANCE = 1e-9
"""Clock jitter [s] below which a tick counts as on time for an excitation check."""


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
        excitation_check_period: How often ``λ_min(Q)`` is computed [s]: at the
            multiples of this period after the trial's start.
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


class Layout:
    """Named slices of a flat vector: a controller state or a parameter vector.

    Matrices are stored column-major, as CasADi reads them.

    Args:
        sizes: ``(name, number of entries)`` in order.
    """

    def __init__(self, sizes: list[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in sizes:
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def split(self, vector: ca.SX) -> dict[str, ca.SX]:
        """The named pieces of a symbolic vector."""
        return {k: vector[sl] for k, sl in self.slices.items()}

    def pack(self, values: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """A vector from named values (matrices flattened column-major)."""
        out = np.zeros(self.size)
        for k, sl in self.slices.items():
            out[sl] = np.asarray(values[k], dtype=float).ravel(order="F")
        return out


def state_layout(n: int, m: int, r: int, regression: bool) -> Layout:
    """The controller state carried from tick to tick by :func:`build_update`.

    The lean state (``regression=False``) is a prefix of the full one: after
    excitation the regression filters are no longer needed (eq. 32 freezes
    ``Q_e, r_e``), so the lean update drops them.
    """
    sizes = [
        ("x_a", m),
        ("x_a_input", m),  # G' x_r + F' f of the last tick, held until the next
        ("psi", r),
        ("psi_rate", r),  # −Γ⁻¹ Yᵀ s of the last tick
        ("tau", n),  # the torque held since the last tick (saturated)
        ("last_force", m),  # the last finite force sample
    ]
    if regression:
        sizes += [
            ("W_p", n * r),
            ("W_b", n * r),
            ("y", n),
            ("Y_p_prev", n * r),
            ("Y_b_prev", n * r),
            ("tau_ext_prev", n),
        ]
    return Layout(sizes)


def parameter_layout(n: int, m: int, r: int) -> Layout:
    """The constants of :func:`build_update` for one fixed-rate run."""
    return Layout(
        [
            ("origin", m),
            ("q_rest", n),
            ("gains", 5 * m * m + n * n + 1),  # see build_tick
            ("Phi", m * m),  # x_a ← Φ x_a + Γ_u u: eq. (16) over one period, input held
            ("Gamma_u", m * m),
            ("A_inv", r * r),  # implicit prediction-error step, identity before T_e
            ("b", r),
            ("psi0", r),
            ("metric", r),
            ("radius", 1),
            ("effort", n),
            ("adaptation", r),
            ("G_prime", m * m),
            ("F_prime", m * m),
            ("dt", 1),
            ("filter_decay", 1),  # e^{−α dt}
            ("alpha", 1),
            ("t0", 1),
            ("Y_p0", n * r),
        ]
    )


UPDATE_OUTPUTS = ("eps", "s", "x", "dx", "psi", "saturated", "sensor_fault", "projected")
"""The per-tick record of :func:`build_update`, in the order of its ``record`` output."""


def record_layout(n: int, m: int, r: int) -> Layout:
    """The ``record`` output of :func:`build_update`."""
    sizes = dict(eps=m, s=n, x=m, dx=m, psi=r, saturated=1, sensor_fault=1, projected=1)
    return Layout([(k, sizes[k]) for k in UPDATE_OUTPUTS])


def build_update(reg: Regressors, n: int, m: int, regression: bool) -> ca.Function:
    """One fixed-rate controller tick as a CasADi function of the controller state.

    The same law as :meth:`AdaptiveImpedanceController.tick`, from the second
    tick of a run on (the first has nothing to propagate): propagate ``x_a``
    (eq. 16) and Ψ̂ (eq. 34, its prediction-error part implicit), project
    Ψ̂, take the tick of :func:`build_tick`, update the regression filters
    (eq. 29–30, ``regression=True`` only) and saturate.

    Inputs: ``t``, ``q, dq`` (n), ``f`` (m, measured), ``x_r`` (m), ``state``
    (:func:`state_layout`), ``params`` (:func:`parameter_layout`).
    Outputs: ``next_state``, ``tau`` (n, saturated), ``record``
    (:func:`record_layout`) and, with ``regression``, ``regression`` =
    ``[vec W, y]`` (n·r + n), the sample of the window integrals (eq. 33).
    """
    r = reg.n_base
    states, params = state_layout(n, m, r, regression), parameter_layout(n, m, r)
    t = ca.SX.sym("t")
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    f, x_r = ca.SX.sym("f", m), ca.SX.sym("x_r", m)
    z, p = ca.SX.sym("state", states.size), ca.SX.sym("params", params.size)
    S, P = states.split(z), params.split(p)

    def square(v: ca.SX, k: int) -> ca.SX:
        return ca.reshape(v, k, k)

    dt = P["dt"]
    x_a = ca.mtimes(square(P["Phi"], m), S["x_a"]) + ca.mtimes(
        square(P["Gamma_u"], m), S["x_a_input"]
    )
    psi_next = ca.mtimes(square(P["A_inv"], r), S["psi"] + dt * S["psi_rate"] + P["b"])  # eq. (34)
    d = psi_next - P["psi0"]
    size = ca.sqrt(ca.dot(d, P["metric"] * d))
    projected = size > P["radius"]
    psi = ca.if_else(
        projected, P["psi0"] + d * (P["radius"] / ca.fmax(size, P["radius"])), psi_next
    )
    finite = ca.SX(1)
    for i in range(m):
        finite = ca.logic_and(finite, ca.fabs(f[i]) < ca.inf)
    f_used = ca.if_else(finite, f, S["last_force"])
    tick = build_tick(reg, n, m)
    tau_raw, eps, s, _, Y, Y_p, Y_b, J, x, dx, _, _ = tick(
        q, dq, f_used, x_r, x_a, P["origin"], psi, P["q_rest"], P["gains"]
    )
    tau_ext = ca.mtimes(J.T, f_used)
    psi_rate = ca.if_else(finite, -P["adaptation"] * ca.mtimes(Y.T, s), ca.SX.zeros(r))
    x_a_input = ca.mtimes(square(P["G_prime"], m), x_r) + ca.mtimes(square(P["F_prime"], m), f_used)
    tau = ca.fmin(ca.fmax(tau_raw, -P["effort"]), P["effort"])
    saturated = ca.SX(0)
    for i in range(n):
        saturated = ca.logic_or(saturated, tau[i] != tau_raw[i])
    nxt = dict(x_a=x_a, x_a_input=x_a_input, psi=psi, psi_rate=psi_rate, tau=tau, last_force=f_used)
    if regression:
        a = P["filter_decay"]
        W_p = a * ca.reshape(S["W_p"], n, r) + (1 - a) * 0.5 * (
            ca.reshape(S["Y_p_prev"], n, r) + Y_p
        )
        W_b = a * ca.reshape(S["W_b"], n, r) + (1 - a) * 0.5 * (
            ca.reshape(S["Y_b_prev"], n, r) + Y_b
        )
        y = a * S["y"] + (1 - a) * (S["tau"] + 0.5 * (S["tau_ext_prev"] + tau_ext))  # τ held (ZOH)
        alpha = P["alpha"]
        decay = ca.exp(-alpha * (t - P["t0"]))
        W = alpha * (Y_p - W_p) - alpha * decay * ca.reshape(P["Y_p0"], n, r) + W_b  # eq. (30)
        nxt.update(
            W_p=ca.vec(W_p), W_b=ca.vec(W_b), y=y, Y_p_prev=ca.vec(Y_p), Y_b_prev=ca.vec(Y_b)
        )
        nxt.update(tau_ext_prev=tau_ext)
    record = dict(
        eps=eps,
        s=s,
        x=x,
        dx=dx,
        psi=psi,
        saturated=saturated,
        sensor_fault=1 - finite,
        projected=projected,
    )
    names_in = ["t", "q", "dq", "f", "x_r", "state", "params"]
    names_out = ["next_state", "tau", "record"]
    outs = [
        ca.vertcat(*(nxt[k] for k in states.slices)),
        tau,
        ca.vertcat(*(record[k] for k in UPDATE_OUTPUTS)),
    ]
    if regression:
        outs.append(ca.vertcat(ca.vec(W), y))
        names_out.append("regression")
    return ca.Function(
        "controller_update" + ("_regression" if regression else ""),
        [t, q, dq, f, x_r, z, p],
        outs,
        names_in,
        names_out,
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
    """Sliding-window integrals ``Q = ∫ WᵀW``, ``r = ∫ Wᵀy`` over the last ``length`` samples.

    Samples come one at a time or as blocks (a block's sums and its sample
    count); a block leaves the window whole, so blocks must tile ``length``.
    """

    length: int
    Q: np.ndarray
    r: np.ndarray
    blocks: deque = field(default_factory=deque)
    count: int = 0

    def push(self, dQ: np.ndarray, dr: np.ndarray, count: int = 1) -> None:
        self.Q += dQ
        self.r += dr
        self.blocks.append((dQ, dr, count))
        self.count += count
        while self.count - self.blocks[0][2] >= self.length:
            old_Q, old_r, old_count = self.blocks.popleft()
            self.Q -= old_Q
            self.r -= old_r
            self.count -= old_count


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
        self._next_check = float(t) + self.gains.excitation_check_period
        self._run: _FixedRateRun | None = None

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
        if self._implicit is None or abs(self._implicit[0] - dt) > 1e-12 * dt:
            self._implicit = (dt, *self._implicit_step(dt))
        _, A_inv, b = self._implicit
        self.psi = self.project(A_inv @ (rhs + b))

    def _implicit_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``((I + dt Γ⁻¹ K₂ Q_e)⁻¹, dt Γ⁻¹ K₂ r_e)`` of the implicit prediction-error step."""
        assert self.excitation is not None
        gain = self.gains.K2 * self.adaptation[:, None]
        A = np.eye(self.r) + dt * gain * self.excitation.Q_e
        return np.linalg.inv(A), dt * gain[:, 0] * self.excitation.r_e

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

    def tick(
        self, t: float, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray, x_r: np.ndarray
    ) -> np.ndarray:
        """One control tick at any time ``t``: the torque to apply until the next tick.

        The reference implementation, in NumPy around the CasADi tick of
        :func:`build_tick`; ticks may come at any times. For a fixed-rate loop,
        :meth:`step` computes the same with one compiled call; a tick after
        steps continues from where they left the controller.

        Args:
            t: Time [s]; must not decrease.
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            f_ext: Measured task-space force on the end effector, shape (m,).
            x_r: Reference ``x_r(t)`` of the target impedance, shape (m,).

        Returns:
            Joint torques, saturated at the URDF effort limits, shape (n,).
        """
        if self._run is not None:  # take the state back from the compiled steps
            self._run.finish()
            self._run = None
        return self._reference_tick(t, q, dq, f_ext, x_r)

    def _reference_tick(
        self, t: float, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray, x_r: np.ndarray
    ) -> np.ndarray:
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
        self.tau = tau_sat
        self.eps, self.s, self.x, self.xdot = eps, s, x, dx
        self._previous = (Y_p, Y_b, tau_ext)
        self._t = t
        return tau_sat

    # ---------------------------------------------------- fixed-rate, compiled

    def update_function(self, regression: bool) -> ca.Function:
        """The compiled (or VM) :func:`build_update` of this arm, cached on disk."""
        kind = "regression" if regression else "lean"
        return self.reg.derived_function(
            f"controller_update_v{TICK_VERSION}_{kind}",
            lambda: build_update(self.reg, self.n, self.m, regression),
        )

    def state_vector(self, regression: bool) -> np.ndarray:
        """The state of the last tick as :func:`state_layout` packs it."""
        if self._previous is None:
            raise IlcPinError("the controller has not ticked yet: nothing to pack")
        Y_p, Y_b, tau_ext = self._previous
        values = dict(
            x_a=self.x_a,
            x_a_input=self._x_a_input,
            psi=self.psi,
            psi_rate=self._psi_rate,
            tau=self.tau,
            last_force=self._last_force,
            W_p=self._W_p,
            W_b=self._W_b,
            y=self._y,
            Y_p_prev=Y_p,
            Y_b_prev=Y_b,
            tau_ext_prev=tau_ext,
        )
        return state_layout(self.n, self.m, self.r, regression).pack(values)

    def load_state(self, state: np.ndarray, record: np.ndarray, t: float, projected: int) -> None:
        """Take over the state left by compiled ticks (:meth:`state_vector`'s inverse).

        Args:
            state: The state after the last tick, full or lean.
            record: That tick's record (:func:`record_layout`).
            t: That tick's time [s].
            projected: Ticks of those at which the estimate was projected.
        """
        n, m, r = self.n, self.m, self.r
        regression = state.size == state_layout(n, m, r, True).size
        S = {k: state[sl] for k, sl in state_layout(n, m, r, regression).slices.items()}
        R = {k: record[sl] for k, sl in record_layout(n, m, r).slices.items()}
        self.x_a, self._x_a_input = S["x_a"].copy(), S["x_a_input"].copy()
        self.psi, self._psi_rate = S["psi"].copy(), S["psi_rate"].copy()
        self.tau, self._last_force = S["tau"].copy(), S["last_force"].copy()
        if regression:
            self._W_p = S["W_p"].reshape(r, n).T.copy()
            self._W_b = S["W_b"].reshape(r, n).T.copy()
            self._y = S["y"].copy()
            self._previous = (
                S["Y_p_prev"].reshape(r, n).T.copy(),
                S["Y_b_prev"].reshape(r, n).T.copy(),
                S["tau_ext_prev"].copy(),
            )
        self.eps, self.s = R["eps"].copy(), R["s"].copy()
        self.x, self.xdot = R["x"].copy(), R["dx"].copy()
        self.saturated = bool(R["saturated"][0])
        self.sensor_fault = bool(R["sensor_fault"][0])
        self.projected += projected
        self._t = t

    def parameter_vector(self) -> np.ndarray:
        """The constants of :func:`build_update` for this controller at its rate."""
        dt = self.dt
        omega, V = self._omega_eig
        decay = np.exp(-omega * dt)
        V_inv = np.linalg.inv(V)
        A_inv, b = np.eye(self.r), np.zeros(self.r)
        if self.excitation is not None and self.gains.K2 != 0:
            A_inv, b = self._implicit_step(dt)
        values = dict(
            origin=self.origin,
            q_rest=self.q_rest,
            gains=self.gain_vector,
            Phi=np.real(V @ np.diag(decay) @ V_inv),
            Gamma_u=np.real(V @ np.diag((1 - decay) / omega) @ V_inv),
            A_inv=A_inv,
            b=b,
            psi0=self.psi_initial,
            metric=self._metric,
            radius=self.estimate_radius,
            effort=self.effort_limit,
            adaptation=self.adaptation,
            G_prime=self.impedance.G_prime,
            F_prime=self.impedance.F_prime,
            dt=dt,
            filter_decay=np.exp(-self.gains.alpha * dt),
            alpha=self.gains.alpha,
            t0=self._t0,
            Y_p0=self._Y_p0,
        )
        return parameter_layout(self.n, self.m, self.r).pack(values)

    def start(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        reference: Callable[[float], np.ndarray],
        t: float = 0.0,
        **reset: bool | np.ndarray | None,
    ) -> None:
        """Begin a fixed-rate run at ``(q, q̇)`` for :meth:`step`: reset and take the reference.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            reference: ``x_r(t)`` of the target impedance (a trajectory or any
                callable; sampled ahead in blocks).
            t: Time of the first step [s].
            reset: Keyword arguments of :meth:`reset` (``keep_estimate``...).
        """
        self.reset(q, dq, t, **reset)  # type: ignore[arg-type]
        self._run = _FixedRateRun(self, reference, t)

    def step(self, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray) -> np.ndarray:
        """One tick of the fixed-rate run begun by :meth:`start`: ``τ`` for the next ``1 / rate``.

        Computes what :meth:`tick` computes at ``t = t₀ + k / rate``, in one
        compiled call (the first tick, which has nothing to propagate, runs
        :meth:`tick`). Between steps the readable state (``psi``, ``eps``,
        ``s``, ``x``...) is that of the last step.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            f_ext: Measured task-space force, shape (m,).

        Returns:
            Joint torques, saturated at the effort limits, shape (n,).
        """
        if self._run is None:
            raise IlcPinError("call controller.start(q, dq, reference) before controller.step")
        return self._run.step(q, dq, f_ext)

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
        self.record_regression(t, dt * (W.T @ W), dt * (W.T @ self._y))

    def record_regression(self, t: float, dQ: np.ndarray, dr: np.ndarray, count: int = 1) -> None:
        """Add window samples ending at ``t`` (eq. 33); freeze ``Q_e, r_e`` once excited (eq. 32).

        Args:
            t: Time of the last sample [s].
            dQ: ``Σ dt WᵀW`` of the samples, shape (r, r).
            dr: ``Σ dt Wᵀy`` of the samples, shape (r,).
            count: Number of samples (ticks) summed in ``dQ, dr``.
        """
        self._window.push(dQ, dr, count)
        if t >= self._next_check - _TIME_TOLERANCE:
            self._next_check += self.gains.excitation_check_period
            Q = self._window.Q
            if _excited(Q, self.gains.excitation_threshold):
                self.excitation = Excitation(t - self._t0, Q.copy(), self._window.r.copy())
                self._implicit = None

    def window_blocks(self) -> tuple[int, bool]:
        """How compiled ticks feed the window: ``(ticks per block, whole blocks?)``.

        A block ends at every excitation check; when the check period is a
        whole number of ticks that divides the window, the window takes each
        block's sums at once (:meth:`record_regression_rows`), else tick by tick.
        """
        ticks = self.gains.excitation_check_period / self.dt
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            return 1, False
        stride = int(round(ticks))
        return stride, self._window.length % stride == 0

    def record_regression_rows(self, times: np.ndarray, rows: np.ndarray, whole: bool) -> None:
        """Window samples of consecutive compiled ticks, from their ``regression`` outputs.

        Args:
            times: Tick times [s], (k,).
            rows: One ``regression`` output ``[vec W, y]`` per tick, (k, n·r + n).
            whole: Push the ticks as one block (see :meth:`window_blocks`).
        """
        n, r, dt = self.n, self.r, self.dt
        count = len(rows)
        W = rows[:, : n * r].reshape(count, r, n)  # Wᵀ of each tick (W is stored column-major)
        y = rows[:, n * r :]
        if whole:
            A = W.transpose(1, 0, 2).reshape(r, count * n)
            self.record_regression(
                times[-1], dt * (A @ A.T), dt * np.einsum("krn,kn->r", W, y), count
            )
            return
        for i in range(count):
            self.record_regression(times[i], dt * (W[i] @ W[i].T), dt * (W[i] @ y[i]))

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


class _FixedRateRun:
    """The compiled loop behind :meth:`AdaptiveImpedanceController.step`.

    Before excitation, each tick's window sample goes into a buffer that is
    pushed into the window as one block at each excitation check (see
    :meth:`AdaptiveImpedanceController.window_blocks`).
    """

    block = 1000  # reference samples computed at a time

    def __init__(
        self,
        controller: AdaptiveImpedanceController,
        reference: Callable[[float], np.ndarray],
        t0: float,
    ):
        self.c = controller
        self.reference = vectorised(reference)
        self.t0 = t0
        self.k = 0
        self._samples = np.zeros((0, controller.m))
        self._first = 0
        n, m, r = controller.n, controller.m, controller.r
        self.t, self.q, self.dq = np.zeros(1), np.zeros(n), np.zeros(n)
        self.f, self.x_r = np.zeros(m), np.zeros(m)
        self.tau = np.zeros(n)
        self.record = np.zeros(record_layout(n, m, r).size)
        self.regression = np.zeros(n * r + n)
        sl = record_layout(n, m, r).slices
        self._views = [sl[k] for k in ("psi", "eps", "s", "x", "dx")]
        self._flags = [sl[k].start for k in ("saturated", "sensor_fault", "projected")]
        self._kernels: dict[bool, tuple[Kernel, np.ndarray, np.ndarray]] = {}
        self.params = np.zeros(0)
        self.stride, self.whole = controller.window_blocks()
        self.lean_size = state_layout(n, m, r, False).size
        self.rows = np.zeros((self.stride, n * r + n))
        self.times = np.zeros(self.stride)
        self.buffered = 0

    def _kernel(self, regression: bool) -> tuple[Kernel, np.ndarray, np.ndarray]:
        """The update kernel with its state buffers (in, out), bound."""
        if regression not in self._kernels:
            kernel = Kernel(self.c.update_function(regression))
            size = state_layout(self.c.n, self.c.m, self.c.r, regression).size
            state_in, state_out = np.zeros(size), np.zeros(size)
            for i, a in enumerate((self.t, self.q, self.dq, self.f, self.x_r, state_in)):
                kernel.bind_input(i, a)
            kernel.bind_input(6, self.params)
            kernel.bind_output(0, state_out)
            kernel.bind_output(1, self.tau)
            kernel.bind_output(2, self.record)
            if regression:
                kernel.bind_output(3, self.regression)
            self._kernels[regression] = (kernel, state_in, state_out)
        return self._kernels[regression]

    def _reference(self, k: int) -> np.ndarray:
        if not self._first <= k < self._first + len(self._samples):
            self._first = k
            times = self.t0 + self.c.dt * np.arange(k, k + self.block)
            self._samples = np.asarray(self.reference(times), dtype=float).reshape(self.block, -1)
        return self._samples[k - self._first]

    def step(self, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray) -> np.ndarray:
        c = self.c
        t = self.t0 + self.k * c.dt
        x_r = self._reference(self.k)
        self.k += 1
        if self.k == 1:
            tau = c._reference_tick(t, q, dq, f_ext, x_r)
            self.params = c.parameter_vector()
            self._kernels.clear()
            self._state = c.state_vector(regression=c.excitation is None)
            return tau
        regression = c.excitation is None
        if not regression and self._state.size != self.lean_size:
            self.params[:] = c.parameter_vector()  # excitation reached at the last check
            self._state = self._state[: self.lean_size].copy()
        kernel, state_in, state_out = self._kernel(regression)
        state_in[:] = self._state
        self.t[0] = t
        self.q[:] = q
        self.dq[:] = dq
        self.f[:] = f_ext
        self.x_r[:] = x_r
        kernel()
        self._state = state_out
        R = self.record.copy()  # the attributes are views of this copy
        psi, eps, s, x, dx = self._views
        c.psi, c.eps, c.s, c.x, c.xdot = R[psi], R[eps], R[s], R[x], R[dx]
        saturated, fault, projected = self._flags
        c.saturated, c.sensor_fault = bool(R[saturated] > 0.5), bool(R[fault] > 0.5)
        c.projected += int(R[projected] > 0.5)
        c.tau = tau = self.tau.copy()
        c._t = t
        if regression:
            self.rows[self.buffered] = self.regression
            self.times[self.buffered] = t
            self.buffered += 1
            if self.buffered == self.stride:
                c.record_regression_rows(self.times, self.rows, self.whole)
                self.buffered = 0
        return tau

    def finish(self) -> None:
        """Hand the state of the last step back to the controller's attributes."""
        c = self.c
        if self.k <= 1:
            return  # only the reference tick ran
        if self.buffered:
            c.record_regression_rows(self.times[: self.buffered], self.rows[: self.buffered], False)
            self.buffered = 0
        c.load_state(self._state, self.record, c._t, 0)


def _excited(Q: np.ndarray, threshold: float) -> bool:
    """``λ_min(Q) ≥ λ̄`` (eq. 31), as ``Q − λ̄ I`` having a Cholesky factor (cheaper than eigh)."""
    try:
        np.linalg.cholesky(0.5 * (Q + Q.T) - threshold * np.eye(len(Q)))
    except np.linalg.LinAlgError:
        return False
    return True


def _lambda_min(Q: np.ndarray) -> float:
    """Smallest eigenvalue of the (symmetrised) window integral ``Q`` of eq. (33)."""
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0])
