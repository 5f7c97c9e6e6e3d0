"""The simulated plant: one trial of the true arm under the controller, or of the ideal impedance.

The **arm plant** integrates the true URDF model (Pinocchio's ABA with the
arm's own inertial parameters) under ``τ + Jᵀ f_ext`` with RK4, at
``substeps`` steps per control period; the controller runs at its own rate
with the torque held in between (zero-order hold) and sees only ``q, q̇``,
the measured force and the reference. The **ideal plant** integrates the
target impedance itself (eq. 6) with the environment: what a perfect
controller would produce.

A trial that produces NaN, leaves the joint limits or meets a singularity
stops early and comes back marked failed, with the record up to that point;
the controller's estimate is restored to its value at the start of the
trial, so nothing of a failed trial leaks into the next one.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .controller import AdaptiveImpedanceController, Excitation
from .cost import Cost, CostParts
from .environment import Environment, ForceSensor, as_environment
from .errors import IlcPinError
from .impedance import TargetImpedance
from .robot import Arm
from .trajectory import vectorised

Trajectory = Callable[[float], np.ndarray]
"""A task-space trajectory: time [s] → position, shape (m,)."""


@dataclass
class Rollout:
    """Everything one trial produced, sampled at the control rate.

    Arrays have ``K`` rows (samples). Joint-space arrays of an ideal-plant
    trial have zero columns.

    Attributes:
        t: Sample times [s], (K,).
        x, xdot: Task position [m] and velocity [m/s], (K, m).
        x_r: Reference of the target impedance, (K, m).
        x_t: Task trajectory to track (zeros if none was given), (K, m).
        f_ext: True interaction force [N], (K, m).
        f_measured: Force the controller saw [N], (K, m).
        q, dq: Joint positions and velocities, (K, n).
        tau: Joint torques applied (after saturation) [N·m], (K, n).
        eps: Impedance error ε, (K, m).
        psi: Base-parameter estimate Ψ̂_b, (K, r).
        saturated: Whether the torque hit an effort limit, (K,).
        sensor_fault: Whether the force sensor gave a non-finite sample, (K,).
        lyapunov: ``[½ sᵀ M s, ½ Ψ̃ᵀ Γ Ψ̃]`` with the true M and Ψ, (K, 2).
        Q_e, r_e: The controller's frozen excitation data at the end, (r, r)
            and (r,), or empty before excitation.
        plant: ``"arm"`` or ``"ideal"``.
        status: ``"ok"``; ``"failed"`` (it stopped early); or ``"degraded"``
            (it ran to its end, but the force sensor gave non-finite samples
            or the estimate hit its bound). Only ``"ok"`` trials count for
            learning.
        reason: Why a trial failed or is degraded.
        T_e: Excitation time [s] (in the trial that reached it), or NaN.
        meta: JSON-serialisable metadata.
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x_r: np.ndarray
    x_t: np.ndarray
    f_ext: np.ndarray
    f_measured: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    eps: np.ndarray
    psi: np.ndarray
    saturated: np.ndarray
    lyapunov: np.ndarray
    sensor_fault: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    Q_e: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    r_e: np.ndarray = field(default_factory=lambda: np.zeros(0))
    plant: str = "arm"
    status: str = "ok"
    reason: str = ""
    T_e: float = float("nan")
    meta: dict = field(default_factory=dict)

    _SCALARS = ("plant", "status", "reason", "T_e", "meta")

    @property
    def failed(self) -> bool:
        """True if the trial does not count: it stopped early or is degraded."""
        return self.status != "ok"

    def cost(self, cost: Cost) -> CostParts:
        """``V`` of this trial (eq. 7) and its parts."""
        return cost.evaluate(self.t, self.x, self.x_t, self.f_ext)

    def save(self, path: str | Path) -> Path:
        """Write the rollout to a compressed ``.npz`` file; returns its path."""
        path = Path(path)
        arrays = {
            f.name: getattr(self, f.name) for f in fields(self) if f.name not in self._SCALARS
        }
        header = {k: getattr(self, k) for k in self._SCALARS}
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:  # written whole, then renamed: a kill leaves no half file
            np.savez_compressed(f, header=np.array(json.dumps(header)), **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Rollout:
        """Read a rollout written by :meth:`save`."""
        try:
            with np.load(path) as data:
                header = json.loads(str(data["header"]))
                arrays = {k: data[k] for k in data.files if k != "header"}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise IlcPinError(f"{path}: not a rollout file written by Rollout.save ({e})") from e
        try:
            return cls(**arrays, **header)
        except TypeError as e:
            raise IlcPinError(
                f"{path}: a rollout of another ilc-pin version ({e}); rerun the trial"
            ) from e


class _Log:
    """Rows of a rollout, appended tick by tick."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {}

    def add(self, **values: object) -> None:
        for k, v in values.items():
            self.rows.setdefault(k, []).append(v)

    def array(self, key: str, width: int) -> np.ndarray:
        rows = self.rows.get(key, [])
        return np.array(rows, dtype=float).reshape(len(rows), width)


def simulate(
    arm: Arm,
    controller: AdaptiveImpedanceController,
    environment: Environment | Callable | None,
    reference: Trajectory,
    duration: float,
    q0: np.ndarray,
    dq0: np.ndarray | None = None,
    *,
    task: Trajectory | None = None,
    sensor: ForceSensor | None = None,
    substeps: int = 1,
    keep_estimate: bool = True,
    manipulability_threshold: float = 1e-4,
    record_lyapunov: bool = True,
    friction: np.ndarray | float = 0.0,
    engine: str = "auto",
) -> Rollout:
    """One trial of the true arm under the adaptive impedance controller.

    Args:
        arm: The plant: the true arm (its inertial parameters are the truth).
        controller: The controller (its own estimate, carried over between
            trials unless ``keep_estimate`` is False).
        environment: Force field on the end effector, in task coordinates
            relative to ``controller.origin``: an Environment, a callable
            ``f(x, xdot, t)``, or None for free space.
        reference: ``x_r(t)`` for the target impedance.
        duration: Trial length [s].
        q0: Initial joint positions, shape (n,).
        dq0: Initial joint velocities (default zero).
        task: ``x_t(t)``, recorded for the cost (default: zeros).
        sensor: Force sensor between the environment and the controller
            (default: perfect).
        substeps: RK4 steps of the plant per control period. One is enough
            at 1 kHz: on the paper's cases V moves by < 2·10⁻⁷ (relative)
            from 1 to 16 substeps, on the soft-body experiment by < 10⁻⁵.
        keep_estimate: Carry the controller's estimate over from the last trial.
        manipulability_threshold: ``√det(J Jᵀ)`` below which the trial fails
            as singular.
        record_lyapunov: Record ``L`` (costs one CRBA per tick).
        friction: Viscous joint friction of the plant, ``τ_f = −b ⊙ q̇``
            [N·m·s/rad], scalar or (n,); the controller does not model it.
        engine: ``"python"``: this function's loop (the reference);
            ``"compiled"``: :func:`ilc_pin.fastpath.simulate_compiled`, the
            same trial in generated C; ``"auto"``: compiled when the
            environment and sensor have a compiled form, else Python.

    Returns:
        The trial's :class:`Rollout`.
    """
    if engine not in ("auto", "compiled", "python"):
        raise IlcPinError(f"unknown engine {engine!r}; use 'auto', 'compiled' or 'python'")
    if engine != "python":
        from . import fastpath  # it builds on this module

        env = as_environment(environment, arm.task_dim)
        if engine == "compiled" or not fastpath.unsupported_reason(env, sensor):
            return fastpath.simulate_compiled(
                arm, controller, env, reference, duration, q0, dq0, task=task, sensor=sensor,
                substeps=substeps, keep_estimate=keep_estimate,
                manipulability_threshold=manipulability_threshold,
                record_lyapunov=record_lyapunov, friction=friction,
            )  # fmt: skip
    n, m = arm.nv, arm.task_dim
    if controller.n != n or controller.m != m:
        raise IlcPinError(
            f"controller is for n = {controller.n}, m = {controller.m}; the arm has "
            f"n = {n}, m = {m}"
        )
    environment = as_environment(environment, m)
    q = np.array(q0, dtype=float)
    dq = np.zeros(n) if dq0 is None else np.array(dq0, dtype=float)
    sensor = sensor or ForceSensor()
    sensor.reset()
    origin = controller.origin
    dt = controller.dt
    h = dt / substeps
    steps = int(round(duration / dt))
    lower, upper = arm.lower_limit, arm.upper_limit
    psi_true = controller.reg.base.project(arm.inertial_parameters())
    Gamma = controller.adaptation
    snapshot = controller.snapshot()
    controller.reset(q, dq, 0.0, keep_estimate=keep_estimate)
    log = _Log()

    def interaction(q_: np.ndarray, dq_: np.ndarray, t_: float) -> tuple[np.ndarray, ...]:
        x, J = arm.task_position_and_jacobian(q_)
        x = x - origin
        xdot = J @ dq_
        return x, xdot, environment.force(x, xdot, t_), J

    b = np.broadcast_to(np.asarray(friction, dtype=float), (n,))

    def external_torque(q_: np.ndarray, dq_: np.ndarray, t_: float) -> np.ndarray:
        _, _, f, J = interaction(q_, dq_, t_)
        return J.T @ f - b * dq_

    status, reason = "ok", ""
    for k in range(steps + 1):
        t = k * dt
        x, xdot, f, J = interaction(q, dq, t)
        f_meas = sensor.measure(f)
        x_r = np.asarray(reference(t), dtype=float)
        tau = controller.tick(t, q, dq, f_meas, x_r)
        lyap = [np.nan, np.nan]
        if record_lyapunov:
            s = controller.s
            e = controller.psi - psi_true
            lyap = [0.5 * s @ arm.mass_matrix(q) @ s, 0.5 * e @ (e / Gamma)]
        log.add(
            t=t,
            x=x,
            xdot=xdot,
            x_r=x_r,
            f=f,
            f_meas=f_meas,
            q=q.copy(),
            dq=dq.copy(),
            tau=tau,
            eps=controller.eps,
            psi=controller.psi.copy(),
            saturated=controller.saturated,
            sensor_fault=controller.sensor_fault,
            lyapunov=lyap,
            x_t=np.zeros(m) if task is None else np.asarray(task(t), dtype=float),
        )
        problem = check_state(arm, q, dq, tau, J, lower, upper, manipulability_threshold)
        if problem:
            status, reason = "failed", f"t = {t:.3f} s: {problem}"
            break
        if k == steps:
            break
        for i in range(substeps):  # τ held over the control period
            q, dq = plant_step(arm, q, dq, tau, t + i * h, h, external_torque)
    faults = np.array(log.rows["sensor_fault"], dtype=bool)
    status, reason, excitation = conclude_trial(
        controller, snapshot, status, reason, np.array(log.rows["t"]), faults
    )
    return Rollout(
        t=np.array(log.rows["t"]),
        x=log.array("x", m),
        xdot=log.array("xdot", m),
        x_r=log.array("x_r", m),
        x_t=log.array("x_t", m),
        f_ext=log.array("f", m),
        f_measured=log.array("f_meas", m),
        q=log.array("q", n),
        dq=log.array("dq", n),
        tau=log.array("tau", n),
        eps=log.array("eps", m),
        psi=log.array("psi", controller.r),
        saturated=np.array(log.rows["saturated"], dtype=bool),
        sensor_fault=faults,
        lyapunov=log.array("lyapunov", 2),
        plant="arm",
        status=status,
        reason=reason,
        **trial_record(arm, controller, excitation, substeps, "python"),
    )


def trial_record(
    arm: Arm,
    controller: AdaptiveImpedanceController,
    excitation: Excitation | None,
    substeps: int,
    engine: str,
) -> dict:
    """The :class:`Rollout` fields of an arm trial beside its arrays: excitation data and meta."""
    return dict(
        Q_e=excitation.Q_e if excitation is not None else np.zeros((0, 0)),
        r_e=excitation.r_e if excitation is not None else np.zeros(0),
        T_e=excitation.T_e if excitation is not None else float("nan"),
        meta={
            "arm": arm.name,
            "ee_frame": arm.ee_frame,
            "task": arm.task,
            "dt": controller.dt,
            "substeps": substeps,
            "projected": controller.projected,
            "engine": engine,
        },
    )


def conclude_trial(
    controller: AdaptiveImpedanceController,
    snapshot: tuple,
    status: str,
    reason: str,
    t: np.ndarray,
    faults: np.ndarray,
) -> tuple[str, str, Excitation | None]:
    """A trial's final status and the excitation data it keeps; undoes a trial that does not count.

    Args:
        controller: The controller after the trial.
        snapshot: ``controller.snapshot()`` from before the trial.
        status: ``"ok"`` or ``"failed"`` (it stopped early).
        reason: Why it failed.
        t: Sample times [s], (K,).
        faults: Whether each force sample was not finite, (K,).

    Returns:
        ``(status, reason, excitation)``: a finished trial with sensor faults
        or a projected estimate is ``"degraded"``; the excitation data is that
        of an ``"ok"`` trial, else None.
    """
    if status == "ok":
        problems = []
        if faults.any():
            problems.append(
                f"the force sensor gave {int(faults.sum())} non-finite samples "
                f"(first at t = {float(t[faults][0]):.3f} s)"
            )
        if controller.projected:
            problems.append(
                f"the estimate reached its bound (estimate_radius = "
                f"{controller.estimate_radius:.4g}) at {controller.projected} ticks: the "
                "adaptation diverged"
            )
        if problems:
            status, reason = "degraded", "; ".join(problems)
    if status != "ok":
        controller.restore(snapshot)  # nothing of a trial that does not count leaks out
    return status, reason, controller.excitation if status == "ok" else None


def plant_step(
    arm: Arm,
    q: np.ndarray,
    dq: np.ndarray,
    tau: np.ndarray,
    t: float,
    h: float,
    external_torque: Callable[[np.ndarray, np.ndarray, float], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of the true arm, ``M q̈ + C q̇ + G = τ + τ_ext(q, q̇, t)``, by Pinocchio's ABA.

    Args:
        arm: The arm (true parameters).
        q: Joint positions at ``t``, shape (n,).
        dq: Joint velocities at ``t``, shape (n,).
        tau: Joint torques, held over the step, shape (n,).
        t: Time [s].
        h: Step [s].
        external_torque: ``τ_ext(q, q̇, t)``, e.g. ``Jᵀ f_ext``; default none.

    Returns:
        ``(q, q̇)`` at ``t + h``.
    """

    def accel(q_: np.ndarray, v_: np.ndarray, t_: float) -> np.ndarray:
        total = tau if external_torque is None else tau + external_torque(q_, v_, t_)
        return arm.forward_dynamics(q_, v_, total)

    return rk4_step(accel, q, dq, t, h)


def rk4_step(
    accel: Callable[[np.ndarray, np.ndarray, float], np.ndarray],
    x: np.ndarray,
    v: np.ndarray,
    t: float,
    h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of the second-order system ``ẍ = accel(x, ẋ, t)``.

    Returns:
        ``(x, ẋ)`` at ``t + h``.
    """
    a1 = accel(x, v, t)
    x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
    a2 = accel(x2, v2, t + 0.5 * h)
    x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
    a3 = accel(x3, v3, t + 0.5 * h)
    x4, v4 = x + h * v3, v + h * a3
    a4 = accel(x4, v4, t + h)
    return x + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def check_state(
    arm: Arm,
    q: np.ndarray,
    dq: np.ndarray,
    tau: np.ndarray,
    J: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    manipulability_threshold: float,
) -> str:
    """Why the trial must stop at this state, or ``""``."""
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(tau))):
        return "the state or the torque is not finite (NaN or inf)"
    outside = np.flatnonzero((q < lower) | (q > upper))
    if outside.size:
        j = int(outside[0])
        return (
            f"joint {arm.joint_names[j]!r} left its limits: q = {q[j]:.4f} not in "
            f"[{lower[j]:.4f}, {upper[j]:.4f}]"
        )
    w = float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
    if w < manipulability_threshold:
        return f"singular configuration: manipulability √det(J Jᵀ) = {w:.2e}"
    return ""


def integrate_ideal(
    impedance: TargetImpedance,
    environment: Environment,
    reference: Callable[[np.ndarray], np.ndarray],
    duration: float,
    x0: np.ndarray,
    xdot0: np.ndarray | None = None,
    *,
    dt: float = 1e-3,
    substeps: int = 4,
) -> tuple[np.ndarray, ...]:
    """Integrate the target impedance (eq. 6) with RK4, for one trial or a batch.

    Args:
        impedance: The target model.
        environment: Force field, in the same task coordinates.
        reference: Vectorised ``x_r``: sample times (N,) → (N, m), or (N, P, m)
            for a batch of P trials.
        duration: Trial length [s].
        x0: Initial position, shape (m,) or (P, m).
        xdot0: Initial velocity (default zero), shape of ``x0``.
        dt: Sampling period of the record [s].
        substeps: RK4 steps per sample.

    Returns:
        ``(t, x, xdot, x_r, f_ext)`` with ``t`` of shape (K,) and the others
        (K, *x0.shape).
    """
    x = np.array(x0, dtype=float)
    v = np.zeros_like(x) if xdot0 is None else np.array(xdot0, dtype=float)
    h = dt / substeps
    steps = int(round(duration / dt))
    # x_r at every half step of the fine grid, computed once
    table = np.broadcast_to(
        np.asarray(reference(0.5 * h * np.arange(2 * steps * substeps + 1)), dtype=float),
        (2 * steps * substeps + 1, *x.shape),
    )
    M_inv, C, G = impedance.F_prime, impedance.C_D, impedance.G_D

    def accel(x_: np.ndarray, v_: np.ndarray, t_: float) -> np.ndarray:
        x_r = table[int(round(t_ / (0.5 * h)))]  # RK4 evaluates at half steps only
        f = environment.force(x_, v_, t_)
        return (f - v_ @ C.T - (x_ - x_r) @ G.T) @ M_inv.T  # eq. (6) solved for ẍ

    record: dict[str, list] = {"x": [], "v": [], "f": []}
    for k in range(steps + 1):
        record["x"].append(x)
        record["v"].append(v)
        record["f"].append(environment.force(x, v, k * dt))
        if k == steps or not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            break
        for i in range(substeps):
            x, v = rk4_step(accel, x, v, (k * substeps + i) * h, h)
    K = len(record["x"])
    times = dt * np.arange(K)
    x_r = table[:: 2 * substeps][:K]
    return (times, *(np.array(record[k]) for k in ("x", "v")), np.array(x_r), np.array(record["f"]))


def simulate_ideal(
    impedance: TargetImpedance,
    environment: Environment | Callable | None,
    reference: Trajectory,
    duration: float,
    x0: np.ndarray,
    xdot0: np.ndarray | None = None,
    *,
    dt: float = 1e-3,
    substeps: int = 4,
    task: Trajectory | None = None,
) -> Rollout:
    """The target impedance (eq. 6) integrated directly with the environment.

    What a perfect controller would produce; see :func:`integrate_ideal`.

    Args:
        impedance: The target model.
        environment: Force field, in the same task coordinates.
        reference: ``x_r(t)``.
        duration: Trial length [s].
        x0: Initial task position, shape (m,).
        xdot0: Initial task velocity (default zero).
        dt: Sampling period of the record [s].
        substeps: RK4 steps per sample.
        task: ``x_t(t)``, recorded for the cost.
    """
    m = impedance.dim
    t, x, v, x_r, f = integrate_ideal(
        impedance,
        as_environment(environment, m),
        vectorised(reference),
        duration,
        x0,
        xdot0,
        dt=dt,
        substeps=substeps,
    )
    K = len(t)
    finite = bool(np.all(np.isfinite(x[-1])) and np.all(np.isfinite(v[-1])))
    empty = np.zeros((K, 0))
    return Rollout(
        t=t,
        x=x,
        xdot=v,
        x_r=x_r,
        x_t=np.zeros((K, m)) if task is None else vectorised(task)(t),
        f_ext=f,
        f_measured=f,
        q=empty,
        dq=empty,
        tau=empty,
        eps=np.zeros((K, m)),
        psi=empty,
        saturated=np.zeros(K, dtype=bool),
        sensor_fault=np.zeros(K, dtype=bool),
        lyapunov=np.full((K, 2), np.nan),
        plant="ideal",
        status="ok" if finite else "failed",
        reason="" if finite else f"t = {t[-1]:.3f} s: the state is not finite",
        meta={"dt": dt, "substeps": substeps},
    )
