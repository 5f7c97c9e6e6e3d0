"""What trials tell a learner, and the history of a run (paper §III.C).

A learner proposes parameters θ of the reference ``x_r(t; θ)``; every θ it
proposes is run as one **trial** (on hardware, one physical repetition) and
the learner is told the outcome: the cost ``V`` of eq. (7), its residual
vector, or that the trial failed. Failed trials count as infeasible: the
learner backs off and keeps them out of its gradient estimates.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..control.gains import ControllerGains
from ..control.impedance import TargetImpedance
from ..cost import Cost, CostParts
from ..sim.metrics import trial_metrics
from ..sim.rollout import Rollout
from ..trajectory import PointToPoint, Reference
from .measurements import measured_rollout


class TrialSpec(Protocol):
    """What a trial is measured against: a :class:`~ilc_pin.experiment.setup.Setup`."""

    task: PointToPoint
    reference: Reference
    cost: Cost
    gains: ControllerGains

    def trial_of(self, z: np.ndarray) -> tuple[np.ndarray, TargetImpedance]:
        """The reference's θ and the target impedance of a learned vector."""


@dataclass
class TrialOutcome:
    """What one trial told the learner.

    Attributes:
        theta: Parameters tried, shape (n_θ,).
        cost: ``V`` and its parts, or None if the trial failed.
        residual: Residual vector ``ρ`` with ``|ρ|² = V`` (see
            :func:`residual_vector`), or None if the trial failed.
        rollout: The trial's record, if kept.
        screened: Why θ was not run at all (it failed a check before the
            trial, see :func:`~ilc_pin.learning.loop.learn`), or ``""``.
    """

    theta: np.ndarray
    cost: CostParts | None
    residual: np.ndarray | None = None
    rollout: Rollout | None = None
    screened: str = ""

    @classmethod
    def from_measurements(
        cls,
        setup: TrialSpec,
        theta: np.ndarray,
        t: np.ndarray,
        x: np.ndarray,
        f: np.ndarray,
        **joints: Any,
    ) -> TrialOutcome:
        """The outcome of a trial run elsewhere, from its measured task position and force.

        V and its parts come from the measurements with the scenario's task
        and cost; the log is checked and resampled to the control rate
        (:func:`~ilc_pin.learning.measurements.measured_rollout`, whose note
        is the rollout's ``meta["resampled"]``).

        Args:
            setup: The built scenario (``build(scenario)``).
            theta: The θ the trial ran at (the learner's proposal), (n_θ,).
            t: Sample times [s], (K,).
            x: Task position from the start point, world-aligned axes [m], (K, m).
            f: Interaction force in task coordinates [N], (K, m).
            **joints: ``q`` and ``dq`` (K, n) [rad, rad/s], if logged.

        Raises:
            InputError: A log that cannot be this trial's (one line, see
                :func:`~ilc_pin.learning.measurements.measured_rollout`).
        """
        theta = np.array(theta, dtype=float).ravel()
        reference_theta, impedance = setup.trial_of(theta)
        rollout, note = measured_rollout(
            t, x, f, setup.task.duration, setup.gains.rate,
            setup.reference.at(reference_theta).sample, setup.task.sample, **joints,
        )  # fmt: skip
        rollout.meta.update(
            theta=theta.tolist(), resampled=note, metrics=trial_metrics(rollout, impedance)
        )
        return trial_outcome(theta, rollout, setup.cost)

    @property
    def feasible(self) -> bool:
        """True if the trial ran to its end with a finite V (eq. 7)."""
        return self.cost is not None and bool(np.isfinite(self.cost.total))

    @property
    def value(self) -> float:
        """``V``, or +inf for a failed trial (or one whose V is not finite)."""
        return self.cost.total if self.cost is not None and self.feasible else float("inf")


def trial_outcome(theta: np.ndarray, rollout: Rollout, cost: Cost) -> TrialOutcome:
    """The learner's view of a finished trial: its V and residuals, or that it failed.

    A trial that ran to its end but whose state or force is not finite, or
    whose V (eq. 7) overflows, did not produce a number a learner can use: its
    rollout is marked ``failed`` here, with the reason, and the outcome is
    infeasible like that of any failed trial.

    Args:
        theta: The parameters the trial ran at.
        rollout: Its record (its status and reason may be updated).
        cost: The cost of eq. (7).
    """
    theta = np.array(theta, dtype=float)
    if rollout.failed:
        return TrialOutcome(theta, None, None, rollout)
    reason = _not_finite(rollout)
    parts = residual = None
    if not reason:
        with np.errstate(over="ignore", invalid="ignore"):
            parts = rollout.cost(cost)
            residual = residual_vector(rollout, cost)
        if not (np.isfinite(parts.total) and np.all(np.isfinite(residual))):
            reason = f"V is not finite (V = {parts.total:.4g}): it overflowed"
    if reason:
        rollout.status, rollout.reason = "failed", reason
        return TrialOutcome(theta, None, None, rollout)
    return TrialOutcome(theta, parts, residual, rollout)


def _not_finite(rollout: Rollout) -> str:
    """Why a rollout's state or force is not finite (the first such sample), or ``""``."""
    for what, arrays in (("state", (rollout.x, rollout.xdot)), ("force", (rollout.f_ext,))):
        bad = ~np.all([np.isfinite(a).all(axis=1) for a in arrays], axis=0)
        if bad.any():
            return f"the {what} became non-finite at t = {rollout.t[int(np.argmax(bad))]:.3f} s"
    return ""


def residual_vector(rollout: Rollout, cost: Cost) -> np.ndarray:
    """Residuals ``ρ`` of a trial with ``|ρ|² = V`` (trapezoidal weights), shape (2 K m,).

    ``ρ = [√w_k Lᵀ_Q (x_k − x_t,k); √w_k Lᵀ_R f_k]`` with ``Q = L_Q L_Qᵀ``,
    ``R = L_R L_Rᵀ`` and ``w_k`` the trapezoidal weights of the sample times.
    """
    x, f = rollout.x[:, None, :], rollout.f_ext[:, None, :]
    return residual_vectors(rollout.t, x, rollout.x_t, f, cost)[0]


def residual_vectors(
    t: np.ndarray, x: np.ndarray, x_t: np.ndarray, f: np.ndarray, cost: Cost
) -> np.ndarray:
    """:func:`residual_vector` of a batch: ``x``, ``f`` (K, P, m), ``x_t`` (K, m) → (P, 2 K m)."""
    Q, R = cost.matrices(x.shape[2])
    L_Q, L_R = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    sw = np.sqrt(_trapezoid_weights(t))[:, None, None]
    tracking = (sw * ((x - x_t[:, None, :]) @ L_Q)).transpose(1, 0, 2)
    force = (sw * (f @ L_R)).transpose(1, 0, 2)
    P = x.shape[1]
    return np.concatenate([tracking.reshape(P, -1), force.reshape(P, -1)], axis=1)


def _trapezoid_weights(t: np.ndarray) -> np.ndarray:
    w = np.zeros(len(t))
    dt = np.diff(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def best_index(values: Sequence[float]) -> int | None:
    """The index of the lowest finite V (the best trial that counts), or None if none counts."""
    finite = [(v, i) for i, v in enumerate(values) if v is not None and np.isfinite(v)]
    return min(finite)[1] if finite else None


@dataclass
class LearningHistory:
    """Every trial of a learning run.

    Attributes:
        outcomes: Trial outcomes, in order.
        stopped: Why the learner stopped before the budget (see
            :attr:`~ilc_pin.learning.learner.Learner.stop_reason`), or ``""``.
        screened: The θ the learner proposed but that were not run, each
            with why (:attr:`TrialOutcome.screened`), in order.
        screened_after: For each of ``screened``, how many trials had run
            when it was refused (0: before the first trial), so that a report
            can tell the events in the order they happened; empty if unknown.
    """

    outcomes: list[TrialOutcome] = field(default_factory=list)
    stopped: str = ""
    screened: list[TrialOutcome] = field(default_factory=list)
    screened_after: list[int] = field(default_factory=list)

    @property
    def values(self) -> np.ndarray:
        """V of every trial (inf for failed ones), shape (trials,)."""
        return np.array([o.value for o in self.outcomes])

    @property
    def best_so_far(self) -> np.ndarray:
        """The lowest V up to each trial, shape (trials,)."""
        return np.minimum.accumulate(self.values) if self.outcomes else np.array([])

    @property
    def thetas(self) -> np.ndarray:
        """θ of every trial, shape (trials, n_θ)."""
        return np.array([o.theta for o in self.outcomes])

    @property
    def best(self) -> TrialOutcome | None:
        """The best feasible trial (the first of equals)."""
        index = best_index(self.values.tolist())
        return None if index is None else self.outcomes[index]
