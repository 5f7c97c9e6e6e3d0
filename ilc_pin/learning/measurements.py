"""A trial measured elsewhere, as the learner's record: checked, resampled, a Rollout.

A robot (ilc-pin's controller on hardware, a vendor's Cartesian impedance
controller, another simulator) measures the task position ``x`` and the
interaction force ``f`` of each trial; that is all the learner needs: V
(eq. 7) from ``x``, ``f`` and the task, and the learned environment from
``x`` and ``f``. :func:`measured_rollout` checks such a log and resamples it
to the control rate from ``t = 0``, where the learner's predictions and
free-space model sample their trials. Fields a robot does not have (the
joint torques, the estimate, the Lyapunov function) are left empty or NaN.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..control.law import MAX_FORCE
from ..errors import InputError
from ..sim.rollout import Rollout

DURATION_TOLERANCE = 0.1
"""A log may last this fraction of the trial more or less (it is cut, or its last sample held)."""
START_TOLERANCE = 0.25
"""A log's first position may be this fraction of the task's extent from the start point."""
MAX_GAP = 0.025
"""The longest time [s] between two samples of a log within the trial: a log at 40 Hz or more,
whatever the control rate (a 100 Hz log with 20 % jitter passes at 250 Hz and at 2 kHz).

Two samples 4 s apart were once accepted as a trial, resampled from 0.25 Hz, at V = 78
against the trial's 15.3."""
MEASURABLE = {"x": (1e3, "m"), "f": (MAX_FORCE, "N"), "q": (1e3, "rad"), "dq": (1e4, "rad/s")}
"""The largest size of each logged quantity a robot measures (the force bound is the
controller's :data:`~ilc_pin.control.law.MAX_FORCE`): a sample beyond it is a fault or
another unit, refused (a force of 1e300 N overflowed V, and a trial was spent on it)."""


def measured_rollout(
    t: np.ndarray,
    x: np.ndarray,
    f: np.ndarray,
    duration: float,
    rate: float,
    reference: Callable[[np.ndarray], np.ndarray],
    task: Callable[[np.ndarray], np.ndarray],
    q: np.ndarray | None = None,
    dq: np.ndarray | None = None,
) -> tuple[Rollout, str]:
    """The record of a measured trial at the control rate, and what was done to fit it there.

    Args:
        t: Sample times [s], shape (K,), increasing (any start: it is taken as t = 0).
        x: Task positions from the start point, world-aligned axes [m], shape (K, m).
        f: Interaction force on the end effector in task coordinates [N], shape (K, m).
        duration: The trial's duration [s].
        rate: The control rate [Hz] the record is resampled to.
        reference: ``x_r`` of the trial at times (N,) → (N, m).
        task: ``x_t`` at times (N,) → (N, m).
        q: Joint positions [rad], (K, n), if logged.
        dq: Joint velocities [rad/s], (K, n), if logged.

    Returns:
        ``(rollout, note)``: the rollout (plant ``"robot"``) and a sentence on
        the resampling, or ``""`` when the log was at the control rate already.

    Raises:
        InputError: One line: arrays of the wrong shape, a sample that is not
            finite or beyond :data:`MEASURABLE`, times that do not increase or
            more than :data:`MAX_GAP` apart within the trial, a duration more than
            :data:`DURATION_TOLERANCE` off the trial's, or a first position
            far from the start point.
    """
    t = np.asarray(t, dtype=float).ravel()
    x, f = np.asarray(x, dtype=float), np.asarray(f, dtype=float)
    m = np.asarray(task(np.zeros(1))).shape[1]
    if x.ndim != 2 or x.shape != f.shape or x.shape != (len(t), m) or len(t) < 2:
        raise InputError(
            f"a measured trial needs t (K,), x and f (K, {m}) with K >= 2; got t {t.shape}, "
            f"x {x.shape}, f {f.shape}"
        )
    joints = [] if q is None or dq is None else [np.asarray(q, float), np.asarray(dq, float)]
    named = [("t", t[:, None]), ("x", x), ("f", f), *zip(("q", "dq"), joints, strict=False)]
    if any(len(a) != len(t) or a.ndim != 2 for a in joints):
        raise InputError(f"q and dq must have one row per sample ({len(t)})")
    for name, values in named:
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(f"the log's {name} is not finite at sample {k + 1} (t = {t[k]:.4g})")
        if name in MEASURABLE:
            bound, unit = MEASURABLE[name]
            beyond = np.abs(values).max(axis=1) >= bound
            if beyond.any():
                k = int(np.argmax(beyond))
                value = values[k][int(np.argmax(np.abs(values[k])))]
                raise InputError(
                    f"the log's {name} is {value:.3g} {unit} at sample {k + 1} "
                    f"(t = {t[k]:.4g}), beyond what a robot measures ({bound:g} {unit}): a "
                    "sensor fault, or a column in other units"
                )
    period = np.diff(t)
    if np.any(period <= 0):
        k = int(np.argmax(period <= 0))
        raise InputError(f"the log's times must increase; sample {k + 2} is at {t[k + 1]:.6g} s")
    t = t - t[0]
    span = float(t[-1])
    if abs(span - duration) > DURATION_TOLERANCE * duration:
        hint = " (milliseconds for seconds?)" if span > 100 * duration else ""
        raise InputError(
            f"the log lasts {span:.6g} s but the trial {duration:g} s{hint}; a log may be at "
            f"most {100 * DURATION_TOLERANCE:g} % shorter or longer"
        )
    within = period[t[:-1] < duration]  # what follows the trial's end is cut anyway
    if within.size and within.max() > MAX_GAP * (1 + 1e-9):
        k = int(np.argmax(within))
        raise InputError(
            f"the log has {within[k]:.4g} s between samples {k + 1} and {k + 2} (t = "
            f"{t[k]:.4g} s); a log may have at most {MAX_GAP:g} s between samples (40 Hz): "
            f"log at the control rate, {rate:g} Hz"
        )
    extent = float(np.abs(task(np.array([duration])) - task(np.zeros(1))).max())
    if np.abs(x[0]).max() > max(START_TOLERANCE * extent, 1e-3):
        raise InputError(
            f"the log's first position {np.round(x[0], 4).tolist()} is far from the start "
            "point 0: x must be in task coordinates from the start point (the base-frame "
            "position minus trial.json's origin)"
        )
    samples = int(round(duration * rate))
    grid = np.arange(samples + 1) / rate

    def resample(values: np.ndarray) -> np.ndarray:  # linear; the last sample held past the end
        return np.column_stack([np.interp(grid, t, column) for column in values.T])

    xs, fs = resample(x), resample(f)
    q_r, dq_r = (resample(a) for a in joints) if joints else (np.zeros((len(grid), 0)),) * 2
    empty = np.zeros((len(grid), 0))
    rollout = Rollout(
        t=grid, x=xs, xdot=np.gradient(xs, grid, axis=0), x_r=reference(grid), x_t=task(grid),
        f_ext=fs, f_measured=fs, q=q_r, dq=dq_r, tau=empty, eps=np.zeros_like(xs), psi=empty,
        saturated=np.zeros(len(grid), dtype=bool), sensor_fault=np.zeros(len(grid), dtype=bool),
        lyapunov=np.full((len(grid), 2), np.nan), plant="robot",
        meta={"engine": "measured", "log_samples": len(t), "log_duration": span},
    )  # fmt: skip
    return rollout, _resampling(period, span, duration, rate)


def _resampling(period: np.ndarray, span: float, duration: float, rate: float) -> str:
    """What resampling a log did, in one sentence, or ``""`` if it was at the control rate."""
    median = float(np.median(period))
    jitter = float(np.std(period)) / median
    parts = []
    if abs(median * rate - 1.0) > 1e-3 or jitter > 1e-2:
        jittered = f", jitter {100 * jitter:.2g} % of the period" if jitter > 1e-2 else ""
        parts.append(f"resampled from {1 / median:.5g} Hz{jittered} to {rate:g} Hz")
    if span < duration - 0.5 / rate:
        parts.append(f"the log ended {duration - span:.3g} s early: its last sample held")
    elif span > duration + 0.5 / rate:
        parts.append(f"the log's last {span - duration:.3g} s cut")
    return "; ".join(parts)
