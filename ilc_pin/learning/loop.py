"""The trial loop: propose, run, tell, until the budget is spent or the learner has converged."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import checked_number
from ..errors import InputError
from .learner import Learner
from .outcome import LearningHistory, TrialOutcome


def learn(
    learner: Learner,
    evaluate: Callable[[np.ndarray], TrialOutcome] | None,
    trials: int,
    on_trial: Callable[[int, TrialOutcome], None] | None = None,
    *,
    batch: Callable[[np.ndarray], list[TrialOutcome]] | None = None,
) -> LearningHistory:
    """Run ``learner`` for at most ``trials`` trials (fewer once it has converged).

    No θ that is not finite is ever run: a learner that proposes one is
    stopped there (its ``stop_reason`` and the history's ``stopped`` say so).

    Args:
        learner: The learner.
        evaluate: Runs one trial at θ (one after the other within a proposal).
        trials: Trial budget.
        on_trial: Called after each trial with its index and outcome.
        batch: Instead of ``evaluate``: runs a whole proposal, shape (k, n_θ),
            e.g. in parallel (see :func:`ilc_pin.experiment.run.run`).

    Raises:
        InputError: Not exactly one of ``evaluate`` and ``batch``, or a
            budget that is not a whole number >= 0.
    """
    if (evaluate is None) == (batch is None):
        raise InputError("learn needs exactly one of evaluate and batch")
    trials = int(checked_number(trials, "trials", low=0, integer=True))
    history = LearningHistory()
    while len(history.outcomes) < trials and not learner.converged:
        proposal = np.asarray(learner.propose(), dtype=float)
        if learner.converged:
            break  # it stopped while proposing
        if not np.all(np.isfinite(proposal)):
            learner.stop(f"{type(learner).__name__} proposed a θ that is not finite; stopped")
            break
        budget = trials - len(history.outcomes)
        if evaluate is not None:
            outcomes = [evaluate(theta) for theta in proposal[:budget]]
        else:
            assert batch is not None
            outcomes = batch(proposal[:budget])
        for outcome in outcomes:
            history.outcomes.append(outcome)
            if on_trial is not None:
                on_trial(len(history.outcomes) - 1, outcome)
        if budget < len(proposal):
            break  # the budget ran out in the middle of an iteration
        learner.tell(outcomes)
    history.stopped = learner.stop_reason
    return history
