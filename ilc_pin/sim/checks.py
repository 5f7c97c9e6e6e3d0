"""Why a trial stops, and what it ends as.

A trial stops early, as ``failed``, at the first tick whose state or torque
is not finite, whose joints left their limits by more than
:data:`LIMIT_GRACE` of their range, or whose configuration is singular
(manipulability ``√det(J Jᵀ)`` below a threshold). A trial that
ran to its end is ``degraded`` when the force sensor gave faulty samples (not finite, or absurd),
the estimate reached its bound, or the torque was held at the effort limits
for more than :data:`SATURATED_SHARE` of its ticks. A trial that does not
count leaves the controller as it found it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..control.excitation import Excitation
from ..control.state import ControllerState

NOT_FINITE = "the state or the torque is not finite (NaN or inf)"
LEFT_LIMITS = "left its limits"
"""The words of the reason of a trial stopped by a joint limit (after the joint's name)."""
SINGULAR = "singular configuration"
"""The words the reason of a trial stopped by a singularity starts with."""
SATURATED = "held at the effort limits"
"""The words of the reason of a trial degraded by its clipped torque."""
LIMIT_GRACE = 1e-3
"""How far past a limit a joint may go before a trial fails, as a fraction of its range.

A joint that grazes its limit overshoots it by a little: an
OpenMANIPULATOR-X's reached −1.5002 on its [−1.5, 1.5] range, and that trial
failed. A trial now fails only once the overshoot passes 0.1 % of the range
(of at most 2π for an unbounded joint): 3 mrad on a ±1.5 rad joint, 40 µm
on a 4 cm slide. The learner's screen keeps references clear of the limits
by a wider margin (:data:`~ilc_pin.experiment.feasibility.LIMIT_MARGIN`).
"""


SATURATED_SHARE = 0.1
"""The share of a trial's ticks the torque may spend clipped at the effort limits.

Past it the arm did not run the control law (eq. 27) but the limits: the
trial's cost says little of the reference, and the estimate adapted by eq.
34, whose stability assumes the commanded torque was applied, is not to be
kept. A Doosan M1013 whose URDF gives 30 N·m to joints that need 166 N·m to
hold the arm was clipped on 18 % of the ticks of a first trial that counted,
which left its estimate 2500 % off, and on 64–70 % of every trial after it.
The trials of 19 vendored arms and 6 others, 8 of the bare ``run --urdf``
and 8 of panda-wall each (``bench/bench_any_arm.py``), clipped on at most
0.9 % of their ticks.
"""


def limit_span(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Each joint's range, at most 2π (an unbounded joint's): what margins are fractions of."""
    return np.minimum(upper - lower, 2.0 * np.pi)


def limit_band(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The joint limits widened by :data:`LIMIT_GRACE` of each range: where a trial fails."""
    grace = LIMIT_GRACE * limit_span(lower, upper)
    return lower - grace, upper + grace


def first_problem(
    q: np.ndarray,
    dq: np.ndarray,
    tau: np.ndarray,
    J: np.ndarray,
    limits: tuple[np.ndarray, np.ndarray],
    manipulability_threshold: float,
    joint_names: Sequence[str],
) -> tuple[int, str] | None:
    """The first of K ticks at which a trial must stop, and why; None if none.

    Args:
        q: Joint positions, (K, n).
        dq: Joint velocities, (K, n).
        tau: Torques, (K, n).
        J: Task Jacobians, (K, m, n).
        limits: Lower and upper joint limits, (n,) each; a trial fails
            outside :func:`limit_band` of them.
        manipulability_threshold: ``√det(J Jᵀ)`` below which a state is singular.
        joint_names: Joint names, for the message.
    """
    if len(q) == 1 and _clear(q[0], dq[0], tau[0], J[0], limits, manipulability_threshold):
        return None  # a tick checked on its own: the common answer without the batch arithmetic
    finite = np.isfinite(q).all(1) & np.isfinite(dq).all(1) & np.isfinite(tau).all(1)
    lower, upper = limit_band(*limits)
    outside = (q < lower) | (q > upper)
    with np.errstate(invalid="ignore"):
        w = np.sqrt(np.maximum(np.linalg.det(J @ J.transpose(0, 2, 1)), 0.0))
    bad = ~finite | outside.any(1) | ~(w >= manipulability_threshold)
    hits = np.flatnonzero(bad)
    if not hits.size:
        return None
    k = int(hits[0])
    if not finite[k] or not np.isfinite(w[k]):
        return k, NOT_FINITE
    if outside[k].any():
        j = int(np.flatnonzero(outside[k])[0])
        lo, hi = limits[0][j], limits[1][j]
        return (
            k,
            f"joint {joint_names[j]!r} {LEFT_LIMITS}: q = {q[k, j]:.6g} not in "
            f"[{lo:.6g}, {hi:.6g}]",
        )
    return k, f"{SINGULAR}: manipulability √det(J Jᵀ) = {w[k]:.2e}"


def _clear(
    q: np.ndarray, dq: np.ndarray, tau: np.ndarray, J: np.ndarray, limits: tuple, threshold: float
) -> bool:
    """One tick (q, dq, tau (n,), J (m, n)) passes every test of :func:`first_problem`.

    In a few scalar operations, for the engines that check tick by tick. It
    may say False where all is well (a sum that overflows); the full test decides then.
    """
    if not math.isfinite(float(q.sum() + dq.sum() + tau.sum())):
        return False
    lower, upper = limit_band(*limits)
    if (q < lower).any() or (q > upper).any():
        return False
    return math.sqrt(max(float(np.linalg.det(J @ J.T)), 0.0)) >= threshold


def conclude_trial(
    controller: AdaptiveImpedanceController,
    start: ControllerState,
    status: str,
    reason: str,
    record: Mapping[str, np.ndarray],
) -> tuple[str, str, Excitation | None]:
    """A trial's final status and the excitation data it keeps; undoes a trial that does not count.

    Args:
        controller: The controller after the trial.
        start: ``controller.export_state()`` from before the trial.
        status: ``"ok"`` or ``"failed"`` (it stopped early).
        reason: Why it failed.
        record: The trial's ``t`` (sample times [s]), ``sensor_fault`` (whether each
            force sample was not finite) and ``saturated`` (whether the torque was
            clipped at an effort limit), each (K,).

    Returns:
        ``(status, reason, excitation)``: a finished trial with sensor faults,
        a projected estimate or a torque clipped on more than
        :data:`SATURATED_SHARE` of its ticks is ``"degraded"``; the excitation data is that
        of an ``"ok"`` trial, else None.
    """
    t, faults, saturated = (np.asarray(record[k]) for k in ("t", "sensor_fault", "saturated"))
    if status == "ok":
        problems = []
        if faults.any():
            problems.append(
                f"the force sensor gave {int(faults.sum())} faulty samples, not finite or of "
                f"1e6 N or more (first at t = {float(t[faults][0]):.3f} s)"
            )
        if controller.projected:
            problems.append(
                f"the estimate reached its bound (estimate_radius = "
                f"{controller.estimate_radius:.4g}) at {controller.projected} ticks: the "
                "adaptation diverged"
            )
        clipped = int(np.count_nonzero(saturated))
        if clipped > SATURATED_SHARE * len(saturated):
            problems.append(
                f"the torque was {SATURATED} on {clipped} of {len(saturated)} "
                f"ticks ({100 * clipped / len(saturated):.0f} %): the arm ran its limits, not "
                "the target impedance"
            )
        if problems:
            status, reason = "degraded", "; ".join(problems)
    if status != "ok":
        controller.load_state(start)  # nothing of a trial that does not count leaks out
    return status, reason, controller.excitation if status == "ok" else None
