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

TICK_VERSION = "10"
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
    return rates_offset(n, m) + 3 + r


def rates_offset(n: int, m: int) -> int:
    """Where ``(k₀, k₁, k_N)`` start in the ``gains`` input (:func:`gain_vector`)."""
    return 5 * m * m + n * n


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
    end = rates_offset(n, m)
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
    reg: Regressors,
    n: int,
    m: int,
    regression: bool,
    damping: Damping = Damping(),
    robot_gravity: bool = False,
) -> ca.Function:
    """One controller tick as a CasADi function of the controller state, for a tick of any length.

    The same law as the controller's reference tick
    (:meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.tick`):
    propagate ``x_a`` (eq. 16, exactly over ``dt``) and Ψ̂ (eq. 34, its
    prediction-error part implicit), project Ψ̂, take the tick of
    :func:`build_tick`, update the regression filters (eq. 29–30) and give
    the window sample (eq. 33; ``regression=True`` only), then bound the
    torque: first its change since the last command to ``rate_limit / rate``,
    then its size to the effort limits. A first tick (``dt = 0``) propagates
    nothing, as the reference tick does.

    With ``robot_gravity`` the returned torque leaves out ``g(q)`` of the
    base parameters ``psi_gravity`` (the robot adds it), and the filters use
    the joint torque the robot then applies, command plus ``g(q)``.

    Inputs: ``t``, ``dt`` (the period since the last tick [s], 0 on the
    first), ``q, dq`` (n), ``f`` (m, measured), ``x_r`` (m), ``state``
    (:func:`~.state_layout`), ``params`` (:func:`~.parameter_layout`).
    Outputs: ``next_state``, ``tau`` (n, the command after the limits),
    ``record`` (:func:`~.record_layout`) and ``ok``: 1 if ``t, dt, q, dq,
    x_r`` are all finite (else the caller keeps the old state), and with
    ``regression`` the window sample ``√dt [W row by row, y]`` (n·r + n).
    """
    r = reg.n_base
    states, params = state_layout(n, m, r, regression), parameter_layout(n, m, r)
    t, dt = ca.SX.sym("t"), ca.SX.sym("dt")
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    f, x_r = ca.SX.sym("f", m), ca.SX.sym("x_r", m)
    z, p = ca.SX.sym("state", states.size), ca.SX.sym("params", params.size)
    S, P = states.split(z), params.split(p)

    def square(v: ca.SX, k: int) -> ca.SX:
        return ca.reshape(v, k, k)

    x_a = filter_propagation(P, S, dt, m)  # eq. (16)
    if regression:  # before T_e: no prediction error, the implicit step is the identity
        psi_next = S["psi"] + dt * S["psi_rate"]  # eq. (34)
    else:
        psi_next = implicit_propagation(P, S, dt, r)  # eq. (34)
    d = psi_next - P["psi0"]
    size = ca.sqrt(ca.dot(d, P["metric"] * d))
    projected = size > P["radius"]
    psi = ca.if_else(
        projected, P["psi0"] + d * (P["radius"] / ca.fmax(size, P["radius"])), psi_next
    )
    finite_force = all_within(f, MAX_FORCE)  # a sample that is not finite or absurd: a fault
    f_used = ca.if_else(finite_force, f, S["last_force"])
    tick = build_tick(reg, n, m, damping)
    tau_law, eps, s, _, Y, Y_p, Y_b, J, x, dx, _, _ = tick(
        q, dq, f_used, x_r, x_a, P["origin"], psi, P["q_rest"], P["gains"]
    )
    tau_ext = ca.mtimes(J.T, f_used)
    x_a_input = ca.mtimes(square(P["G_prime"], m), x_r) + ca.mtimes(square(P["F_prime"], m), f_used)
    gravity = robot_gravity_torque(reg, q, P["psi_gravity"]) if robot_gravity else ca.SX.zeros(n)
    command, saturated, rate_limited = limited_torque(tau_law - gravity, S["command"], P)
    # eq. (34) while the law's torque is applied: a command clipped at the effort limits is not,
    # and the error it leaves is no parameter error (placeholder limits drove an estimate to
    # 2000 % off over trials); a faulty force sample is skipped too
    adapting = ca.logic_and(finite_force, ca.logic_not(saturated))
    psi_rate = ca.if_else(adapting, -P["adaptation"] * ca.mtimes(Y.T, s), ca.SX.zeros(r))
    applied = command + gravity  # what the joints get once the robot adds its gravity
    nxt = dict(
        x_a=x_a, x_a_input=x_a_input, psi=psi, psi_rate=psi_rate, tau=applied, command=command,
        last_force=f_used, q_last=q, dq_last=dq,
    )  # fmt: skip
    if regression:
        a = ca.exp(-P["alpha"] * dt)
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
            W_p=ca.vec(W_p), W_b=ca.vec(W_b), y=y, Y_p_prev=ca.vec(Y_p), Y_b_prev=ca.vec(Y_b),
            tau_ext_prev=tau_ext,
        )  # fmt: skip
    record = dict(
        eps=eps, s=s, x=x, dx=dx, psi=psi, saturated=saturated, rate_limited=rate_limited,
        sensor_fault=1 - finite_force, projected=projected,
    )  # fmt: skip
    ok = ca.logic_and(all_finite(ca.vertcat(t, dt, q, dq, x_r)), dt >= 0)
    outputs = [
        ca.vertcat(*(nxt[k] for k in states.slices)),
        command,
        ca.vertcat(*(record[k] for k in UPDATE_OUTPUTS)),
        ok,
    ]
    names_out = ["next_state", "tau", "record", "ok"]
    if regression:  # the window sample (eq. 33): Σ (√dt W)ᵀ(√dt W) = Σ dt WᵀW
        outputs.append(ca.sqrt(dt) * ca.vertcat(ca.vec(W.T), y))  # W row by row
        names_out.append("regression")
    return ca.Function(
        "controller_update" + ("_regression" if regression else ""),
        [t, dt, q, dq, f, x_r, z, p],
        outputs,
        ["t", "dt", "q", "dq", "f", "x_r", "state", "params"],
        names_out,
    )


def filter_propagation(P: dict, S: dict, dt: ca.SX, m: int) -> ca.SX:
    """``x_a`` after ``dt`` of eq. (16) with its input held: ``V e^{−ω dt} V⁻¹ x_a + V …``.

    ``Φ = V diag(e^{−ω dt}) V⁻¹`` and ``Γ_u = V diag((1 − e^{−ω dt}) / ω) V⁻¹``
    (:meth:`~ilc_pin.control.impedance.TargetImpedance.filter_step`), from the
    eigen-decomposition of Ω in the parameters; ``dt = 0`` leaves ``x_a``.
    """
    omega = P["omega"]
    V, V_inv = ca.reshape(P["omega_V"], m, m), ca.reshape(P["omega_V_inv"], m, m)
    decay = ca.exp(-omega * dt)
    modal = decay * ca.mtimes(V_inv, S["x_a"]) + (1 - decay) / omega * ca.mtimes(
        V_inv, S["x_a_input"]
    )
    return ca.mtimes(V, modal)


def implicit_propagation(P: dict, S: dict, dt: ca.SX, r: int) -> ca.SX:
    """Ψ̂ after ``dt`` of eq. (34): the regressor term explicit, the prediction error implicit.

    ``(I + dt G Q_e)⁻¹ (Ψ̂ + dt Ψ̂̇ + dt G r_e)`` through the eigen-factors
    of :meth:`~ilc_pin.control.excitation.CompositeLearning.implicit_factors`
    (the identity before ``T_e``).
    """
    left, right = ca.reshape(P["implicit_left"], r, r), ca.reshape(P["implicit_right"], r, r)
    v = S["psi"] + dt * (S["psi_rate"] + P["implicit_b"])
    return ca.mtimes(left, ca.mtimes(right, v) / (1 + dt * P["implicit_lambda"]))


MAX_FORCE = 1e6
"""The largest force sample [N] (or moment [N·m]) a tick uses: a reading of a million newtons
(100 tonnes) is no force an arm's sensor measures but a fault, held as a NaN is. One tick of
1e150 N, used, overflowed the estimate's update and left every joint at its effort limit."""


def all_within(v: ca.SX, bound: float) -> ca.SX:
    """1 if every entry of ``v`` is below ``bound`` in size (a NaN is not), else 0."""
    within = ca.SX(1)
    for i in range(v.numel()):
        within = ca.logic_and(within, ca.fabs(v[i]) < bound)
    return within


def all_finite(v: ca.SX) -> ca.SX:
    """1 if every entry of ``v`` is finite (neither NaN nor ±inf), else 0."""
    return all_within(v, ca.inf)


def robot_gravity_torque(reg: Regressors, q: ca.SX, psi_gravity: ca.SX) -> ca.SX:
    """``g(q)`` of the base parameters ``psi_gravity``: ``Y_b(q, 0) Ψ`` (the bias at rest)."""
    zero = ca.SX.zeros(q.numel())
    return ca.mtimes(reg.symbolic_function("filtered_bias_base")(q, zero), psi_gravity)


def limited_torque(tau: ca.SX, previous: ca.SX, P: dict) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The command after the torque-rate and effort limits, and whether each acted.

    The change from the last command is bounded by ``rate_limit / rate``
    (the nominal period, whatever the measured one: a robot compares
    consecutive commands at its own cycle, so a late tick may not move
    further), then the size by the effort limits; since the last command was
    within them, the result obeys both (a clip towards a value inside the
    effort box stays within the rate bound). This is libfranka's ``limitRate`` for the torque.

    Returns:
        ``(command (n,), effort limit acted, rate limit acted)``.
    """
    step = P["rate_limit"] * P["dt"]
    rated = ca.fmin(ca.fmax(tau, previous - step), previous + step)
    command = ca.fmin(ca.fmax(rated, -P["effort"]), P["effort"])
    saturated, rate_limited = ca.SX(0), ca.SX(0)
    for i in range(tau.numel()):
        saturated = ca.logic_or(saturated, command[i] != rated[i])
        rate_limited = ca.logic_or(rate_limited, rated[i] != tau[i])
    return command, saturated, rate_limited


def build_hold(reg: Regressors, n: int, m: int, robot_gravity: bool) -> ca.Function:
    """The safe command of :meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.hold`.

    ``τ = −k_N M̂(q) q̇ (+ ĝ(q) in "command" mode)``, with the mass matrix and
    gravity of the current estimate Ψ̂ (``M̂ q̇ = Y_p(q, q̇) Ψ̂``,
    ``ĝ = Y_b(q, 0) Ψ̂``): the joint velocities decay at the rate ``k_N``
    (the null-space damping rate) whatever the link inertias, so it is
    stable at the control rate; then the torque-rate and effort limits of
    :func:`limited_torque`. Inputs ``q, dq`` (n), the lean ``state``
    and the ``params``; outputs the command and the joint torque applied.
    """
    r = reg.n_base
    states, params = state_layout(n, m, r, False), parameter_layout(n, m, r)
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    z, p = ca.SX.sym("state", states.size), ca.SX.sym("params", params.size)
    S, P = states.split(z), params.split(p)
    k_N = P["gains"][rates_offset(n, m) + 2]  # (k₀, k₁, k_N) of gain_vector
    momentum = ca.mtimes(reg.symbolic_function("momentum_base")(q, dq), S["psi"])
    gravity = robot_gravity_torque(reg, q, P["psi_gravity"]) if robot_gravity else ca.SX.zeros(n)
    own_gravity = ca.SX.zeros(n) if robot_gravity else robot_gravity_torque(reg, q, S["psi"])
    command, _, _ = limited_torque(-k_N * momentum + own_gravity, S["command"], P)
    return ca.Function(
        "controller_hold", [q, dq, z, p], [command, command + gravity],
        ["q", "dq", "state", "params"], ["tau", "applied"],
    )  # fmt: skip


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
    reg: Regressors,
    n: int,
    m: int,
    regression: bool,
    damping: Damping,
    robot_gravity: bool,
    compiled: bool = True,
) -> ca.Function:
    """:func:`build_update` for this arm, compiled beside its regressors and cached.

    Without ``compiled`` the symbolic function (cached too), as the C export generates it.
    """
    kind = "regression" if regression else "lean"
    derived = reg.derived_function if compiled else reg.derived_symbolic
    return derived(
        f"controller_update_v{TICK_VERSION}_{damping.key}_g{int(robot_gravity)}_{kind}",
        lambda: build_update(reg, n, m, regression, damping, robot_gravity),
    )


def hold_function(reg: Regressors, n: int, m: int, robot_gravity: bool) -> ca.Function:
    """:func:`build_hold` for this arm, compiled beside its regressors and cached."""
    return reg.derived_function(
        f"controller_hold_v{TICK_VERSION}_g{int(robot_gravity)}",
        lambda: build_hold(reg, n, m, robot_gravity),
    )
