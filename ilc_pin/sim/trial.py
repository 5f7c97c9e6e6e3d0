"""One trial of the true arm under the controller: what every engine takes and shares.

The **arm plant** integrates the true model under ``τ + Jᵀ f_ext − b ⊙ q̇``
with RK4 (:mod:`ilc_pin.integrators`) at ``substeps`` steps per control
period; the controller runs at its own rate with the torque held in between
(zero-order hold) and sees only ``q, q̇``, the measured force and the
reference. The engines differ in how they compute this, not in what: the
interaction closure, the plant's acceleration and the assembly of the
:class:`~ilc_pin.sim.rollout.Rollout` are written once, here, for NumPy
and CasADi alike.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..control.excitation import Excitation
from ..environments.base import Environment
from ..environments.sensor import ForceSensor
from ..errors import IlcPinError
from ..model.arm import Arm
from ..trajectory import vectorised
from .rollout import Rollout, Trajectory


@dataclass
class Trial:
    """Everything one trial of the arm plant needs (see :func:`ilc_pin.sim.engines.simulate`).

    Attributes:
        arm: The plant: the true arm (its inertial parameters are the truth).
        controller: The controller (its estimate carries over between trials).
        environment: Force field on the end effector, in task coordinates
            relative to ``controller.origin``.
        reference: ``x_r(t)`` for the target impedance.
        duration: Trial length [s].
        q0: Initial joint positions, (n,).
        dq0: Initial joint velocities, (n,).
        task: ``x_t(t)``, recorded for the cost (None: zeros).
        sensor: Force sensor between the environment and the controller.
        substeps: RK4 steps of the plant per control period.
        keep_estimate: Carry the controller's estimate over from the last trial.
        manipulability_threshold: ``√det(J Jᵀ)`` below which the trial fails.
        record_lyapunov: Record ``L`` (one mass matrix per sample).
        friction: Viscous joint friction of the plant [N·m·s/rad], (n,).
        backend: For compiled engines: ``"auto"``, ``"compiled"`` or ``"vm"``.
        limits: The plant's joint limits, lower and upper, (n,) each.
        joint_names: The plant's joint names.
    """

    arm: Arm
    controller: AdaptiveImpedanceController
    environment: Environment
    reference: Trajectory
    duration: float
    q0: np.ndarray
    dq0: np.ndarray
    task: Trajectory | None = None
    sensor: ForceSensor = field(default_factory=ForceSensor)
    substeps: int = 1
    keep_estimate: bool = True
    manipulability_threshold: float = 1e-4
    record_lyapunov: bool = True
    friction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    backend: str = "auto"

    def __post_init__(self) -> None:
        n, m = self.arm.nv, self.arm.task_dim
        c = self.controller
        if c.n != n or c.m != m:
            raise IlcPinError(
                f"controller is for n = {c.n}, m = {c.m}; the arm has n = {n}, m = {m}"
            )
        self.q0 = np.array(self.q0, dtype=float)
        self.dq0 = np.array(self.dq0, dtype=float)
        self.friction = np.broadcast_to(np.asarray(self.friction, dtype=float), (n,)).copy()
        if self.substeps < 1:
            raise IlcPinError(f"substeps must be at least 1, got {self.substeps}")
        self.limits = (self.arm.lower_limit, self.arm.upper_limit)  # read once: checked per stretch
        self.joint_names = self.arm.joint_names

    @property
    def steps(self) -> int:
        """Control periods in the trial (the record has one sample more)."""
        return int(round(self.duration / self.controller.dt))


def interaction(
    kinematics: Callable[[Any], tuple[Any, Any]],
    force: Callable[[Any, Any, Any], Any],
    origin: Any,
) -> Callable[[Any, Any, Any], tuple[Any, Any, Any, Any]]:
    """``(q, q̇, t) ↦ (x, ẋ, f_ext, J)``: where the end effector is and what it feels.

    Args:
        kinematics: ``q ↦ (φ(q), J(q))``, NumPy or CasADi.
        force: The environment's force at ``(x, ẋ, t)``.
        origin: Task origin ``x₀``: ``x = φ(q) − x₀``.
    """

    def at(q: Any, dq: Any, t: Any) -> tuple[Any, Any, Any, Any]:
        x, J = kinematics(q)
        x = x - origin
        xdot = J @ dq
        return x, xdot, force(x, xdot, t), J

    return at


def plant_acceleration(
    dynamics: Callable[[Any, Any, Any], Any],
    contact: Callable[[Any, Any, Any], tuple[Any, Any, Any, Any]],
    tau: Any,
    friction: Any,
) -> Callable[[Any, Any, Any], Any]:
    """``(q, q̇, t) ↦ q̈`` of ``M q̈ + C q̇ + G = τ + Jᵀ f_ext − b ⊙ q̇``, ``τ`` held.

    Args:
        dynamics: Forward dynamics ``(q, q̇, τ) ↦ q̈`` of the true arm.
        contact: :func:`interaction` of the true arm.
        tau: The held torque, (n,).
        friction: Viscous friction ``b``, (n,).
    """

    def accel(q: Any, dq: Any, t: Any) -> Any:
        _, _, f, J = contact(q, dq, t)
        return dynamics(q, dq, tau + J.T @ f - friction * dq)

    return accel


def assemble_rollout(
    trial: Trial,
    record: Mapping[str, np.ndarray],
    status: str,
    reason: str,
    excitation: Excitation | None,
    engine: str,
) -> Rollout:
    """The :class:`Rollout` of an arm trial from its per-tick arrays.

    Args:
        trial: The trial.
        record: ``t`` (K,), ``x, xdot, x_r, f_ext, f_measured, eps`` (K, m),
            ``q, dq, tau, s`` (K, n), ``psi`` (K, r), ``saturated,
            sensor_fault`` (K,).
        status: Final status.
        reason: Why it failed or is degraded.
        excitation: The excitation data the trial keeps (None if it does not count).
        engine: Name of the engine that ran it.
    """
    arm, controller = trial.arm, trial.controller
    t = np.asarray(record["t"], dtype=float)
    K, m = len(t), arm.task_dim
    lyapunov = np.full((K, 2), np.nan)
    if trial.record_lyapunov:
        psi_true = controller.reg.base.project(arm.inertial_parameters())
        e = record["psi"] - psi_true
        lyapunov[:, 1] = 0.5 * np.einsum("ki,ki->k", e, e / controller.adaptation)
        for k, (qk, sk) in enumerate(zip(record["q"], record["s"], strict=True)):
            lyapunov[k, 0] = 0.5 * sk @ arm.mass_matrix(qk) @ sk
    x_t = np.zeros((K, m)) if trial.task is None else vectorised(trial.task)(t)
    arrays = {k: np.array(record[k], dtype=float) for k in Rollout.ARRAYS if k in record}
    return Rollout(
        t=t,
        x_t=np.asarray(x_t, dtype=float).reshape(K, m),
        saturated=np.asarray(record["saturated"], dtype=bool),
        sensor_fault=np.asarray(record["sensor_fault"], dtype=bool),
        lyapunov=lyapunov,
        plant="arm",
        status=status,
        reason=reason,
        Q_e=excitation.Q_e if excitation is not None else np.zeros((0, 0)),
        r_e=excitation.r_e if excitation is not None else np.zeros(0),
        T_e=excitation.T_e if excitation is not None else float("nan"),
        meta={
            "arm": arm.name,
            "ee_frame": arm.ee_frame,
            "task": arm.task,
            "dt": controller.dt,
            "substeps": trial.substeps,
            "projected": controller.projected,
            "engine": engine,
        },
        **arrays,
    )
