"""The trial loop: propose, run, tell, until the budget is spent or the learner has converged."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import IlcPinError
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

    Args:
        learner: The learner.
        evaluate: Runs one trial at θ (one after the other within a proposal).
        trials: Trial budget.
        on_trial: Called after each trial with its index and outcome.
        batch: Instead of ``evaluate``: runs a whole proposal, shape (k, n_θ),
            e.g. in parallel (see :func:`ilc_pin.experiment.run.run`).
    """
    if (evaluate is None) == (batch is None):
        raise IlcPinError("learn needs exactly one of evaluate and batch")
    history = LearningHistory()
    while len(history.outcomes) < trials and not learner.converged:
        proposal = learner.propose()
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
    return history
