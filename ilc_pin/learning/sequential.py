"""One physical trial per proposal: a learner for trials that run elsewhere, one at a time.

On a robot each trial is a repetition someone runs, so the learner must ask
for one trial at a time. :class:`OneTrialLearner` wraps any learner: it
screens each proposed θ first (a θ refused there is told as failed, with no
trial, as in :func:`~ilc_pin.learning.loop.learn`), and a proposal of
several trials (the paper law's two candidate rates, the trust region's
finite-difference probes when it has nothing to predict with) is asked for
one trial after the other, with :attr:`OneTrialLearner.note` saying why.
The trust-region learner with predictions never proposes more than one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .learner import Learner
from .loop import MAX_SCREENED
from .outcome import TrialOutcome


class OneTrialLearner(Learner):
    """A learner that proposes exactly one trial, shape (1, n_θ), at a time.

    Args:
        inner: The learner that chooses θ (e.g. the scenario's trust region).
        screen: ``θ ↦ ""`` to run it, or why not (see
            :func:`~ilc_pin.experiment.feasibility.trial_screen`), or None.

    Attributes:
        inner: The wrapped learner.
        note: Why the last proposal is one of several the inner learner asked
            for at once, or ``""``.
        screened: The θ refused before a trial, each with why, in order.
    """

    def __init__(self, inner: Learner, screen: Callable[[np.ndarray], str] | None = None):
        super().__init__(inner.theta0, inner.neutral)
        self.inner = inner
        self.screen = screen
        self.note = ""
        self.screened: list[TrialOutcome] = []
        self._batch: list[TrialOutcome | np.ndarray] = []  # told outcomes, or θ still to run

    def propose(self) -> np.ndarray:
        """The next trial, shape (1, n_θ); the incumbent once the inner learner stopped."""
        for _ in range(MAX_SCREENED):
            waiting = [row for row in self._batch if isinstance(row, np.ndarray)]
            if waiting:
                self.forecast = self.inner.forecast if len(self._batch) == 1 else None
                return waiting[0][None, :]
            if self.inner.converged:
                break
            proposal = np.atleast_2d(np.asarray(self.inner.propose(), dtype=float))
            if self.inner.converged:
                break
            self._batch = []
            for theta in proposal:
                why = self.screen(theta) if self.screen is not None else ""
                self._batch.append(TrialOutcome(theta, None, screened=why) if why else theta)
            self.screened += [row for row in self._batch if isinstance(row, TrialOutcome)]
            runnable = sum(isinstance(row, np.ndarray) for row in self._batch)
            self.note = (
                f"{type(self.inner).__name__} asked for {runnable} trials at once "
                f"({_why_several(self.inner)}); they are run one after the other"
                if runnable > 1
                else ""
            )
            if not runnable:
                self._tell_batch()
        else:
            self.stop(
                f"the last {MAX_SCREENED} proposals were all refused before a trial; the last: "
                f"{self.screened[-1].screened}"
            )
        self.stop_reason = self.stop_reason or self.inner.stop_reason
        best = self.inner.best.theta if self.inner.best is not None else self.theta0
        return best[None, :]

    def _update(self, outcomes: list[TrialOutcome]) -> None:
        self._expect(outcomes, 1)
        index = next(i for i, row in enumerate(self._batch) if isinstance(row, np.ndarray))
        self._batch[index] = outcomes[0]
        if not any(isinstance(row, np.ndarray) for row in self._batch):
            self._tell_batch()

    def _tell_batch(self) -> None:
        told = [row for row in self._batch if isinstance(row, TrialOutcome)]
        self._batch = []
        self.inner.tell(told)

    @property
    def converged(self) -> bool:
        """True once the inner learner has converged (or this one stopped), with nothing queued."""
        queued = any(isinstance(row, np.ndarray) for row in self._batch)
        return bool(self.stop_reason) or (self.inner.converged and not queued)

    @property
    def convergence(self) -> str:
        """Why the learner has converged (the inner learner's reason), or ``""``."""
        return self.stop_reason or (self.inner.convergence if self.converged else "")


def _why_several(learner: Learner) -> str:
    """Why a learner proposed several trials at once, in a few words."""
    stage = getattr(learner, "stage", "")
    if stage == "probe":
        return (
            "finite-difference probes: no trial so far measured a finite force to predict with, "
            "or [learning] predict = false"
        )
    return "the paper law's candidate learning rates" if stage == "" else f"its {stage} stage"
