"""The interface every learner of θ implements: propose, be told, repeat."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..arrays import checked_vector, show
from ..errors import InputError
from .outcome import TrialOutcome
from .safety import Forecast


class Learner(ABC):
    """A learner of θ: propose, be told, repeat.

    A learner never proposes a θ that is not finite: one whose update would
    produce one backs off or stops, with :attr:`stop_reason` saying why.

    Attributes:
        best: The best feasible outcome so far, or None.
        history: Every outcome told, in order.
        stop_reason: Why the learner stopped before its budget, or ``""``.
        forecast: The prediction of the last proposed trial (its V and peak
            force, see :mod:`~ilc_pin.learning.safety`), or None if the
            learner made none.

    Raises:
        InputError: A ``theta0`` or ``neutral`` that is not a finite vector
            (of one length).
    """

    def __init__(self, theta0: np.ndarray, neutral: np.ndarray | None = None):
        try:
            self.theta0 = np.asarray(theta0, dtype=float).ravel()
        except (TypeError, ValueError):
            raise InputError(f"theta0 must be a vector of numbers; got {show(theta0)}") from None
        if not self.theta0.size or not np.all(np.isfinite(self.theta0)):
            raise InputError(f"theta0 must be finite numbers, at least one; got {show(theta0)}")
        n = len(self.theta0)
        self.neutral = np.zeros(n) if neutral is None else checked_vector(neutral, n, "neutral")
        self.best: TrialOutcome | None = None
        self.history: list[TrialOutcome] = []
        self.stop_reason = ""
        self.forecast: Forecast | None = None

    def stop(self, reason: str) -> None:
        """Stop proposing (:attr:`converged` becomes True), saying why."""
        self.stop_reason = reason

    @abstractmethod
    def propose(self) -> np.ndarray:
        """The next parameters to try, shape (k, n_θ): k trials that may run in parallel."""

    def tell(self, outcomes: list[TrialOutcome]) -> None:
        """Report the outcomes of the proposed trials, in order.

        Raises:
            InputError: Not a list of :class:`~.TrialOutcome` of θ of this size.
        """
        n = len(self.theta0)
        if not isinstance(outcomes, (list, tuple)) or not all(
            isinstance(o, TrialOutcome) and np.shape(o.theta) == (n,) for o in outcomes
        ):
            raise InputError(f"tell takes the TrialOutcome of each proposed θ ({n},), in order")
        for outcome in outcomes:
            self.history.append(outcome)
            if outcome.feasible and (self.best is None or outcome.value < self.best.value):
                self.best = outcome
        self._update(outcomes)

    @abstractmethod
    def _update(self, outcomes: list[TrialOutcome]) -> None:
        """Learner-specific bookkeeping after :meth:`tell`."""

    @staticmethod
    def _expect(outcomes: list[TrialOutcome], count: int) -> None:
        """Refuse a :meth:`tell` of another number of outcomes than were proposed.

        Raises:
            InputError: With both numbers.
        """
        if len(outcomes) != count:
            raise InputError(f"{count} trials were proposed, but {len(outcomes)} outcomes told")

    @property
    def converged(self) -> bool:
        """True once the learner has nothing useful left to try (or stopped)."""
        return bool(self.stop_reason)

    @property
    def convergence(self) -> str:
        """Why the learner has :attr:`converged` (its :attr:`stop_reason` if stopped), or ``""``."""
        if self.stop_reason or not self.converged:
            return self.stop_reason
        return f"converged: {self.converged_because()}"

    def converged_because(self) -> str:
        """What :attr:`converged` found, for a learner that converged without being stopped."""
        return "it has nothing useful left to try"

    def backed_off(self, theta: np.ndarray) -> np.ndarray:
        """Half way from ``theta`` back to the neutral θ (the task itself, for eq. 42)."""
        return self.neutral + 0.5 * (theta - self.neutral)
