"""Adaptive impedance controller with composite learning (paper §IV), for any arm.

The law is written in the joint-space Slotine–Li form that works for square
and redundant arms alike (see :mod:`ilc_pin.control.law` for the torque and
docs/method.md §4 for why). On top of the torque of one tick, the controller

* propagates the auxiliary filter ``ẋ_a = −Ω x_a + G' x_r + F' f_ext``
  (eq. 16, corrected) exactly over each period, its input held;
* updates the estimate on the base parameters Ψ_b by
  ``Ψ̂̇ = −Γ⁻¹ (Yᵀ s + K₂ e_p)`` (eq. 34 in joint-space form), with the
  prediction error ``e_p = Q_e Ψ̂ − r_e`` of the composite learning of
  :mod:`ilc_pin.control.excitation` (eq. 29–35) integrated implicitly;
* keeps Ψ̂ in a Γ-ellipsoid around its start (:meth:`~AdaptiveImpedanceController.project`,
  docs/method.md §8).

With this law ``L = ½ sᵀ M s + ½ Ψ̃ᵀ Γ Ψ̃`` satisfies
``L̇ = −sᵀ (Jᵀ K₁ J + K_N) s − K₂ Ψ̃ᵀ Q_e Ψ̃ ≤ 0`` (eq. 36–37). The
controller sees only ``q, q̇``, the measured force, the reference and its own
estimate: never the true parameters. Γ is the adaptation gain the paper
also calls Ω (docs/method.md §3).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import checked_number, checked_vector, show
from ..errors import IlcPinError, InputError, ParameterError
from ..model.arm import Arm
from ..symbolic.evaluate import Evaluator
from ..symbolic.regressors import Regressors
from .adaptation import normalized_adaptation
from .excitation import CompositeLearning, EstimateBound, Excitation
from .fixed_rate import FixedRateRun
from .gains import ControllerGains
from .impedance import TargetImpedance
from .law import Damping, gain_vector, tick_function
from .layouts import record_layout, state_layout
from .state import ControllerState


class AdaptiveImpedanceController:
    """The adaptive impedance controller of paper §IV for any arm; it alone writes its attributes.

    Args:
        arm: The arm: only its kinematics, regressor structure and effort
            limits are used, never its inertial parameters.
        impedance: Target impedance (eq. 6) of the task dimension.
        initial_parameters: The controller's initial estimate: the full π̂
            (10 per body) or base parameters Ψ̂_b.
        gains: Controller gains.
        origin: Task origin ``x₀`` [m], shape (m,); default 0 (world frame).
        regressors: Regressors to use; default those of ``arm``.

    Attributes:
        psi: Base-parameter estimate Ψ̂_b, shape (r,).
        eps, s: Impedance error ε (m,) and joint sliding variable (n,).
        x, xdot, x_a: Task position, velocity and auxiliary filter state, (m,).
        tau: Last torque sent (after saturation), shape (n,).
        saturated: Whether the last torque hit an effort limit.
        sensor_fault: Whether the last force sample was not finite. The
            controller then uses the last finite force (zero before the
            first), and the estimate does not learn from that sample.
        projected: Ticks of this trial at which :meth:`project` pulled Ψ̂ back.
        learning: The composite learning (filters, window, excitation data).
        tick_function: The CasADi function of one tick
            (:func:`~ilc_pin.control.law.build_tick`); ``gain_vector`` is its
            ``gains`` input.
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
        self.gains = g = gains or ControllerGains()
        self.origin = _checked_setup(arm, impedance, g, origin)
        self.n, self.m = arm.nv, arm.task_dim
        self.reg = regressors or Regressors.for_arm(arm)
        self.r = self.reg.n_base
        self.impedance = impedance
        self.dt = 1.0 / g.rate
        self.effort_limit = np.where(arm.effort_limit > 0, arm.effort_limit, np.inf)
        self.psi_initial = _base_estimate(self.reg, initial_parameters)
        self.adaptation = _adaptation_vector(g, self.reg, self.psi_initial, arm)
        self.bound = EstimateBound.around(self.psi_initial, self.adaptation, g.estimate_radius)
        self.estimate_radius = self.bound.radius
        self.damping = Damping(g.K1 is None, g.null_damping is None and arm.is_redundant)
        K1, K_N = g.explicit_dampings(self.m, self.n)
        rates = (g.posture_gain, g.task_damping, g.null_damping_rate)
        self.gain_vector = gain_vector(impedance, K1, K_N, rates, self.psi_initial, self.n)
        self.tick_function = tick_function(self.reg, self.n, self.m, self.damping)
        self._tick = Evaluator(self.tick_function)
        self.psi = self.psi_initial.copy()
        window = round(g.window / self.dt)
        self.learning = CompositeLearning(
            self.n, self.r, g.alpha, window, g.excitation_threshold, g.excitation_check_period
        )
        self._filter: tuple[float, np.ndarray, np.ndarray] | None = None
        self._record_slices = _record_slices(self.n, self.m, self.r)
        self.reset(np.zeros(self.n), np.zeros(self.n))

    @property
    def excitation(self) -> Excitation | None:
        """The frozen excitation data, or None before ``T_e``."""
        return self.learning.excitation

    def reset(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        t: float = 0.0,
        keep_estimate: bool = True,
        keep_excitation: bool = True,
        q_rest: np.ndarray | None = None,
    ) -> None:
        """Start a trial at ``(q, q̇)``: ``x_a = ẋ + Ξ x`` (so ε(0) = 0), empty filters and window.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            t: Trial start time [s].
            keep_estimate: Keep Ψ̂ from the previous trial (else the initial estimate).
            keep_excitation: Keep the frozen ``Q_e, r_e`` of an earlier trial.
            q_rest: Rest posture of the null-space term; default ``q``.

        Raises:
            InputError: ``q``, ``dq``, ``q_rest`` not finite (n,), or ``t`` not finite.
        """
        q, dq = joint_state(self, q, dq)
        t = checked_number(t, "t [s]")
        q_rest = None if q_rest is None else checked_vector(q_rest, self.n, "q_rest")
        if not keep_estimate:
            self.psi = self.psi_initial.copy()
        if not keep_excitation:
            self.learning.excitation = None
        self.q_rest = q.copy() if q_rest is None else q_rest
        self.x = self.reg.task_position(q) - self.origin
        self.xdot = self.reg.task_jacobian(q) @ dq
        self.x_a = self.xdot + self.impedance.Xi @ self.x
        self.x_a_input = self.impedance.Omega @ self.x_a  # ẋ_a = 0 until the first tick
        self.eps, self.s, self.tau = np.zeros(self.m), np.zeros(self.n), np.zeros(self.n)
        self.saturated = self.sensor_fault = False
        self.projected = 0
        self.last_force = np.zeros(self.m)
        self.psi_rate = np.zeros(self.r)
        self.t = float(t)
        self.learning.reset(t, self.reg.momentum_base(q, dq))
        self._run: FixedRateRun | None = None

    def export_state(self) -> ControllerState:
        """The learning state now: Ψ̂, the excitation data, the window and the time."""
        return ControllerState(self.psi, self.excitation, self.learning.window, self.t)

    def load_state(self, state: ControllerState) -> None:
        """Take a learning state back (undo a trial, start a trial in another process, resume)."""
        self.psi = checked_vector(state.psi, self.r, "the state's estimate psi")
        self.learning.excitation = state.excitation
        if state.window is not None:
            self.learning.window = state.window.copy()

    def _propagate(self, dt: float) -> None:
        """Advance x_a exactly (eq. 16, input held) and Ψ̂ by one step of eq. (34).

        The regressor term ``−Γ⁻¹ Yᵀ s`` is integrated explicitly, the
        prediction-error term implicitly (see
        :meth:`~ilc_pin.control.excitation.CompositeLearning.implicit_step`).
        """
        Phi, Gamma_u = self.filter_step(dt)
        self.x_a = Phi @ self.x_a + Gamma_u @ self.x_a_input
        rhs = self.psi + dt * self.psi_rate
        if self.excitation is None or self.gains.K2 == 0:
            self.psi = self.project(rhs)
            return
        A_inv, b = self.implicit_step(dt)
        self.psi = self.project(A_inv @ (rhs + b))

    def filter_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Φ, Γ_u)`` of eq. (16) over ``dt`` (:meth:`.TargetImpedance.filter_step`), cached."""
        if self._filter is None or abs(self._filter[0] - dt) > 1e-12 * dt:
            self._filter = (dt, *self.impedance.filter_step(dt))
        return self._filter[1], self._filter[2]

    def implicit_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(A⁻¹, b)`` of the implicit prediction-error step over ``dt`` (eq. 34)."""
        return self.learning.implicit_step(dt, self.gains.K2 * self.adaptation)

    def project(self, psi: np.ndarray) -> np.ndarray:
        """``Ψ̂`` brought back into its bound (:meth:`.EstimateBound.project`), counted."""
        psi, pulled = self.bound.project(psi)
        self.projected += pulled
        return psi

    def tick(
        self, t: float, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray, x_r: np.ndarray
    ) -> np.ndarray:
        """One control tick at any time ``t`` (the reference law): the torque until the next.

        NumPy around the CasADi tick of :func:`~ilc_pin.control.law.build_tick`;
        ticks may come at any times. For a fixed-rate loop, :meth:`step`
        computes the same with one compiled call; a tick after steps goes on
        from where they left.

        Args:
            t: Time [s]; must not decrease.
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            f_ext: Measured task-space force on the end effector, shape (m,).
            x_r: Reference ``x_r(t)`` of the target impedance, shape (m,).

        Returns:
            Joint torques, saturated at the URDF effort limits, shape (n,).

        Raises:
            InputError: ``t`` before the last tick or not finite; ``q``, ``dq``,
                ``x_r`` not finite or of another shape; ``f_ext`` of another
                shape (a NaN or inf force is a sensor fault: see ``sensor_fault``).
        """
        t, q, dq, f_ext, x_r = tick_inputs(self, t, q, dq, f_ext, x_r)  # before any change
        run, self._run = self._run, None
        if run is not None:  # take the state back from the compiled steps
            run.hand_back()
        dt = t - self.t
        if dt > 0:
            self._propagate(dt)
        self.sensor_fault = not bool(np.all(np.isfinite(f_ext)))
        if self.sensor_fault:  # hold the last finite force; the estimate skips this sample
            f_ext = self.last_force
        self.last_force = f_ext
        tau, eps, s, _, Y, Y_p, Y_b, J, x, dx, _, _ = self._tick(
            q, dq, f_ext, x_r, self.x_a, self.origin, self.psi, self.q_rest, self.gain_vector
        )
        self.learning.update(t, dt, Y_p, Y_b, J.T @ f_ext, self.tau)
        # eq. (34) without K₂ e_p (see _propagate)
        self.psi_rate = np.zeros(self.r) if self.sensor_fault else -self.adaptation * (Y.T @ s)
        self.x_a_input = self.impedance.G_prime @ x_r + self.impedance.F_prime @ f_ext
        self.tau = np.clip(tau, -self.effort_limit, self.effort_limit)
        self.saturated = bool(np.any(self.tau != tau))
        self.eps, self.s, self.x, self.xdot = eps, s, x, dx
        self.t = t
        return self.tau

    def start(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        reference: Callable[[float], np.ndarray],
        t: float = 0.0,
        **reset: bool | np.ndarray | None,
    ) -> None:
        """Begin a fixed-rate run at ``(q, q̇)`` for :meth:`step`: reset and take ``x_r(t)``.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            reference: ``x_r(t)`` of the target impedance (sampled ahead in blocks).
            t: Time of the first step [s].
            reset: Keyword arguments of :meth:`reset` (``keep_estimate``...).

        Raises:
            InputError: Bad ``q``, ``dq``, ``t`` (see :meth:`reset`), an unknown
                keyword, or a reference that is not a function of time giving (m,).
        """
        run = FixedRateRun(self, _checked_start(reference, reset), checked_number(t, "t [s]"))
        self.reset(q, dq, t, **reset)  # type: ignore[arg-type]
        self._run = run

    def step(self, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray) -> np.ndarray:
        """One tick of the run begun by :meth:`start`: ``τ`` for the next ``1 / rate``.

        Computes what :meth:`tick` computes at ``t = t₀ + k / rate``, in one
        compiled call (see :mod:`ilc_pin.control.fixed_rate`). Between steps
        the readable state (``psi``, ``eps``, ``s``, ``x``...) is that of the
        last step.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            f_ext: Measured task-space force, shape (m,).

        Returns:
            Joint torques, saturated at the effort limits, shape (n,).

        Raises:
            InputError: ``q``, ``dq`` not finite (n,), ``f_ext`` not (m,), or
                the reference not finite at this tick; the run is left as it
                was, so the next valid step goes on from there.
        """
        run = self._run
        if run is None:
            raise IlcPinError("call controller.start(q, dq, reference) before controller.step")
        q, dq, f_ext = step_inputs(self, q, dq, f_ext)  # before the run counts a tick
        if run.started:
            return run.step(q, dq, f_ext)
        t, x_r = run.next_tick()
        self._run = None  # the first tick, with nothing to propagate, is the reference's
        tau = self.tick(t, q, dq, f_ext, x_r)
        self._run = run
        run.begin()
        return tau

    def take_record(self, record: np.ndarray, tau: np.ndarray, t: float, projected: int) -> None:
        """Take the readable state of a tick that a compiled loop computed.

        Args:
            record: That tick's record (:func:`~ilc_pin.control.layouts.record_layout`).
            tau: The torque it sent, (n,).
            t: Its time [s].
            projected: Ticks at which the estimate was projected, since the last record.
        """
        psi, eps, s, x, dx, saturated, fault = self._record_slices
        self.psi, self.eps, self.s = record[psi], record[eps], record[s]
        self.x, self.xdot = record[x], record[dx]
        self.saturated, self.sensor_fault = bool(record[saturated]), bool(record[fault])
        self.projected += projected
        self.tau, self.t = tau, t

    def resume_compiled(self, state: np.ndarray, record: np.ndarray, t: float, ticks: int) -> None:
        """Take over what compiled ticks left: the inverse of :func:`.layouts.pack_state`.

        Args:
            state: The state after the last tick, full or lean.
            record: That tick's record.
            t: That tick's time [s].
            ticks: Ticks of the stretch at which the estimate was projected.
        """
        regression = state.size == state_layout(self.n, self.m, self.r, True).size
        S = {
            k: v.copy()
            for k, v in state_layout(self.n, self.m, self.r, regression).split(state).items()
        }
        self.take_record(record.copy(), S["tau"], t, ticks)
        self.x_a, self.x_a_input, self.psi_rate = S["x_a"], S["x_a_input"], S["psi_rate"]
        self.psi, self.last_force = S["psi"], S["last_force"]
        if regression:
            self.learning.load_filter_values(S)


def joint_state(
    controller: AdaptiveImpedanceController, q: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(q, q̇)`` checked: each finite, shape (n,).

    Raises:
        InputError: Naming the argument, the shape it needs and what it got.
    """
    n = controller.n
    return checked_vector(q, n, "q (joint positions)"), checked_vector(
        dq, n, "dq (joint velocities)"
    )


def step_inputs(
    controller: AdaptiveImpedanceController, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, f_ext)`` checked: ``q, q̇`` finite (n,), ``f_ext`` (m,) (NaN is a sensor fault).

    Raises:
        InputError: Naming the argument, the shape it needs and what it got.
    """
    q, dq = joint_state(controller, q, dq)
    return q, dq, checked_vector(f_ext, controller.m, "f_ext (measured force)", finite=False)


def tick_inputs(
    controller: AdaptiveImpedanceController,
    t: float,
    q: np.ndarray,
    dq: np.ndarray,
    f_ext: np.ndarray,
    x_r: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The inputs of :meth:`AdaptiveImpedanceController.tick`, checked before anything changes.

    A non-finite force is let through: it is a sensor fault, which the tick handles.

    Raises:
        InputError: A time that is not finite or goes backwards, or a bad vector.
    """
    t = checked_number(t, "t [s]")
    if t < controller.t:
        raise InputError(f"time went backwards: step at t = {t} after t = {controller.t}")
    q, dq, f_ext = step_inputs(controller, q, dq, f_ext)
    return t, q, dq, f_ext, checked_vector(x_r, controller.m, "x_r (reference)")


def _base_estimate(reg: Regressors, parameters: np.ndarray) -> np.ndarray:
    """Base parameters Ψ̂_b from the full π̂ (10 per body) or from Ψ̂_b itself."""
    try:
        p = np.asarray(parameters, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(
            f"initial parameters must be numbers; got {show(parameters)}"
        ) from None
    if not np.all(np.isfinite(p)):
        raise ParameterError(f"initial parameters must be finite; got {show(p)}")
    if p.size == reg.n_params:
        return reg.base.project(p)
    if p.size == reg.n_base:
        return p.copy()
    raise ParameterError(
        f"initial parameters must have {reg.n_params} entries (full π) or "
        f"{reg.n_base} (base Ψ_b); got {p.size}"
    )


def _checked_setup(
    arm: Arm, impedance: TargetImpedance, gains: ControllerGains, origin: np.ndarray | None
) -> np.ndarray:
    """The task origin (m,), once the impedance, the rate and the origin fit the arm.

    Raises:
        InputError: An impedance of another dimension, a rate that is not a
            finite positive number, or an origin that is not finite (m,).
    """
    for value, kind in ((arm, Arm), (impedance, TargetImpedance), (gains, ControllerGains)):
        if not isinstance(value, kind):
            raise InputError(f"the controller needs a {kind.__name__}; got {show(value)}")
    checked_number(gains.rate, "the controller rate [Hz]", low=0.0, low_open=True)
    m = arm.task_dim
    if impedance.dim != m:
        raise InputError(
            f"the impedance is {impedance.dim}-dimensional but the arm's task "
            f"{arm.task!r} has {m} dimensions"
        )
    return np.zeros(m) if origin is None else checked_vector(origin, m, "origin")


def _checked_start(
    reference: Callable[[float], np.ndarray], reset: dict
) -> Callable[[float], np.ndarray]:
    """The reference of :meth:`AdaptiveImpedanceController.start`, once its keywords are known.

    Raises:
        InputError: A keyword :meth:`~AdaptiveImpedanceController.reset` does
            not take, or a reference that is not callable.
    """
    unknown = sorted(set(reset) - {"keep_estimate", "keep_excitation", "q_rest"})
    if unknown or not callable(reference):
        raise InputError(
            "start takes a reference x_r(t) and keep_estimate, keep_excitation, q_rest; "
            f"got {'unknown ' + ', '.join(unknown) if unknown else show(reference)}"
        )
    return reference


def _record_slices(n: int, m: int, r: int) -> tuple:
    """Where a record keeps ``psi, eps, s, x, dx`` (slices) and the two flags (indices)."""
    sl = record_layout(n, m, r).slices
    return (
        *(sl[k] for k in ("psi", "eps", "s", "x", "dx")),
        *(sl[k].start for k in ("saturated", "sensor_fault")),
    )


def _adaptation_vector(
    gains: ControllerGains, reg: Regressors, psi: np.ndarray, arm: Arm
) -> np.ndarray:
    """Γ⁻¹ as an (r,) diagonal: the explicit gain, or scaled per base parameter."""
    if gains.adaptation is None:
        return normalized_adaptation(reg, psi, arm, gains.adaptation_rate)
    adaptation, r = gains.adaptation, reg.n_base
    a = np.asarray(adaptation, dtype=float)
    if a.ndim == 0:
        a = np.full(r, float(a))
    if a.shape != (r,) or np.any(a <= 0):
        raise IlcPinError(
            f"adaptation (Γ⁻¹) must be a positive scalar or ({r},) vector; "
            f"got {np.asarray(adaptation).tolist()}"
        )
    return a
