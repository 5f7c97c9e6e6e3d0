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

from ..arrays import checked_duration, checked_number, checked_vector, show
from ..control.controller import AdaptiveImpedanceController
from ..control.excitation import Excitation
from ..environments.base import Environment
from ..environments.sensor import ForceSensor
from ..errors import InputError
from ..model.arm import Arm
from ..trajectory import checked_samples, vectorised
from .contact_step import check_rk4_step
from .lyapunov import lyapunov_terms
from .rollout import Rollout, Trajectory, excitation_fields

MAX_SAMPLES = 10_000_000
"""Most samples (control ticks, or ideal-plant samples) in one trial."""
MAX_RK4_STEPS = 100_000_000
"""Most RK4 steps of the plant in one trial (samples × substeps)."""
BACKENDS = ("auto", "compiled", "vm")
"""The ``backend`` choices of the compiled engine."""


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
        reference_samples: ``x_r`` at every control tick, (steps + 1, m), checked finite.

    Raises:
        InputError: Any value of the wrong shape, not finite or out of range
            (a duration that is not > 0 or gives no control tick, ``q0`` of
            another length, a reference that is not finite, ...), in one line
            naming it; nothing has run.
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
        if not isinstance(self.arm, Arm) or not isinstance(
            self.controller, AdaptiveImpedanceController
        ):
            raise InputError(
                f"a trial needs an Arm and an AdaptiveImpedanceController; got "
                f"{type(self.arm).__name__} and {type(self.controller).__name__}"
            )
        n, m = self.arm.nv, self.arm.task_dim
        c = self.controller
        if c.n != n or c.m != m:
            raise InputError(
                f"controller is for n = {c.n}, m = {c.m}; the arm has n = {n}, m = {m}"
            )
        if not isinstance(self.environment, Environment):
            raise InputError(f"environment must be an Environment; got {show(self.environment)}")
        if not all(callable(getattr(self.sensor, k, None)) for k in ("measure", "reset")):
            raise InputError(f"sensor must be a ForceSensor (or like one); got {show(self.sensor)}")
        self.duration = checked_duration(self.duration)
        self.substeps = int(checked_number(self.substeps, "substeps", low=1, integer=True))
        trial_size(self.duration, c.dt, self.substeps, "control ticks")
        self.q0 = checked_vector(self.q0, n, "q0 (initial joint positions)")
        self.dq0 = checked_vector(self.dq0, n, "dq0 (initial joint velocities)")
        self.friction = friction_vector(self.friction, n)
        self.manipulability_threshold = checked_number(
            self.manipulability_threshold, "manipulability_threshold", low=0.0
        )
        if self.backend not in BACKENDS:
            raise InputError(f"unknown backend {self.backend!r}; use one of {', '.join(BACKENDS)}")
        times = c.dt * np.arange(self.steps + 1)
        self.reference_samples = checked_samples(self.reference, times, m, "the reference x_r(t)")
        if self.task is not None:
            checked_samples(self.task, times, m, "the task x_t(t)")
        self.limits = (self.arm.lower_limit, self.arm.upper_limit)  # read once: checked per stretch
        self.joint_names = self.arm.joint_names
        check_arm_contact(self.arm, self.q0, self.environment, c.dt, self.substeps, "substeps")

    @property
    def steps(self) -> int:
        """Control periods in the trial (the record has one sample more)."""
        return int(round(self.duration / self.controller.dt))


def trial_size(duration: float, dt: float, substeps: int, what: str) -> int:
    """The periods of a trial of ``duration`` sampled every ``dt``, once they fit the limits.

    Raises:
        InputError: No period at all, more than :data:`MAX_SAMPLES` samples,
            or more than :data:`MAX_RK4_STEPS` RK4 steps.
    """
    steps = round(duration / dt)
    if steps < 1:
        raise InputError(
            f"duration = {duration:g} s is shorter than one period ({dt:g} s): a trial needs "
            f"at least one of its {what}"
        )
    if steps + 1 > MAX_SAMPLES or steps * substeps > MAX_RK4_STEPS:
        raise InputError(
            f"duration = {duration:g} s is {steps:.3g} {what} of {dt:g} s with {substeps} RK4 "
            f"substeps each; at most {MAX_SAMPLES:.0e} samples and {MAX_RK4_STEPS:.0e} steps: "
            "run a shorter trial"
        )
    return int(steps)


def contact_constants(environment: Environment) -> tuple[float, float]:
    """The stiffness [N/m] and damping [N·s/m] of an environment's contact; 0 for none.

    Read the same way for every environment type: a registered type's
    constructor arguments are its scenario keys
    (:meth:`~ilc_pin.environments.base.Environment.config_parameters`), and
    the built-in contacts and fields name their material constants
    ``stiffness`` and ``damping`` and keep them as attributes of those names.
    A type without such an argument (free space, a user callable) has none.
    """
    keys = type(environment).config_parameters()
    values = []
    for name in ("stiffness", "damping"):
        value = getattr(environment, name, 0.0) if name in keys else 0.0
        number = float(value) if isinstance(value, (int, float, np.floating)) else 0.0
        values.append(abs(number) if np.isfinite(number) else 0.0)
    return values[0], values[1]


def smallest_apparent_mass(arm: Arm, q: np.ndarray) -> float:
    """The lightest the end effector is to a force at ``q`` [kg]: ``1 / λ_max(J_p M⁻¹ J_pᵀ)``.

    ``J_p`` is the position part of the task Jacobian (the coordinates an
    environment acts on), so this is the smallest eigenvalue of the
    operational-space inertia a contact pushes against.
    """
    J = arm.task_jacobian(q)[: min(arm.task_dim, 3)]
    mobility = J @ np.linalg.solve(arm.mass_matrix(q), J.T)
    return 1.0 / max(float(np.linalg.eigvalsh(0.5 * (mobility + mobility.T))[-1]), 1e-300)


def check_arm_contact(
    arm: Arm, q0: np.ndarray, environment: Environment, period: float, substeps: int, fix: str
) -> None:
    """Refuse an environment too stiff for the arm plant's RK4 step ``period / substeps``.

    The contact acts on the smallest apparent mass of the end effector at
    ``q0`` (:func:`smallest_apparent_mass`); the controller's torque is held
    over the period, so only the environment's stiffness and damping enter
    the substeps (see :func:`~ilc_pin.sim.contact_step.check_rk4_step`).

    Raises:
        UnstableGains: One line with the stiffness, ``ω h`` and the substeps that would hold.
    """
    stiffness, damping = contact_constants(environment)
    if stiffness == damping == 0.0:
        return
    mass = smallest_apparent_mass(arm, q0)
    what = f"the arm plant (apparent mass {mass:.3g} kg at q0)"
    check_rk4_step(what, mass, damping, stiffness, stiffness, period, substeps, fix)


def friction_vector(friction: Any, n: int) -> np.ndarray:
    """Viscous joint friction as (n,): one number for every joint, or one per joint, all >= 0.

    An empty array (the default of :class:`Trial`) is no friction.

    Raises:
        InputError: Another size, or a negative or non-finite entry.
    """
    try:
        array = np.asarray(friction, dtype=float)
        array = np.zeros(n) if array.shape == (0,) else array
        good = array.ndim == 0 or array.shape == (n,)
    except (TypeError, ValueError):
        good = False
    if not good or not (np.all(np.isfinite(array)) and np.all(array >= 0)):
        raise InputError(
            f"friction must be one number or {n} numbers, all finite and >= 0 [N·m·s/rad]; "
            f"got {show(friction)}"
        )
    return np.broadcast_to(array, (n,)).copy()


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


class TickRecord:
    """The per-tick rows of an arm trial that an engine steps in Python, then its arrays.

    What :func:`assemble_rollout` takes as ``record``: the state, force and
    reference of each tick, the controller's torque, ε, s and Ψ̂ after it,
    and its saturation and sensor-fault flags.
    """

    KEYS = ("t", "x", "xdot", "x_r", "f_ext", "f_measured", "q", "dq", "tau", "eps", "s", "psi")
    """The per-tick arrays, beside the two flags."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {k: [] for k in (*self.KEYS, "saturated", "sensor_fault")}

    def add(self, controller: AdaptiveImpedanceController, *values: Any) -> None:
        """One tick: ``t, x, ẋ, x_r, f_ext, f_measured, q, q̇, τ`` (copies), then ε, s, Ψ̂."""
        state = (*(np.array(v, copy=True) for v in values), controller.eps, controller.s,
                 controller.psi.copy())  # fmt: skip
        for key, value in zip(self.KEYS, state, strict=True):
            self.rows[key].append(value)
        self.rows["saturated"].append(controller.saturated)
        self.rows["sensor_fault"].append(controller.sensor_fault)

    @property
    def last_time(self) -> float:
        """The time of the last tick recorded [s] (0 before any)."""
        return float(self.rows["t"][-1]) if self.rows["t"] else 0.0

    def arrays(self) -> dict[str, np.ndarray]:
        """Every row as one array."""
        return {k: np.array(v) for k, v in self.rows.items()}


def assemble_rollout(
    trial: Trial,
    record: Mapping[str, np.ndarray],
    status: str,
    reason: str,
    excitation: Excitation | None,
    engine: str,
) -> Rollout:
    """The :class:`~.Rollout` of an arm trial from its per-tick arrays.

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
    x_t = np.zeros((K, m)) if trial.task is None else vectorised(trial.task)(t)
    arrays: dict[str, Any] = {
        k: np.array(record[k], dtype=float) for k in Rollout.ARRAYS if k in record
    }
    arrays.update(excitation_fields(excitation))
    rollout = Rollout(
        t=t,
        x_t=np.asarray(x_t, dtype=float).reshape(K, m),
        saturated=np.asarray(record["saturated"], dtype=bool),
        sensor_fault=np.asarray(record["sensor_fault"], dtype=bool),
        lyapunov=np.full((K, 2), np.nan),
        plant="arm",
        status=status,
        reason=reason,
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
    if trial.record_lyapunov:
        psi_true = controller.reg.base.project(arm.inertial_parameters())
        rollout.lyapunov = lyapunov_terms(rollout, arm, psi_true, controller.adaptation)
    return rollout
