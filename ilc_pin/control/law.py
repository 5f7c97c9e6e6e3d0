"""The control law of one tick as CasADi functions: the reference tick and the compiled update.

Symbols (``n`` joints, ``m`` task dimensions, ``r`` base parameters), in
the joint-space Slotine–Li form that serves square and redundant arms alike:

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
  square ``J`` and ``K_N = 0`` this is ``Jᵀ u`` with the paper's eq. (27).

See docs/method.md §4 for why this form, and :mod:`ilc_pin.control.controller`
for the update law.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..arrays import Matrix, as_matrix
from ..symbolic.evaluate import CompilingEvaluator
from ..symbolic.regressors import Regressors
from .impedance import TargetImpedance
from .layouts import UPDATE_OUTPUTS, parameter_layout, state_layout

TICK_VERSION = "4"
"""Bumped whenever :func:`build_tick` or :func:`build_update` changes, so caches are rebuilt."""


@dataclass(frozen=True)
class Damping:
    """How the tick damps ``s``: explicit gains, or gains shaped by the arm's inertia.

    ``τ_d = Jᵀ K₁ J s + K_N s`` with, when ``task_shaped``,
    ``K₁ = k₁ Λ̂₀(q)``, ``Λ̂₀ = (J M̂₀⁻¹ Jᵀ)⁻¹`` and, when ``null_shaped``,
    ``K_N = k_N M̂₀(q)``, where ``M̂₀`` is the mass matrix of the controller's
    initial estimate Ψ̂₀ (physical, so positive definite). A damping of the
    form ``k M s`` holds the sampled loop's pole at ``1 − k dt`` whatever the
    link inertias (see docs/method.md §11); an explicit one in N·s/m on a
    light wrist does not.
    """

    task_shaped: bool = False
    null_shaped: bool = False

    @property
    def key(self) -> str:
        """Which terms are shaped, for cache names."""
        return f"t{int(self.task_shaped)}n{int(self.null_shaped)}"


def gain_size(n: int, m: int, r: int) -> int:
    """Entries of the ``gains`` input of :func:`build_tick`."""
    return 5 * m * m + n * n + 3 + r


def gain_vector(
    impedance: TargetImpedance,
    K1: Matrix | np.ndarray,
    K_N: Matrix | np.ndarray,
    rates: tuple[float, float, float],
    psi_prior: np.ndarray,
    n: int,
) -> np.ndarray:
    """The ``gains`` input of :func:`build_tick` for one controller.

    Laid out as ``[vec Ξ, vec Ω, vec G', vec F', vec K₁, vec K_N, k₀, k₁, k_N, Ψ̂₀]``.

    Args:
        impedance: The target impedance.
        K1: Explicit task damping (m, m) [N·s/m] (zeros when shaped).
        K_N: Explicit joint damping (n, n) [N·m·s/rad] (zeros when shaped).
        rates: ``(k₀, k₁, k_N)`` [1/s]: posture gain and shaped dampings.
        psi_prior: Ψ̂₀, whose mass matrix shapes the damping, (r,).
        n: Joints.

    Raises:
        IlcPinError: A gain of the wrong shape.
    """
    m = impedance.dim
    blocks = [impedance.Xi, impedance.Omega, impedance.G_prime, impedance.F_prime]
    blocks += [as_matrix(K1, m, "K1"), as_matrix(K_N, n, "null_damping")]
    return np.concatenate([*(M.ravel(order="F") for M in blocks), rates, psi_prior])


def build_tick(reg: Regressors, n: int, m: int, damping: Damping = Damping()) -> ca.Function:
    """The algebra of one controller tick as a CasADi function.

    Inputs: ``q, dq`` (n), ``f, x_r, x_a, origin`` (m), ``psi`` (r),
    ``q_rest`` (n), ``gains`` (:func:`gain_vector`). Outputs: ``tau`` (n,
    before saturation), ``eps`` (m), ``s`` (n), ``dx_a`` (m), ``Y``, ``Y_p``,
    ``Y_b`` (n, r), ``J`` (m, n), ``x``, ``dx`` (m), ``qdot_r``, ``qddot_r`` (n).
    """
    r = reg.n_base
    q, dq, q_rest = (ca.SX.sym(k, n) for k in ("q", "dq", "q_rest"))
    f, x_r, x_a, origin = (ca.SX.sym(k, m) for k in ("f", "x_r", "x_a", "origin"))
    psi = ca.SX.sym("psi", r)
    gains = ca.SX.sym("gains", gain_size(n, m, r))
    blocks = [ca.reshape(gains[i * m * m : (i + 1) * m * m], m, m) for i in range(5)]
    Xi, Omega, G_prime, F_prime, K1 = blocks
    end = 5 * m * m + n * n
    K_N = ca.reshape(gains[5 * m * m : end], n, n)
    k0, k1, kN = gains[end], gains[end + 1], gains[end + 2]
    psi_prior = gains[end + 3 :]

    x = reg.symbolic_function("task_position")(q) - origin
    J = reg.symbolic_function("task_jacobian")(q)
    dx = ca.mtimes(J, dq)
    dx_a = -ca.mtimes(Omega, x_a) + ca.mtimes(G_prime, x_r) + ca.mtimes(F_prime, f)  # eq. (16)
    eps = dx + ca.mtimes(Xi, x) - x_a  # eq. (18)
    x_e = x_a - ca.mtimes(Xi, x)  # x_e = ẋ − ε
    J_pinv = ca.solve(ca.mtimes(J, J.T), J).T  # Jᵀ (J Jᵀ)⁻¹
    N = ca.SX.eye(n) - ca.mtimes(J_pinv, J)
    qdot_0 = -k0 * (q - q_rest)
    qdot_r = ca.mtimes(J_pinv, x_e) + ca.mtimes(N, qdot_0)  # joint-space form of eq. (23)
    qddot_r = ca.jtimes(qdot_r, ca.vertcat(q, x_a), ca.vertcat(dq, dx_a))  # exact d/dt
    s = dq - qdot_r
    slotine_li = reg.symbolic_function("slotine_li_base")
    Y = slotine_li(q, dq, qdot_r, qddot_r)
    eps_s = ca.mtimes(J, s)  # = ε
    tau = (  # eq. (27) in joint-space form
        ca.mtimes(Y, psi)
        - ca.mtimes(J.T, f)
        - ca.mtimes(J.T, ca.mtimes(K1, eps_s))
        - ca.mtimes(K_N, s)
    )
    if damping.task_shaped or damping.null_shaped:
        a, zero = ca.SX.sym("a", n), ca.SX.zeros(n)
        M0 = ca.jacobian(ca.mtimes(slotine_li(q, zero, zero, a), psi_prior), a)  # M̂₀(q)
        if damping.task_shaped:  # k₁ Jᵀ Λ̂₀ J s, Λ̂₀ = (J M̂₀⁻¹ Jᵀ)⁻¹, bounded by M̂₀
            A = ca.mtimes(J, ca.solve(M0, J.T))
            A = A + (1e-9 * ca.trace(A) / m + 1e-300) * ca.SX.eye(m)
            tau -= k1 * ca.mtimes(J.T, ca.solve(A, eps_s))
        if damping.null_shaped:
            tau -= kN * ca.mtimes(M0, s)
    Y_p = reg.symbolic_function("momentum_base")(q, dq)
    Y_b = reg.symbolic_function("filtered_bias_base")(q, dq)
    return ca.Function(
        "controller_tick",
        [q, dq, f, x_r, x_a, origin, psi, q_rest, gains],
        [tau, eps, s, dx_a, Y, Y_p, Y_b, J, x, dx, qdot_r, qddot_r],
        ["q", "dq", "f", "x_r", "x_a", "origin", "psi", "q_rest", "gains"],
        ["tau", "eps", "s", "dx_a", "Y", "Y_p", "Y_b", "J", "x", "dx", "qdot_r", "qddot_r"],
    )


def build_update(
    reg: Regressors, n: int, m: int, regression: bool, damping: Damping = Damping()
) -> ca.Function:
    """One fixed-rate controller tick as a CasADi function of the controller state.

    The same law as the controller's reference tick
    (:meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.tick`), from the second
    tick of a run on (the first has nothing to propagate): propagate ``x_a``
    (eq. 16) and Ψ̂ (eq. 34, its prediction-error part implicit), project
    Ψ̂, take the tick of :func:`build_tick`, update the regression filters
    (eq. 29–30, ``regression=True`` only) and saturate.

    Inputs: ``t``, ``q, dq`` (n), ``f`` (m, measured), ``x_r`` (m), ``state``
    (:func:`~.state_layout`), ``params`` (:func:`~.parameter_layout`).
    Outputs: ``next_state``, ``tau`` (n, saturated), ``record``
    (:func:`~.record_layout`) and, with ``regression``, ``regression`` =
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
    tick = build_tick(reg, n, m, damping)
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


def tick_function(
    reg: Regressors, n: int, m: int, damping: Damping, compiled: bool = True
) -> ca.Function:
    """:func:`build_tick` for this arm, cached beside its regressors and, if ``compiled``, compiled.

    Without ``compiled`` the symbolic function, which evaluates in CasADi's
    virtual machine: the same numbers, without a compiler's minute.
    """
    derived = reg.derived_function if compiled else reg.derived_symbolic
    return derived(_tick_name(damping), lambda: build_tick(reg, n, m, damping))


def _tick_name(damping: Damping) -> str:
    return f"controller_tick_v{TICK_VERSION}_{damping.key}"


TICKS_BEFORE_COMPILING = 50
"""Ticks a controller evaluates in CasADi's virtual machine before it compiles its tick.

The compiled closed loop asks the Python tick once per trial (its first
tick), so it never pays the compiler for it; a controller ticked from
Python (the reference engine, MuJoCo, a user's loop) compiles it after 50
ticks (about 6 ms of the virtual machine's 0.13 ms per tick on the Panda,
against 17 µs compiled). A controller whose arm's tick is already compiled
(in this process or in the cache) uses it from its first tick. Both give the
same numbers bit for bit.
"""


def tick_evaluator(reg: Regressors, n: int, m: int, damping: Damping) -> CompilingEvaluator:
    """The tick on numbers: first in the virtual machine (see :data:`TICKS_BEFORE_COMPILING`)."""
    return CompilingEvaluator(
        tick_function(reg, n, m, damping, compiled=False),
        lambda: tick_function(reg, n, m, damping),
        0 if reg.has_derived(_tick_name(damping)) else TICKS_BEFORE_COMPILING,
    )


def update_function(
    reg: Regressors, n: int, m: int, regression: bool, damping: Damping
) -> ca.Function:
    """:func:`build_update` for this arm, compiled beside its regressors and cached."""
    kind = "regression" if regression else "lean"
    return reg.derived_function(
        f"controller_update_v{TICK_VERSION}_{damping.key}_{kind}",
        lambda: build_update(reg, n, m, regression, damping),
    )
