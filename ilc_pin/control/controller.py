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

import casadi as ca
import numpy as np

from ..arrays import checked_vector
from ..model.arm import Arm
from ..symbolic.regressors import Regressors
from .excitation import CompositeLearning, EstimateBound, Excitation
from .gains import ControllerGains
from .impedance import TargetImpedance
from .inputs import (
    adaptation_vector,
    base_estimate,
    checked_impedance,
    checked_setup,
    reset_inputs,
    tick_inputs,
)
from .law import (
    MAX_FORCE,
    Damping,
    gain_vector,
    tick_evaluator,
    tick_function,
)
from .layouts import record_layout, state_layout
from .readable import ReadableState
from .realtime import CompiledRun
from .state import ControllerState
from .stepping import RealTimeStepping


class AdaptiveImpedanceController(ReadableState, RealTimeStepping):
    """The adaptive impedance controller of paper §IV for any arm; it alone writes its attributes.

    Two ways to run it: :meth:`tick` at any times (the reference law, in
    NumPy around one compiled tick), or :meth:`start` and then :meth:`step`
    once per control period: the hard real-time path, one compiled call per
    tick, for a robot's loop.

    Args:
        arm: The arm: only its kinematics, regressor structure and effort
            limits are used, and, with ``gravity = "robot"``, the gravity of
            its nominal inertial parameters (the robot's own compensation),
            never as the controller's estimate.
        impedance: Target impedance (eq. 6) of the task dimension.
        initial_parameters: The controller's initial estimate: the full π̂
            (10 per body) or base parameters Ψ̂_b.
        gains: Controller gains (with the torque-rate limit and the gravity mode).
        origin: Task origin ``x₀`` [m], shape (m,); default 0 (world frame).
        regressors: Regressors to use; default those of ``arm``.

    The readable state of the last tick (``psi``, ``eps``, ``s``, ``x``,
    ``xdot``, ``tau``, ``tau_held``, ``saturated``, ``rate_limited``,
    ``sensor_fault``, ``t``) is documented with its properties.

    Attributes:
        projected: Ticks of this trial at which :meth:`project` pulled Ψ̂ back.
        learning: The composite learning (filters, window, excitation data).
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
        self.origin = checked_setup(arm, impedance, g, origin)
        self.n, self.m = arm.nv, arm.task_dim
        self.reg = regressors or Regressors.for_arm(arm)
        self.r = self.reg.n_base
        self.impedance = impedance
        self.dt = 1.0 / g.rate
        self.effort_limit = np.where(arm.effort_limit > 0, arm.effort_limit, np.inf)
        self.joint_limits = (arm.lower_limit.copy(), arm.upper_limit.copy())  # for a robot's loop
        self.joint_names = list(arm.joint_names)
        self.rate_limit = g.rate_limits(self.n)
        self.robot_gravity = g.gravity == "robot"
        self.psi_gravity = (
            self.reg.base.project(arm.inertial_parameters())
            if self.robot_gravity
            else np.zeros(self.r)
        )
        self.psi_initial = base_estimate(self.reg, initial_parameters)
        self.adaptation = adaptation_vector(g, self.reg, self.psi_initial, arm)
        self.bound = EstimateBound.around(self.psi_initial, self.adaptation, g.estimate_radius)
        self.estimate_radius = self.bound.radius
        self.damping = Damping(g.K1 is None, g.null_damping is None and arm.is_redundant)
        self.gain_vector = controller_gains(impedance, g, self.n, self.psi_initial)
        self._tick = tick_evaluator(self.reg, self.n, self.m, self.damping)
        self._functions: dict | None = None
        self._psi = self.psi_initial.copy()
        self.learning = _composite_learning(g, self.n, self.r, self.dt)
        self._filter: tuple[float, np.ndarray, np.ndarray] | None = None
        self._record_slices = _record_slices(self.n, self.m, self.r)
        self._run: CompiledRun | None = None
        self.reset(np.zeros(self.n), np.zeros(self.n))

    @property
    def tick_function(self) -> ca.Function:
        """The compiled tick (:func:`.law.build_tick`); its ``gains`` input is ``gain_vector``."""
        return tick_function(self.reg, self.n, self.m, self.damping)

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
        q, dq, t, self.q_rest = reset_inputs(self, q, dq, t, q_rest)
        self._leave_run()
        if not keep_estimate:
            self._psi = self.psi_initial.copy()
        if not keep_excitation:
            self.learning.excitation = None
        x, xdot, self.x_a, self.x_a_input = filter_start(self, q, dq)
        self._x, self._xdot = x, xdot
        self._eps, self._s = np.zeros(self.m), np.zeros(self.n)
        self._tau, self._tau_held = np.zeros(self.n), np.zeros(self.n)
        self._saturated = self._sensor_fault = self._rate_limited = False
        self.q_last, self.dq_last = q.copy(), dq.copy()
        self.projected = 0
        self.last_force = np.zeros(self.m)
        self.psi_rate = np.zeros(self.r)
        self._t = float(t)
        self.learning.reset(t, self.reg.momentum_base(q, dq))

    def _leave_run(self) -> None:
        """End a compiled run, handing its last state back to the reference tick."""
        run, self._run = self._run, None
        if run is not None:
            run.hand_back()

    def export_state(self) -> ControllerState:
        """The learning state now: Ψ̂, the excitation data, the window and the time."""
        return ControllerState(self.psi, self.excitation, self.learning.window, self.t)

    def load_state(self, state: ControllerState) -> None:
        """Take a learning state back (undo a trial, start a trial in another process, resume)."""
        self._leave_run()
        self._psi = checked_vector(state.psi, self.r, "the state's estimate psi")
        self.learning.excitation = state.excitation
        if state.window is not None:
            self.learning.window = state.window.copy()

    def set_impedance(self, impedance: TargetImpedance) -> None:
        """Obey another target impedance from the next :meth:`reset` (trial) on; nothing compiles.

        The impedance enters the compiled tick and the closed loop only as
        runtime inputs, so this replaces ``impedance``, ``gain_vector``
        and the cached filter step (Φ, Γ_u); Ψ̂, the excitation data and the
        window carry over. Meant between trials: mid-trial the next tick uses
        it (ε jumps), and a run of :meth:`start` ends (start again).
        Check a candidate first with :func:`~ilc_pin.control.stability.impedance_problem`.

        Raises:
            InputError: Not a :class:`.TargetImpedance`, or of another dimension.
        """
        checked_impedance(impedance, self.m, "the controller's task")
        self._leave_run()  # the run's constants hold the old impedance
        self.impedance = impedance
        self.gain_vector = controller_gains(impedance, self.gains, self.n, self.psi_initial)
        self._filter = None

    def _propagate(self, dt: float) -> None:
        """Advance x_a exactly (eq. 16, input held) and Ψ̂ by one step of eq. (34).

        The regressor term ``−Γ⁻¹ Yᵀ s`` is integrated explicitly, the
        prediction-error term implicitly (see
        :meth:`~ilc_pin.control.excitation.CompositeLearning.implicit_step`).
        """
        Phi, Gamma_u = self.filter_step(dt)
        self.x_a = Phi @ self.x_a + Gamma_u @ self.x_a_input
        gain = self.gains.K2 * self.adaptation
        self._psi = self.project(
            self.learning.implicit_step(self._psi + dt * self.psi_rate, dt, gain)
        )

    def filter_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Φ, Γ_u)`` of eq. (16) over ``dt`` (:meth:`.TargetImpedance.filter_step`), cached."""
        if self._filter is None or abs(self._filter[0] - dt) > 1e-12 * dt:
            self._filter = (dt, *self.impedance.filter_step(dt))
        return self._filter[1], self._filter[2]

    def project(self, psi: np.ndarray) -> np.ndarray:
        """``Ψ̂`` brought back into its bound (:meth:`.EstimateBound.project`), counted."""
        psi, pulled = self.bound.project(psi)
        self.projected += pulled
        return psi

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """``g(q)`` [N·m], (n,), the robot adds with ``gravity = "robot"`` (zeros in ``"command"``).

        The gravity torque of the nominal inertial parameters of the arm the
        controller was given, as the robot's own compensation knows it.
        """
        if not self.robot_gravity:
            return np.zeros(self.n)
        return self.reg.filtered_bias_base(q, np.zeros(self.n)) @ self.psi_gravity

    def tick(
        self, t: float, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray, x_r: np.ndarray
    ) -> np.ndarray:
        """One control tick at any time ``t`` (the reference law): the torque until the next.

        NumPy around the CasADi tick of :func:`~ilc_pin.control.law.build_tick`;
        ticks may come at any times. :meth:`step` computes the same in one
        compiled call; a tick after steps goes on from where they left.

        Args:
            t: Time [s]; must not decrease.
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            f_ext: Measured task-space force on the end effector, shape (m,).
            x_r: Reference ``x_r(t)`` of the target impedance, shape (m,).

        Returns:
            Joint torques after the torque-rate and effort limits (without
            ``g(q)`` in ``"robot"`` gravity mode), shape (n,).

        Raises:
            InputError: ``t`` before the last tick or not finite; ``q``, ``dq``,
                ``x_r`` not finite or of another shape; ``f_ext`` of another
                shape (a NaN or inf force is a sensor fault: see ``sensor_fault``).
        """
        t, q, dq, f_ext, x_r = tick_inputs(self, t, q, dq, f_ext, x_r)  # before any change
        self._leave_run()  # take the state back from the compiled steps
        dt = t - self._t
        if dt > 0:
            self._propagate(dt)
        self._sensor_fault, f_ext = _held_force(f_ext, self.last_force)
        self.last_force = f_ext
        tau, eps, s, _, Y, Y_p, Y_b, J, x, dx, _, _ = self._tick(
            q, dq, f_ext, x_r, self.x_a, self.origin, self._psi, self.q_rest, self.gain_vector
        )
        self.learning.update(t, dt, Y_p, Y_b, J.T @ f_ext, self._tau_held)
        self.x_a_input = self.impedance.G_prime @ x_r + self.impedance.F_prime @ f_ext
        gravity = self.gravity_torque(q)
        step = self.rate_limit * self.dt  # per command, at the nominal period (law.limited_torque)
        rated = np.clip(tau - gravity, self._tau - step, self._tau + step)
        self._tau = np.clip(rated, -self.effort_limit, self.effort_limit)
        self._tau_held = self._tau + gravity
        self._saturated = bool(np.any(self._tau != rated))
        self._rate_limited = bool(np.any(rated != tau - gravity))
        # eq. (34) without K₂ e_p (see _propagate), while the law's torque is applied (law.py)
        paused = self._sensor_fault or self._saturated
        self.psi_rate = np.zeros(self.r) if paused else -self.adaptation * (Y.T @ s)
        self._eps, self._s, self._x, self._xdot = eps, s, x, dx
        self.q_last, self.dq_last = q, dq
        self._t = t
        return self._tau

    def resume_compiled(self, state: np.ndarray, record: np.ndarray, t: float, ticks: int) -> None:
        """Take over what compiled ticks left: the inverse of :func:`.layouts.pack_state`.

        Args:
            state: The state after the last tick, full or lean.
            record: That tick's record.
            t: That tick's time [s].
            ticks: Ticks of the stretch at which the estimate was projected.
        """
        regression, S = _compiled_state(state, self.n, self.m, self.r)
        R = {k: record[sl] for k, sl in self._record_slices.items()}
        eps, s, x, dx = R["eps"], R["s"], R["x"], R["dx"]
        saturated, rate_limited, fault = R["saturated"], R["rate_limited"], R["sensor_fault"]
        self._eps, self._s, self._x, self._xdot = eps.copy(), s.copy(), x.copy(), dx.copy()
        self._saturated, self._rate_limited = bool(saturated[0]), bool(rate_limited[0])
        self._sensor_fault = bool(fault[0])
        self.projected += ticks
        self._t = t
        self._tau, self._tau_held = S["command"], S["tau"]
        self.x_a, self.x_a_input, self.psi_rate = S["x_a"], S["x_a_input"], S["psi_rate"]
        self._psi, self.last_force = S["psi"], S["last_force"]
        self.q_last, self.dq_last = S["q_last"], S["dq_last"]
        if regression:
            self.learning.load_filter_values(S)


def filter_start(
    controller: AdaptiveImpedanceController, q: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(x, ẋ, x_a, ẋ_a input)`` at the start of a trial under the controller's impedance.

    ``x_a = ẋ + Ξ x`` makes ε(0) = 0; the held input ``Ω x_a`` makes
    ``ẋ_a = 0`` until the first tick.
    """
    reg, impedance = controller.reg, controller.impedance
    x = reg.task_position(q) - controller.origin
    xdot = reg.task_jacobian(q) @ dq
    x_a = xdot + impedance.Xi @ x
    return x, xdot, x_a, impedance.Omega @ x_a


def controller_gains(
    impedance: TargetImpedance, gains: ControllerGains, n: int, psi_prior: np.ndarray
) -> np.ndarray:
    """The ``gains`` input of the compiled tick (:func:`~.law.gain_vector`) for this impedance."""
    K1, K_N = gains.explicit_dampings(impedance.dim, n)
    rates = (gains.posture_gain, gains.task_damping, gains.null_damping_rate)
    return gain_vector(impedance, K1, K_N, rates, psi_prior, n)


def _held_force(f_ext: np.ndarray, last_force: np.ndarray) -> tuple[bool, np.ndarray]:
    """``(sensor fault, force used)``: a faulty sample (not finite, or absurd) holds the last.

    Absurd is of :data:`~.law.MAX_FORCE` or more, as in the compiled update.
    """
    fault = not bool(np.all(np.abs(f_ext) < MAX_FORCE))
    return fault, last_force if fault else f_ext  # the estimate skips a faulty sample


def _composite_learning(gains: ControllerGains, n: int, r: int, dt: float) -> CompositeLearning:
    """The composite learning of eq. (29–35) for these gains at the control period ``dt``."""
    window = round(gains.window / dt)
    return CompositeLearning(
        n, r, gains.alpha, window, gains.excitation_threshold, gains.excitation_check_period
    )


def _compiled_state(
    state: np.ndarray, n: int, m: int, r: int
) -> tuple[bool, dict[str, np.ndarray]]:
    """Whether a compiled state vector carries the regression filters, and its parts (copies)."""
    regression = state.size == state_layout(n, m, r, True).size
    return regression, {
        k: v.copy() for k, v in state_layout(n, m, r, regression).split(state).items()
    }


def _record_slices(n: int, m: int, r: int) -> dict[str, slice]:
    """Where a compiled record keeps each of its entries."""
    return record_layout(n, m, r).slices
