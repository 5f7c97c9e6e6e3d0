"""The ideal plant: the target impedance (eq. 6) itself, integrated with the environment.

What a perfect controller would produce, and what the learner's predictions
integrate (for a batch of trials at once).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..control.impedance import TargetImpedance
from ..environments.base import Environment
from ..environments.coerce import as_environment
from ..integrators import rk4_step
from ..trajectory import vectorised
from .rollout import Rollout, Trajectory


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
