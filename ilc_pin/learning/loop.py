"""The trial loop: propose, run, tell, until the budget is spent or the learner has converged."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import checked_number
from ..errors import InputError
from .learner import Learner
from .outcome import LearningHistory, TrialOutcome

MAX_SCREENED = 40
"""Proposals in a row that may all be screened out before the learner is stopped."""


def learn(
    learner: Learner,
    evaluate: Callable[[np.ndarray], TrialOutcome] | None,
    trials: int,
    on_trial: Callable[[int, TrialOutcome], None] | None = None,
    *,
    batch: Callable[[np.ndarray], list[TrialOutcome]] | None = None,
    screen: Callable[[np.ndarray], str] | None = None,
    first_failed: Callable[[TrialOutcome], str] | None = None,
) -> LearningHistory:
    """Run ``learner`` for at most ``trials`` trials (fewer once it has converged).

    No θ that is not finite is ever run: a learner that proposes one is
    stopped there (its ``stop_reason`` and the history's ``stopped`` say so).

    With ``screen``, every proposed θ is checked first. One it refuses is not
    run and costs no trial: the learner is told it failed (an outcome with
    ``screened`` set, kept in the history's ``screened``), and backs off as
    from a failed trial. After :data:`MAX_SCREENED` proposals in a row with
    nothing run, the learner is stopped.

    Args:
        learner: The learner.
        evaluate: Runs one trial at θ (one after the other within a proposal).
        trials: Trial budget.
        on_trial: Called after each trial with its index and outcome.
        batch: Instead of ``evaluate``: runs a whole proposal, shape (k, n_θ),
            e.g. in parallel (see :func:`ilc_pin.experiment.run.run`).
        screen: ``θ ↦ ""`` to run it, or why not (e.g.
            :class:`~ilc_pin.experiment.feasibility.ReachCheck`).
        first_failed: Called with the first trial's outcome when the first
            trial run (the learner's first θ, unless the screen refused it)
            failed; a reason it returns stops the learner there: a
            controller that fails at the untouched reference fails the
            whole budget the same way.

    Raises:
        InputError: Not exactly one of ``evaluate`` and ``batch``, or a
            budget that is not a whole number >= 0.
    """
    if (evaluate is None) == (batch is None):
        raise InputError("learn needs exactly one of evaluate and batch")
    trials = int(checked_number(trials, "trials", low=0, integer=True))
    history = LearningHistory()
    idle = 0  # proposals in a row with nothing run
    while len(history.outcomes) < trials and not learner.converged:
        proposal = np.asarray(learner.propose(), dtype=float)
        if learner.converged:
            break  # it stopped while proposing
        if not np.all(np.isfinite(proposal)):
            learner.stop(f"{type(learner).__name__} proposed a θ that is not finite; stopped")
            break
        reasons = [screen(theta) if screen is not None else "" for theta in proposal]
        runnable = proposal[[not why for why in reasons]]
        budget = trials - len(history.outcomes)
        if evaluate is not None:
            ran = [evaluate(theta) for theta in runnable[:budget]]
        else:
            assert batch is not None
            ran = batch(runnable[:budget]) if len(runnable) else []
        for outcome in ran:
            history.outcomes.append(outcome)
            if on_trial is not None:
                on_trial(len(history.outcomes) - 1, outcome)
        if budget < len(runnable):
            break  # the budget ran out in the middle of an iteration
        if first_failed is not None and ran and len(history.outcomes) == len(ran):
            reason = "" if ran[0].feasible else first_failed(ran[0])  # the first trial run
            if reason:
                learner.stop(reason)
                break
        results = iter(ran)
        outcomes = [
            TrialOutcome(theta, None, screened=why) if why else next(results)
            for theta, why in zip(proposal, reasons, strict=True)
        ]
        refused = [o for o in outcomes if o.screened]
        history.screened.extend(refused)  # checked before this proposal's trials ran
        history.screened_after.extend([len(history.outcomes) - len(ran)] * len(refused))
        idle = 0 if ran else idle + 1
        if idle >= MAX_SCREENED:
            learner.stop(
                f"the last {MAX_SCREENED} proposals were all refused before a trial; the "
                f"last: θ = {proposal[-1].tolist()}: {reasons[-1]}"
            )
            break
        learner.tell(outcomes)
    early = learner.converged and len(history.outcomes) < trials  # before the budget is spent
    history.stopped = learner.stop_reason or (learner.convergence if early else "")
    return history
