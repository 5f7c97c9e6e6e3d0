"""The ideal plant: the target impedance (eq. 6) itself, integrated with the environment.

What a perfect controller would produce, and what the learner's predictions
integrate (for a batch of trials at once).

A trial of the ideal plant stops early, as ``failed``, at the first sample
whose state is not finite or lies outside the region ``|x| ≤ bound``
(``|x| = max_i |x_i|``): a state
:data:`DIVERGED` times farther out than the trial's own length scale (its
start, reference and task, or a scale the caller knows, such as an arm's
reach) can only be on its way to overflow, and integrating it further would
end in a V of 1e226 or inf that says nothing about the reference.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from ..arrays import checked_number, checked_vector
from ..control.impedance import TargetImpedance
from ..environments.base import Environment
from ..environments.coerce import as_environment
from ..errors import BuildError, InputError
from ..integrators import rk4_step
from ..trajectory import checked_samples, vectorised
from .contact_step import check_rk4_step
from .ideal_compiled import CompiledIdeal, compiled_ideal
from .rollout import Rollout, Trajectory
from .trial import contact_constants, trial_size

DIVERGED = 1e3
"""A state farther out than this many times the trial's length scale has diverged."""


def divergence_bound(*arrays: np.ndarray, scale: float = 1.0) -> float:
    """``DIVERGED`` × the largest of ``scale`` and of the entries' magnitudes in ``arrays``.

    Magnitudes are ``|x| = max_i |x_i|`` (which cannot overflow); the bound
    is at most the largest float.
    """
    sizes = [float(np.max(np.abs(a), initial=0.0)) for a in arrays]
    return min(DIVERGED * max([scale, *sizes]), float(np.finfo(float).max))


def inside(x: np.ndarray, v: np.ndarray, bound: float) -> np.ndarray:
    """Which states are finite with ``|x| = max_i |x_i| ≤ bound``, shape ``x.shape[:-1]``."""
    finite = np.isfinite(x).all(axis=-1) & np.isfinite(v).all(axis=-1)
    return finite & (np.max(np.abs(x), axis=-1, initial=0.0) <= bound)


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
    bound: float | None = None,
) -> tuple[np.ndarray, ...]:
    """Integrate the target impedance (eq. 6) with RK4, for one trial or a batch.

    The integration stops after the first sample at which a state is not
    finite or left ``|x| ≤ bound`` (of any trial of a batch); that sample is
    the last one returned.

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
        bound: Radius of the region the state may explore; default
            :data:`DIVERGED` × the largest of 1, ``|x₀|`` and ``|x_r(t)|``.

    Returns:
        ``(t, x, xdot, x_r, f_ext)`` with ``t`` of shape (K,) and the others
        ``(K, *x0.shape)``.

    Raises:
        InputError: A reference that is not finite, or of another shape.
    """
    x = np.array(x0, dtype=float)
    v = np.zeros_like(x) if xdot0 is None else np.array(xdot0, dtype=float)
    h = dt / substeps
    steps = int(round(duration / dt))
    # x_r at every half step of the fine grid, computed once
    half_steps = 0.5 * h * np.arange(2 * steps * substeps + 1)
    samples = np.asarray(reference(half_steps), dtype=float)
    if samples.size != len(half_steps) * x.size or not np.all(np.isfinite(samples)):
        raise InputError(
            f"the reference must give finite numbers of shape {x.shape} at every time; got "
            f"{'non-finite values' if samples.size == len(half_steps) * x.size else samples.shape}"
        )
    table = samples.reshape(len(half_steps), *x.shape)
    bound = divergence_bound(x, table) if bound is None else bound
    compiled = _compiled(environment, x.size) if x.ndim == 1 else None
    if compiled is not None:  # one trial, in C
        xs, vs, fs = compiled(impedance, environment, table, steps, substeps, x, v, h, bound)
        K = len(xs)
        return dt * np.arange(K), xs, vs, table[:: 2 * substeps][:K].copy(), fs
    M_inv, C, G = impedance.F_prime, impedance.C_D, impedance.G_D

    def accel(x_: np.ndarray, v_: np.ndarray, t_: float) -> np.ndarray:
        x_r = table[int(round(t_ / (0.5 * h)))]  # RK4 evaluates at half steps only
        f = environment.force(x_, v_, t_)
        return (f - v_ @ C.T - (x_ - x_r) @ G.T) @ M_inv.T  # eq. (6) solved for ẍ

    record: dict[str, list] = {"x": [], "v": [], "f": []}
    with np.errstate(over="ignore", invalid="ignore"):  # the last sample may overflow: it stops
        for k in range(steps + 1):
            record["x"].append(x)
            record["v"].append(v)
            record["f"].append(environment.force(x, v, k * dt))
            if k == steps or not np.all(inside(x, v, bound)):
                break
            for i in range(substeps):
                x, v = rk4_step(accel, x, v, (k * substeps + i) * h, h)
    K = len(record["x"])
    times = dt * np.arange(K)
    x_r = table[:: 2 * substeps][:K]
    return (times, *(np.array(record[k]) for k in ("x", "v")), np.array(x_r), np.array(record["f"]))


def _compiled(environment: Environment, m: int) -> CompiledIdeal | None:
    """The compiled ideal trial of ``environment``, or None (NumPy; a failed build warns)."""
    try:
        return compiled_ideal(environment, m)
    except BuildError as error:
        warnings.warn(f"ideal trials run in NumPy, slowly: {error}", stacklevel=3)
        return None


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
    bound: float | None = None,
) -> Rollout:
    """The target impedance (eq. 6) integrated directly with the environment.

    What a perfect controller would produce; see :func:`integrate_ideal`. A
    trial whose state becomes non-finite, or leaves ``|x| ≤ bound``, stops
    there and is ``failed``, with the time in its reason.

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
        bound: Radius of the region the state may explore (see the module);
            default :data:`DIVERGED` × the largest of 1, ``|x₀|``, ``|x_r(t)|``
            and ``|x_t(t)|``.

    Raises:
        InputError: A value of the wrong shape, not finite or out of range.
        UnstableGains: An environment too stiff for the RK4 step ``dt / substeps``
            (see :func:`~ilc_pin.sim.contact_step.check_rk4_step`).
    """
    if not isinstance(impedance, TargetImpedance):
        raise InputError(f"impedance must be a TargetImpedance; got {type(impedance).__name__}")
    m = impedance.dim
    environment = as_environment(environment, m)
    duration = checked_number(duration, "duration [s]", low=0.0, low_open=True)
    dt = checked_number(dt, "dt [s]", low=0.0, low_open=True)
    substeps = int(checked_number(substeps, "substeps", low=1, integer=True))
    steps = trial_size(duration, dt, substeps, "samples")
    x0 = checked_vector(x0, m, "x0 (initial task position)")
    xdot0 = np.zeros(m) if xdot0 is None else checked_vector(xdot0, m, "xdot0")
    times = dt * np.arange(steps + 1)
    samples = checked_samples(reference, times, m, "the reference x_r(t)")
    x_t = np.zeros((steps + 1, m)) if task is None else checked_samples(task, times, m, "the task")
    if bound is None:
        bound = divergence_bound(x0, samples, x_t)
    bound = checked_number(bound, "bound", low=0.0, low_open=True)
    check_ideal_contact(impedance, environment, dt, substeps, "substeps")
    t, x, v, x_r, f = integrate_ideal(
        impedance, environment, vectorised(reference), duration, x0, xdot0,
        dt=dt, substeps=substeps, bound=bound,
    )  # fmt: skip
    K = len(t)
    reason = ideal_failure(t, x, v, bound)
    empty = np.zeros((K, 0))
    return Rollout(
        t=t,
        x=x,
        xdot=v,
        x_r=x_r,
        x_t=x_t[:K],
        f_ext=f,
        f_measured=f,
        q=empty,
        dq=empty,
        tau=empty,
        eps=np.zeros((K, m)),
        s=empty,
        psi=empty,
        saturated=np.zeros(K, dtype=bool),
        sensor_fault=np.zeros(K, dtype=bool),
        lyapunov=np.full((K, 2), np.nan),
        plant="ideal",
        status="failed" if reason else "ok",
        reason=reason,
        meta={"dt": dt, "substeps": substeps, "engine": "ideal"},
    )


def ideal_failure(t: np.ndarray, x: np.ndarray, v: np.ndarray, bound: float) -> str:
    """Why an ideal trial stopped at its last sample, or ``""`` if it ran to its end fine."""
    if inside(x[-1], v[-1], bound):
        return ""
    if not (np.all(np.isfinite(x[-1])) and np.all(np.isfinite(v[-1]))):
        return f"the state became non-finite at t = {t[-1]:.3f} s"
    return (
        f"the state diverged at t = {t[-1]:.3f} s: |x| = {np.max(np.abs(x[-1])):.6g} left "
        f"the region |x| ≤ {bound:.6g} ({DIVERGED:g} × the trial's length scale), on its "
        "way to a non-finite state"
    )


def check_ideal_contact(
    impedance: TargetImpedance, environment: Environment, period: float, substeps: int, fix: str
) -> None:
    """Refuse an environment too stiff for the ideal plant's RK4 step ``period / substeps``.

    The contact mode of eq. (6) in contact is ``M_D ẍ + (C_D + D) ẋ + (G_D + K) x``,
    taken on the lightest axis of ``M_D`` with the largest ``C_D``, ``G_D``.

    Raises:
        UnstableGains: One line with the stiffness, ``ω h`` and the substeps that would hold.
    """
    stiffness, damping = contact_constants(environment)
    if stiffness == damping == 0.0:
        return
    mass = float(np.linalg.eigvalsh(impedance.M_D)[0])
    c = float(np.max(np.linalg.eigvals(impedance.C_D).real)) + damping
    k = float(np.max(np.linalg.eigvals(impedance.G_D).real)) + stiffness
    what = f"the ideal plant (M_D = {mass:.3g} kg)"
    check_rk4_step(what, mass, c, k, stiffness, period, substeps, fix)
