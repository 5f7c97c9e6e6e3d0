"""A safe next trial: a proposal the predictions call risky is shrunk towards the best θ.

On a robot every trial is a physical repetition, and a learner's step can be
a bad one: the trust region's free-space Gauss–Newton step took panda-wall
from V = 15.3 to 37.6, and a generic UR5e run went 7.7 → 19.1 → 27.1. The
learner predicts each candidate trial before it is run (the target impedance
in the environment learned from the trials so far,
:mod:`ilc_pin.learning.prediction`), so it can tell a risky step in advance.
:class:`SafetyRule` keeps two limits, ``[learning] max_cost_ratio`` (the
predicted V at most this times the best V so far) and ``[learning]
max_force`` (the predicted peak ``|f|`` [N]): a proposal that breaks either
is moved towards the best θ, to 1/2, 1/4, ... of its step, until it keeps
both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..arrays import checked_number
from ..environments.base import Environment
from .outcome import TrialOutcome

SHRINKS = tuple(0.5**k for k in range(7))
"""The fractions of the learner's step tried, longest first (down to 1/64)."""


@dataclass(frozen=True)
class Forecast:
    """What the learner predicts for a proposed trial.

    Attributes:
        value: Predicted V (eq. 7), anchored at the best trial (see
            :meth:`SafetyRule.check`), +inf where the prediction diverged.
        peak_force: Predicted peak ``|f|`` [N].
        shrink: The fraction of the learner's step that was kept (1: all of it).
        note: Why the step was shrunk (or why no step keeps the limits), or ``""``.
    """

    value: float
    peak_force: float
    shrink: float = 1.0
    note: str = ""

    def as_dict(self) -> dict[str, float | str | None]:
        """JSON-ready: ``V``, ``peak_force`` [N] (None where not finite), ``shrink``, ``note``."""

        def finite(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "V": finite(self.value),
            "peak_force": finite(self.peak_force),
            "shrink": self.shrink,
            "note": self.note,
        }


class SafetyRule:
    """Shrink a proposal towards the best θ until its prediction keeps both limits.

    Args:
        forecast: ``(θ batch (P, n_θ), environment) ↦ [V, peak |f|]`` (P, 2)
            of the target impedance's trials in that environment (see
            :func:`ilc_pin.experiment.trials.predicted_trials_of`).
        max_force: Largest predicted peak ``|f|`` of the next trial [N], or None.
        max_cost_ratio: Largest predicted V of the next trial, as a multiple
            of the best V so far (at least 1), or None.
    """

    def __init__(
        self,
        forecast: Callable[[np.ndarray, Environment], np.ndarray],
        max_force: float | None = None,
        max_cost_ratio: float | None = 2.0,
    ):
        self.forecast = forecast
        self.max_force = (
            None if max_force is None else checked_number(max_force, "max_force", low=0.0)
        )
        self.max_cost_ratio = (
            None
            if max_cost_ratio is None
            else checked_number(max_cost_ratio, "max_cost_ratio", low=1.0)
        )

    def check(
        self, theta: np.ndarray, best: TrialOutcome, environment: Environment
    ) -> tuple[np.ndarray | None, Forecast]:
        """The longest shrink of the step from ``best.theta`` to ``theta`` that keeps the limits.

        Args:
            theta: The learner's proposal, shape (n_θ,).
            best: The best feasible trial so far.
            environment: The environment learned from the trials.

        Returns:
            ``(θ, forecast)``: the proposal to run and its prediction; θ is
            None when not even 1/64 of the step keeps both limits (the
            forecast's note then says which and by how much).

        The predicted V is anchored at the best trial: the prediction plus
        the difference between the best trial's measured V and its own
        prediction. A model that is off by the same amount everywhere (a
        noisy force sensor adds its noise to every predicted force: at
        σ = 0.1 N per sample it predicted V = 1.13 for a trial that measured
        0.44) then neither blocks every step nor lets a bad one through. A
        model that overestimates the best trial by more than a proposal's
        predicted V would shift it below 0, which no V can be (it was held at
        0, printed beside a predicted force of 7.8 N): such a prediction is
        anchored by the ratio instead, V × (measured / predicted at the best).
        """
        steps = np.array([*SHRINKS, 0.0])[:, None] * (theta - best.theta)[None, :]
        predicted = self.forecast(best.theta + steps, environment)
        at_best = predicted[-1, 0]
        anchor = best.value - at_best  # the model's error where it was measured
        raw = predicted[:-1, 0].copy()
        predicted = predicted[:-1] + [[anchor if np.isfinite(anchor) else 0.0, 0.0]]
        if np.isfinite(at_best) and at_best > 0:  # V is a sum of squares: never below 0
            below = predicted[:, 0] <= 0.0
            predicted[below, 0] = raw[below] * (best.value / at_best)
        predicted[:, 0] = np.maximum(predicted[:, 0], 0.0)
        steps = steps[:-1]
        broken = [self._broken(value, peak, best.value) for value, peak in predicted]
        for k, why in enumerate(broken):
            if not why:
                note = f"step shrunk to {SHRINKS[k]:g}: at full length {broken[0]}" if k else ""
                value, peak = (float(v) for v in predicted[k])
                return best.theta + steps[k], Forecast(value, peak, SHRINKS[k], note)
        note = (
            f"no step from the best θ keeps the limits: even {SHRINKS[-1]:g} of it "
            f"{broken[-1]}; stopped at the best trial"
        )
        value, peak = (float(v) for v in predicted[-1])
        return None, Forecast(value, peak, SHRINKS[-1], note)

    def _broken(self, value: float, peak: float, best: float) -> str:
        """The limits a prediction breaks, with the numbers, or ``""``."""
        if not np.isfinite(value):
            return "the prediction diverged"
        broken = []
        if self.max_cost_ratio is not None and value > self.max_cost_ratio * best:
            broken.append(
                f"predicted V = {value:.4g} > {self.max_cost_ratio:g} × the best "
                f"{best:.4g} ([learning] max_cost_ratio)"
            )
        if self.max_force is not None and peak > self.max_force:
            limit = f"{self.max_force:g} N ([learning] max_force)"
            broken.append(f"predicted peak force {peak:.3g} N > {limit}")
        return " and ".join(broken)
