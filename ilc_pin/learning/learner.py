"""The interface every learner of θ implements: propose, be told, repeat."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from .outcome import TrialOutcome


class Learner(ABC):
    """A learner of θ: propose, be told, repeat.

    Attributes:
        best: The best feasible outcome so far, or None.
        history: Every outcome told, in order.
    """

    def __init__(self, theta0: np.ndarray, neutral: np.ndarray | None = None):
        self.theta0 = np.asarray(theta0, dtype=float).ravel()
        self.neutral = (
            np.zeros_like(self.theta0) if neutral is None else np.asarray(neutral, dtype=float)
        )
        self.best: TrialOutcome | None = None
        self.history: list[TrialOutcome] = []

    @abstractmethod
    def propose(self) -> np.ndarray:
        """The next parameters to try, shape (k, n_θ): k trials that may run in parallel."""

    def tell(self, outcomes: list[TrialOutcome]) -> None:
        """Report the outcomes of the proposed trials, in order."""
        for outcome in outcomes:
            self.history.append(outcome)
            if outcome.feasible and (self.best is None or outcome.value < self.best.value):
                self.best = outcome
        self._update(outcomes)

    @abstractmethod
    def _update(self, outcomes: list[TrialOutcome]) -> None:
        """Learner-specific bookkeeping after :meth:`tell`."""

    @property
    def converged(self) -> bool:
        """True once the learner has nothing useful left to try."""
        return False

    def backed_off(self, theta: np.ndarray) -> np.ndarray:
        """Half way from ``theta`` back to the neutral θ (the task itself, for eq. 42)."""
        return self.neutral + 0.5 * (theta - self.neutral)
