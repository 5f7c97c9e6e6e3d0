"""Benchmark baseline: one closed-loop step in plain NumPy, with Pinocchio called per tick.

:class:`BaselineStep` computes what
:meth:`ilc_pin.control.controller.AdaptiveImpedanceController.tick` followed by
the plant step of :mod:`ilc_pin.sim.trial` compute (docs/method.md §2–8), without
CasADi: every model quantity comes from a Pinocchio call at the current
state, every piece of algebra is written out in NumPy. It is the yardstick
the compiled fast path is measured against, so it is meant to be the
straightforward implementation a careful engineer would write, not a
deliberately slow one.

Controller tick at ``(t, q, q̇, f, x_r)`` (``n`` joints, ``m`` task
dimensions, ``r`` base parameters):

* kinematics: ``x = φ(q) − x₀``, ``J``, ``J̇`` from one
  ``pin.computeJointJacobiansTimeVariation`` pass, rows of the
  ``LOCAL_WORLD_ALIGNED`` frame Jacobian (task ``"xy"`` or ``"xyz"``);
* filter and errors: ``ẋ_a = −Ω x_a + G' x_r + F' f`` (eq. 16, corrected),
  ``ε = ẋ + Ξ x − x_a`` (eq. 18), ``x_e = x_a − Ξ x``,
  ``ẋ_e = ẋ_a − Ξ ẋ``;
* joint reference velocity ``q̇_r = J⁺ x_e + N q̇₀`` (docs/method.md §4) with
  ``J⁺ = Jᵀ A⁻¹``, ``A = J Jᵀ``, ``N = I − J⁺ J``, ``q̇₀ = −k₀ (q − q_rest)``.
  Written as ``q̇_r = q̇₀ + Jᵀ λ`` with ``λ = A⁻¹ z``, ``z = x_e − J q̇₀``
  (since ``N q̇₀ = q̇₀ − J⁺ J q̇₀``), its exact time derivative along
  ``(q̇, ẋ_a)`` (``f`` and ``x_r`` held, as in the reference controller) is

  ``q̈_r = q̈₀ + J̇ᵀ λ + Jᵀ λ̇``, ``λ̇ = A⁻¹ (ż − Ȧ λ)``,
  ``Ȧ = J̇ Jᵀ + J J̇ᵀ``, ``ż = ẋ_e − J̇ q̇₀ − J q̈₀``, ``q̈₀ = −k₀ q̇``,

  which is ``d(J⁺) x_e + J⁺ ẋ_e + Ṅ q̇₀ + N q̈₀`` with
  ``d(J⁺) = (J̇ᵀ − J⁺ Ȧ) A⁻¹`` and ``Ṅ = −d(J⁺) J − J⁺ J̇`` expanded;
* regressors from ``Y_rnea(q, v, a)`` = ``pin.computeJointTorqueRegressor``,
  ``Y_rnea π = M a + h(q, v) + G`` (every call includes gravity):

  - Slotine–Li ``Y π = M q̈_r + C(q, q̇) q̇_r + G`` with the Christoffel
    ``C`` by polarisation, ``C(q, v) w = ¼ [h(v + w) − h(v − w)]``:
    ``Y = Y_rnea(q, 0, q̈_r) + ¼ [Y_rnea(q, q̇ + q̇_r, 0) − Y_rnea(q, q̇ − q̇_r, 0)]``
    (the two gravity terms of the bracket cancel, the first keeps one);
  - momentum ``Y_p π = M q̇``: ``Y_p = Y_rnea(q, 0, q̇) − Y_rnea(q, 0, 0)``;
  - bias ``Y_b π = −C(q, q̇)ᵀ q̇ + G``, using ``C(q, v)ᵀ v = ∂T/∂q`` with
    ``T = ½ Σ_k v_kᵀ I_k v_k`` (``v_k`` body ``k``'s spatial velocity in its
    joint frame, ``I_k`` its spatial inertia, linear in its 10 parameters):
    ``∂T/∂q = Σ_k (∂v_k/∂q)ᵀ I_k v_k``. Pinocchio gives ``∂v_k/∂q``
    (``getJointVelocityDerivatives``, ``LOCAL``) and the regressor of
    ``I_k v_k`` (``bodyRegressor(0, v_k)``, 6 × 10), so the block of body
    ``k`` of the regressor of ``Cᵀ q̇`` is ``(∂v_k/∂q)ᵀ bodyRegressor(0, v_k)``:
    exact, with one derivative pass instead of the ``2 n`` regressor calls
    of polarising ``C`` column by column;

  all mapped to base parameters as the project does
  (:func:`ilc_pin.symbolic.regressors.base_functions`): ``Y_base = Y[:, independent]``;
* torque ``τ = Y Ψ̂ − Jᵀ f − Jᵀ K₁ J s − K_N s``, ``s = q̇ − q̇_r``, with
  ``K₁ = k₁ Λ̂₀(q)`` and ``K_N = k_N M̂₀(q)`` when the gains leave them out,
  saturated at the effort limits (the gradient term of eq. 34 pauses on a saturated tick);
* composite learning (eq. 29–35, docs/method.md §6): the filters ``W_p, W_b, y``
  (trapezoidal inputs, the held torque zero-order hold), the sliding window
  ``Q = ∫ WᵀW``, ``r = ∫ Wᵀ y``, the excitation check ``λ_min(Q) ≥ λ̄`` at
  ``t₀ + k · excitation_check_period`` (k ≥ 1); at the next tick the update
  ``Ψ̂̇ = −Γ⁻¹ (Yᵀ s + K₂ e_p)`` with the regressor term explicit and the
  prediction-error term implicit, then the projection onto the Γ-ellipsoid
  around Ψ̂₀, and the exact update of ``x_a`` with its input held.

Plant: ``substeps`` RK4 steps of the true arm, ``M q̈ + C q̇ + G = τ + Jᵀ f_ext``
by ``pin.aba``, the environment force re-evaluated at every RK4 stage (the
one at the tick's state, which the controller measures, is reused for the
first stage).

The controller side reads only the kinematics and the regressor structure
of the model (``computeJointTorqueRegressor`` does not use the model's
inertias); it has its own ``pin.Data``, the plant another.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pinocchio as pin
import scipy.linalg

from ilc_pin.arrays import as_matrix, positive_definite
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.excitation import Excitation
from ilc_pin.control.law import MAX_FORCE
from ilc_pin.environments import Environment
from ilc_pin.errors import IlcPinError, TaskError
from ilc_pin.experiment.setup import build
from ilc_pin.model.arm import Arm

_TASK_ROWS = {"xy": 2, "xyz": 3}
_PERIOD_RTOL = 1e-9  # periods closer than this are one period (t_k − t_{k−1} jitters by ulps)
_TIME_TOLERANCE = 1e-9  # clock jitter [s] below which a tick is on time for an excitation check


def _same_period(a: float, b: float) -> bool:
    """Whether two tick intervals [s] are the same period up to rounding."""
    return abs(a - b) <= _PERIOD_RTOL * b


class BaselineStep:
    """Controller tick + plant integration of one control period, NumPy and Pinocchio only.

    Args:
        controller: The reference controller to copy: its gains, impedance,
            current and initial estimate, excitation data, origin, effort
            limits and base-parameter map. Its state is not shared (nor
            changed) afterwards.
        arm: The true arm (plant); its kinematics and structure are also the
            controller's (the same URDF), its inertias only the plant's.
        environment: Force field on the end effector, in task coordinates
            relative to ``controller.origin``.
        substeps: RK4 steps of the plant per control period ``1 / rate``.

    Attributes (readable state, updated by :meth:`tick`): ``psi`` (r,),
    ``eps`` (m,), ``s`` (n,), ``x``, ``xdot``, ``x_a`` (m,), ``tau`` (n,),
    ``saturated``, ``sensor_fault``, ``projected``, ``excitation``, as in the
    reference controller.
    """

    def __init__(
        self,
        controller: AdaptiveImpedanceController,
        arm: Arm,
        environment: Environment,
        substeps: int = 1,
    ):
        if arm.task not in _TASK_ROWS:
            raise TaskError(
                f"the baseline supports tasks {', '.join(_TASK_ROWS)}; the arm's task is "
                f"{arm.task!r}: load the arm with task='xyz' (or 'xy' for a planar arm)"
            )
        if controller.n != arm.nv or controller.m != arm.task_dim:
            raise IlcPinError(
                f"controller is for n = {controller.n}, m = {controller.m}; the arm has "
                f"n = {arm.nv}, m = {arm.task_dim}"
            )
        if substeps < 1:
            raise IlcPinError(f"substeps must be at least 1, got {substeps}")
        g = controller.gains
        imp = controller.impedance
        self.n, self.m, self.r = arm.nv, arm.task_dim, controller.r
        self.model = arm.model
        self.frame = arm.ee_frame_id
        self.environment = environment
        self.substeps = int(substeps)
        self.dt = controller.dt
        self.origin = controller.origin.copy()
        self.effort_limit = controller.effort_limit.copy()
        self.independent = np.asarray(controller.reg.base.independent)
        self.Xi, self.Omega = imp.Xi, imp.Omega
        self.G_prime, self.F_prime = imp.G_prime, imp.F_prime
        # explicit dampings, or shaped by the prior's inertia M̂₀ (controller.damping)
        self.K1 = None if g.K1 is None else positive_definite(g.K1, self.m, "K1")
        shaped_null = g.null_damping is None and self.n > self.m
        self.K_N = None if shaped_null else as_matrix(g.null_damping or 0.0, self.n, "null_damping")
        self.k1, self.kN = g.task_damping, g.null_damping_rate
        self.k0 = g.posture_gain
        self.K2 = g.K2
        self.alpha = g.alpha
        self.threshold = g.excitation_threshold
        self.check_period = g.excitation_check_period
        self.window_length = max(1, round(g.window / self.dt))
        self.adaptation = controller.adaptation.copy()  # Γ⁻¹ diagonal, (r,)
        self.metric = (1.0 / self.adaptation) / np.mean(1.0 / self.adaptation)  # Γ / γ̄
        self.estimate_radius = controller.estimate_radius
        self.psi_initial = controller.psi_initial.copy()
        self.psi = controller.psi.copy()
        e = controller.excitation
        self.excitation = None if e is None else Excitation(e.T_e, e.Q_e.copy(), e.r_e.copy())
        self._data = self.model.createData()  # controller's workspace
        self._plant_data = self.model.createData()
        self._filter: tuple[float, np.ndarray, np.ndarray] | None = None
        self.reset(np.zeros(self.n), np.zeros(self.n))

    # ------------------------------------------------------------------ state

    def reset(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        t: float = 0.0,
        keep_estimate: bool = True,
        keep_excitation: bool = True,
        q_rest: np.ndarray | None = None,
    ) -> None:
        """Start a trial at ``(q, q̇)``, as ``AdaptiveImpedanceController.reset``.

        Args:
            q: Joint positions [rad], shape (n,).
            dq: Joint velocities [rad/s], shape (n,).
            t: Trial start time [s].
            keep_estimate: Keep Ψ̂ (else restart from the initial estimate).
            keep_excitation: Keep the frozen ``Q_e, r_e``.
            q_rest: Rest posture of the null-space term; default ``q``.
        """
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        if not keep_estimate:
            self.psi = self.psi_initial.copy()
        if not keep_excitation:
            self.excitation = None
        self.q_rest = q.copy() if q_rest is None else np.asarray(q_rest, dtype=float)
        x, J, _ = self._kinematics(q, dq)
        self.x = x
        self.xdot = J @ dq
        self.x_a = self.xdot + self.Xi @ self.x  # ε(0) = 0
        self.eps = np.zeros(self.m)
        self.s = np.zeros(self.n)
        self.tau = np.zeros(self.n)
        self.saturated = False
        self.sensor_fault = False
        self.projected = 0
        self._last_force = np.zeros(self.m)
        self._t = float(t)
        self._t0 = float(t)
        self._x_a_input = self.Omega @ self.x_a  # ẋ_a = 0 until the first tick
        self._psi_rate = np.zeros(self.r)
        self._implicit: tuple[float, np.ndarray, np.ndarray] | None = None
        self._W_p = np.zeros((self.n, self.r))
        self._W_b = np.zeros((self.n, self.r))
        self._y = np.zeros(self.n)
        zero = np.zeros(self.n)
        self._Y_p0 = (self._rnea_regressor(q, zero, dq) - self._rnea_regressor(q, zero, zero))[
            :, self.independent
        ]
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._samples: deque = deque()
        self._Q = np.zeros((self.r, self.r))
        self._r = np.zeros(self.r)
        self._next_check = float(t) + self.check_period  # first check one period in

    # ------------------------------------------------------------ model calls

    def _kinematics(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, ...]:
        """``x = φ(q) − x₀`` (m,), ``J`` (m, n) and ``J̇`` (m, n) from one Pinocchio pass."""
        model, data, m = self.model, self._data, self.m
        pin.computeJointJacobiansTimeVariation(model, data, q, dq)
        oMf = pin.updateFramePlacement(model, data, self.frame)
        J = pin.getFrameJacobian(model, data, self.frame, pin.LOCAL_WORLD_ALIGNED)[:m]
        dJ = pin.getFrameJacobianTimeVariation(model, data, self.frame, pin.LOCAL_WORLD_ALIGNED)
        return oMf.translation[:m] - self.origin, J, dJ[:m]

    def _rnea_regressor(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``Y_rnea`` with ``Y_rnea π = M a + h(q, v) + G``, full parameters, (n, 10 · n_bodies)."""
        return pin.computeJointTorqueRegressor(self.model, self._data, q, v, a).copy()

    def _coriolis_transpose_regressor(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Regressor of ``C(q, q̇)ᵀ q̇ = ∂T/∂q`` (see the module docstring), (n, 10 · n_bodies)."""
        model, data = self.model, self._data
        pin.computeForwardKinematicsDerivatives(model, data, q, dq, np.zeros(self.n))
        out = np.empty((self.n, 10 * (model.njoints - 1)))
        zero = pin.Motion.Zero()
        for j in range(1, model.njoints):
            dv_dq, _ = pin.getJointVelocityDerivatives(model, data, j, pin.LOCAL)
            out[:, 10 * (j - 1) : 10 * j] = dv_dq.T @ pin.bodyRegressor(zero, data.v[j])
        return out

    # ------------------------------------------------------------------- tick

    def tick(
        self, t: float, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray, x_r: np.ndarray
    ) -> np.ndarray:
        """One control tick, as ``AdaptiveImpedanceController.tick``.

        Args:
            t: Time [s]; must not decrease.
            q: Joint positions [rad], shape (n,).
            dq: Joint velocities [rad/s], shape (n,).
            f_ext: Measured task-space force [N], shape (m,).
            x_r: Reference ``x_r(t)`` [m], shape (m,).

        Returns:
            Joint torques after saturation [N·m], shape (n,).
        """
        dt = t - self._t
        if dt < 0:
            raise IlcPinError(f"time went backwards: step at t = {t} after t = {self._t}")
        if dt > 0:
            self._propagate(dt)
        f = np.asarray(f_ext, dtype=float)
        self.sensor_fault = not bool(np.all(np.abs(f) < MAX_FORCE))  # not finite, or absurd
        if self.sensor_fault:  # hold the last good force; the estimate skips this sample
            f = self._last_force
        self._last_force = f
        x_r = np.asarray(x_r, dtype=float)
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)

        x, J, dJ = self._kinematics(q, dq)
        dx = J @ dq
        dx_a = -self.Omega @ self.x_a + self.G_prime @ x_r + self.F_prime @ f  # eq. (16)
        eps = dx + self.Xi @ x - self.x_a  # eq. (18)
        x_e = self.x_a - self.Xi @ x
        dx_e = dx_a - self.Xi @ dx
        # q̇_r = J⁺ x_e + N q̇₀ = q̇₀ + Jᵀ λ and its exact derivative (module docstring)
        qdot_0 = -self.k0 * (q - self.q_rest)
        qddot_0 = -self.k0 * dq
        A_inv = np.linalg.inv(J @ J.T)  # (m, m)
        lam = A_inv @ (x_e - J @ qdot_0)
        dA = dJ @ J.T
        dA = dA + dA.T
        dz = dx_e - dJ @ qdot_0 - J @ qddot_0
        dlam = A_inv @ (dz - dA @ lam)
        qdot_r = qdot_0 + J.T @ lam
        qddot_r = qddot_0 + dJ.T @ lam + J.T @ dlam
        s = dq - qdot_r

        zero = np.zeros(self.n)
        Y_g = self._rnea_regressor(q, zero, zero)  # G
        Y_full = (
            self._rnea_regressor(q, zero, qddot_r)  # M q̈_r + G
            + 0.25 * self._rnea_regressor(q, dq + qdot_r, zero)
            - 0.25 * self._rnea_regressor(q, dq - qdot_r, zero)  # C(q, q̇) q̇_r
        )
        Y_p_full = self._rnea_regressor(q, zero, dq) - Y_g  # M q̇
        Y_b_full = Y_g - self._coriolis_transpose_regressor(q, dq)  # −Cᵀ q̇ + G
        cols = self.independent
        Y, Y_p, Y_b = Y_full[:, cols], Y_p_full[:, cols], Y_b_full[:, cols]

        if self.K1 is None or self.K_N is None:  # the prior's mass matrix M̂₀(q), column by column
            G0 = Y_g[:, cols] @ self.psi_initial
            M0 = np.column_stack(
                [
                    self._rnea_regressor(q, zero, e)[:, cols] @ self.psi_initial - G0
                    for e in np.eye(self.n)
                ]
            )
        eps_s = J @ s
        if self.K1 is None:  # k₁ Jᵀ Λ̂₀ J s with Λ̂₀ = (J M̂₀⁻¹ Jᵀ)⁻¹, lightly regularised
            A = J @ np.linalg.solve(M0, J.T)
            task = (
                self.k1
                * J.T
                @ np.linalg.solve(A + 1e-9 * np.trace(A) / self.m * np.eye(self.m), eps_s)
            )
        else:
            task = J.T @ (self.K1 @ eps_s)
        null = self.kN * M0 @ s if self.K_N is None else self.K_N @ s
        tau = Y @ self.psi - J.T @ f - task - null
        tau_ext = J.T @ f
        self._update_regression(t, dt, Y_p, Y_b, tau_ext)
        self._x_a_input = self.G_prime @ x_r + self.F_prime @ f
        tau_sat = np.clip(tau, -self.effort_limit, self.effort_limit)
        self.saturated = bool(np.any(tau_sat != tau))
        paused = self.sensor_fault or self.saturated  # eq. (34) while the law's torque is applied
        self._psi_rate = np.zeros(self.r) if paused else -self.adaptation * (Y.T @ s)
        self.tau = tau_sat
        self.eps, self.s, self.x, self.xdot = eps, s, x, dx
        self._previous = (Y_p, Y_b, tau_ext)
        self._t = t
        return tau_sat

    def _propagate(self, dt: float) -> None:
        """``x_a`` exactly over ``dt`` (input held), then Ψ̂ by one step of eq. (34).

        ``x_a(t + dt) = e^{−Ω dt} x_a + Ω⁻¹ (I − e^{−Ω dt}) u``; the regressor term
        of the update is explicit, the prediction-error term implicit:
        ``(I + dt K₂ Γ⁻¹ Q_e) Ψ̂⁺ = Ψ̂ + dt (−Γ⁻¹ Yᵀ s + K₂ Γ⁻¹ r_e)``.
        """
        if self._filter is None or not _same_period(self._filter[0], dt):
            decay = scipy.linalg.expm(-self.Omega * dt)
            self._filter = (dt, decay, np.linalg.solve(self.Omega, np.eye(self.m) - decay))
        _, decay, gain = self._filter
        self.x_a = decay @ self.x_a + gain @ self._x_a_input
        rhs = self.psi + dt * self._psi_rate
        if self.excitation is None or self.K2 == 0:
            self.psi = self.project(rhs)
            return
        if self._implicit is None or not _same_period(self._implicit[0], dt):
            rate = self.K2 * self.adaptation
            A = np.eye(self.r) + dt * rate[:, None] * self.excitation.Q_e
            self._implicit = (dt, np.linalg.inv(A), dt * rate * self.excitation.r_e)
        _, A_inv, b = self._implicit
        self.psi = self.project(A_inv @ (rhs + b))

    def project(self, psi: np.ndarray) -> np.ndarray:
        """Ψ̂ pulled back radially into ``(Ψ̂ − Ψ̂₀)ᵀ Γ (Ψ̂ − Ψ̂₀) ≤ ρ² γ̄``, shape (r,)."""
        d = psi - self.psi_initial
        size = float(np.sqrt(d @ (self.metric * d)))
        if size <= self.estimate_radius:
            return psi
        self.projected += 1
        return self.psi_initial + d * (self.estimate_radius / size)

    def _update_regression(
        self, t: float, dt: float, Y_p: np.ndarray, Y_b: np.ndarray, tau_ext: np.ndarray
    ) -> None:
        """Filters ``W_p, W_b, y`` (eq. 29–30), window ``Q, r`` (eq. 33, 35), ``T_e`` (eq. 32)."""
        alpha = self.alpha
        if self._previous is not None and dt > 0:
            a = np.exp(-alpha * dt)
            Y_p_prev, Y_b_prev, tau_ext_prev = self._previous
            self._W_p = a * self._W_p + (1 - a) * 0.5 * (Y_p_prev + Y_p)
            self._W_b = a * self._W_b + (1 - a) * 0.5 * (Y_b_prev + Y_b)
            self._y = a * self._y + (1 - a) * (self.tau + 0.5 * (tau_ext_prev + tau_ext))
        if self.excitation is not None or dt == 0:
            return
        decay = np.exp(-alpha * (t - self._t0))
        W = alpha * (Y_p - self._W_p) - alpha * decay * self._Y_p0 + self._W_b
        dQ, dr = dt * (W.T @ W), dt * (W.T @ self._y)
        self._Q += dQ
        self._r += dr
        self._samples.append((dQ, dr))
        if len(self._samples) > self.window_length:
            old_Q, old_r = self._samples.popleft()
            self._Q -= old_Q
            self._r -= old_r
        if t >= self._next_check - _TIME_TOLERANCE:  # checks on the grid t₀ + k · period
            self._next_check += self.check_period
            if np.linalg.eigvalsh(0.5 * (self._Q + self._Q.T))[0] >= self.threshold:
                self.excitation = Excitation(t - self._t0, self._Q.copy(), self._r.copy())
                self._implicit = None

    # ------------------------------------------------------------------ plant

    def _interaction(self, q: np.ndarray, dq: np.ndarray, t: float) -> tuple[np.ndarray, ...]:
        """Plant side: ``J`` (m, n) and the environment force ``f(x, ẋ, t)`` [N] (m,)."""
        model, data = self.model, self._plant_data
        J = pin.computeFrameJacobian(model, data, q, self.frame, pin.LOCAL_WORLD_ALIGNED)[: self.m]
        x = data.oMf[self.frame].translation[: self.m] - self.origin
        return J, self.environment.force(x, J @ dq, t)

    def _acceleration(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, J: np.ndarray, f: np.ndarray
    ) -> np.ndarray:
        """``q̈`` of the true arm under ``τ + Jᵀ f`` by ABA, shape (n,)."""
        return pin.aba(self.model, self._plant_data, q, dq, tau + J.T @ f)

    def step(
        self, t: float, q: np.ndarray, dq: np.ndarray, x_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measure the force, tick, and integrate the true arm over one control period.

        Args:
            t: Time of the tick [s].
            q: Joint positions [rad], shape (n,).
            dq: Joint velocities [rad/s], shape (n,).
            x_r: Reference ``x_r(t)`` [m], shape (m,).

        Returns:
            ``(q, q̇)`` at ``t + 1 / rate``, each (n,), and the torque applied
            over the period [N·m], (n,).
        """
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        J, f = self._interaction(q, dq, t)
        tau = self.tick(t, q, dq, f, x_r)
        h = self.dt / self.substeps
        for i in range(self.substeps):  # classical RK4, τ held (ZOH)
            t_i = t + i * h
            if i > 0:
                J, f = self._interaction(q, dq, t_i)
            a1 = self._acceleration(q, dq, tau, J, f)
            q2, v2 = q + 0.5 * h * dq, dq + 0.5 * h * a1
            a2 = self._acceleration(q2, v2, tau, *self._interaction(q2, v2, t_i + 0.5 * h))
            q3, v3 = q + 0.5 * h * v2, dq + 0.5 * h * a2
            a3 = self._acceleration(q3, v3, tau, *self._interaction(q3, v3, t_i + 0.5 * h))
            q4, v4 = q + h * v3, dq + h * a3
            a4 = self._acceleration(q4, v4, tau, *self._interaction(q4, v4, t_i + h))
            q, dq = (
                q + h / 6 * (dq + 2 * v2 + 2 * v3 + v4),
                dq + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4),
            )
        return q, dq, tau


def bench_scenario(name: str, theta: np.ndarray | None, repeats: int) -> None:
    """Print the median cost of :meth:`BaselineStep.step` beside the project's ticks."""
    from timing import per_call_us  # bench/ is on sys.path when run as a script

    from ilc_pin.experiment.scenario import Scenario

    s = build(Scenario.load(name))
    reference = s.reference.at(s.theta0 if theta is None else theta)
    c = s.controller()
    baseline = BaselineStep(c, s.true_arm, s.environment)
    q0, dq0, f0 = s.q0.copy(), np.zeros(len(s.q0)), np.zeros(c.m)
    calls = (repeats + 1) * 200  # what per_call_us makes, at its default inner = 200
    x_r = reference.sample(c.dt * np.arange(calls))  # sampled ahead: not part of a step
    state = {"k": 0, "q": q0, "dq": dq0}

    def step() -> None:  # the closed loop, along its own trajectory
        k = state["k"]
        state["q"], state["dq"], _ = baseline.step(k * c.dt, state["q"], state["dq"], x_r[k])
        state["k"] += 1

    def tick() -> None:
        k = state["k"]
        baseline.tick(k * c.dt, q0, dq0, f0, x_r[k])
        state["k"] += 1

    def project_tick() -> None:
        k = state["k"]
        c.tick(k * c.dt, q0, dq0, f0, x_r[k])
        state["k"] += 1

    rows = []
    baseline.reset(q0, dq0)
    rows.append(("BaselineStep.step (tick + 1 RK4)", per_call_us(step, repeats)))
    baseline.reset(q0, dq0)
    state["k"] = 0
    rows.append(("BaselineStep.tick", per_call_us(tick, repeats)))
    c.reset(q0, dq0)
    state["k"] = 0
    rows.append(("controller.tick (CasADi + NumPy)", per_call_us(project_tick, repeats)))
    c.start(q0, dq0, reference)
    rows.append(("controller.step (compiled)", per_call_us(lambda: c.step(q0, dq0, f0), repeats)))
    for label, (median, iqr) in rows:
        print(f"{name:<16}{label:<34}{median:10.1f}{iqr:9.1f}")


def main() -> None:
    """Time :meth:`BaselineStep.step` on the paper's scenario and on the Panda."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--repeats", type=int, default=20, help="batches of 200 calls")
    args = parser.parse_args()
    print(f"{'scenario':<16}{'':<34}{'median µs':>10}{'IQR µs':>9}")
    bench_scenario("paper-s1-ks100", np.array([0.6, 0.4]), args.repeats)
    bench_scenario("panda-wall", None, args.repeats)


if __name__ == "__main__":
    main()
