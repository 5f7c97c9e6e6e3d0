"""A learning run of a scenario: trials on the chosen plant, saved trial by trial, resumable.

``resume`` replays the finished trials into a fresh learner and controller
(both are deterministic: the same outcomes give the same next θ) and
continues where the run stopped, so the final summary equals that of an
uninterrupted run. The run writes only its records; figures and the viewer
are the app layer's (:func:`ilc_pin.app.outputs.write_outputs`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.stability import check_sampled_stability
from ..errors import ConfigError, ResultsError
from ..learning.loop import learn
from ..learning.outcome import LearningHistory, TrialOutcome
from ..sim.rollout import Rollout
from .results import read_summary, trial_path, write_summary
from .scenario import Scenario
from .setup import Setup, build
from .trials import TrialPool, TrialRunner, make_learner

SLOW_TRIAL = 0.3
"""A trial slower than this [s] makes ``workers=None`` start processes for proposals."""


@dataclass
class RunResult:
    """What :func:`run` returns.

    Attributes:
        folder: The results folder.
        history: Every trial's outcome.
        summary: The final ``summary.json``.
        setup: The built scenario.
    """

    folder: Path
    history: LearningHistory
    summary: dict
    setup: Setup

    @property
    def rollouts(self) -> list[Rollout]:
        """Every trial's record, in order."""
        return [o.rollout for o in self.history.outcomes if o.rollout is not None]


def run(
    scenario: Scenario,
    folder: str | Path,
    resume: bool = False,
    on_trial: Callable[[int, TrialOutcome], None] | None = None,
    setup: Setup | None = None,
    workers: int | None = None,
) -> RunResult:
    """Run (or resume) a scenario's learning, writing the results folder trial by trial.

    Args:
        scenario: The scenario.
        folder: Results folder (created).
        resume: Continue the run already in ``folder``.
        on_trial: Called after every trial (e.g. a progress bar), also for
            trials replayed from disk.
        setup: ``build(scenario)``, if the caller has already built it.
        workers: Processes for the trials of one proposal. None: the
            machine's cores, once a trial has taken more than
            :data:`SLOW_TRIAL` (fast trials are cheaper here than shipped to
            another process); 1: all trials in this process.

    Raises:
        ResultsError: ``folder`` holds another run (or, with ``resume``, none).
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    folder = Path(folder)
    summary_path = folder / "summary.json"
    done: list[Path] = []
    if resume:
        if not summary_path.is_file():
            raise ResultsError(f"{folder}: nothing to resume (no summary.json)")
        if read_summary(folder)["config"] != scenario.data:
            raise ResultsError(
                f"{folder} was made with another configuration; resume it with the same "
                "scenario and options, or choose a new --out folder"
            )
        done = sorted((folder / "trials").glob("*.npz"))
    elif summary_path.exists():
        raise ResultsError(
            f"{folder} already holds a run; use --resume {folder} to continue it or choose "
            "another --out folder"
        )
    setup = setup or build(scenario)
    options = scenario.learning
    runner = TrialRunner(setup, options.plant)
    if runner.controller is not None:  # before anything is written: a short margin is one line
        check_sampled_stability(runner.controller, setup.true_arm, setup.q0)
    (folder / "trials").mkdir(parents=True, exist_ok=True)
    learner = make_learner(setup)
    replay = [Rollout.load(p) for p in done]
    outcomes: list[TrialOutcome] = []
    pool: TrialPool | None = None
    slowest = 0.0

    def evaluate(batch: np.ndarray) -> list[TrialOutcome]:
        nonlocal pool, slowest
        start = runner.start_state()
        results: list[TrialOutcome] = []
        for theta in batch:  # trials already on disk
            index = len(outcomes)
            if index >= len(replay):
                break
            rollout = replay[index]
            recorded = np.array(rollout.meta["theta"])
            if not np.allclose(recorded, theta, rtol=0, atol=1e-12):
                raise ResultsError(
                    f"{folder}: trial {index + 1} was run at θ = {recorded.tolist()} but the "
                    f"learner now proposes {theta.tolist()}; the folder does not belong to "
                    "this run"
                )
            results.append(runner.outcome(theta, rollout))
            outcomes.append(results[-1])
        fresh = batch[len(results) :]
        wanted = workers if workers is not None else (os.cpu_count() or 1)
        if pool is None and len(fresh) > 1 and wanted > 1:
            if workers is not None or slowest > SLOW_TRIAL:
                pool = TrialPool(scenario, options.plant, min(wanted, len(fresh)))
        clock = time.perf_counter()
        for outcome in runner.batch(fresh, start, pool):
            assert outcome.rollout is not None
            outcome.rollout.save(trial_path(folder, len(outcomes)))
            outcomes.append(outcome)
            results.append(outcome)
            write_summary(summary_path, scenario, outcomes)
        if len(fresh):
            slowest = max(slowest, (time.perf_counter() - clock) / len(fresh))
        runner.continue_after(start, results)
        return results

    try:
        history = learn(learner, None, options.trials, on_trial=on_trial, batch=evaluate)
    finally:
        if pool is not None:
            pool.close()
    summary = write_summary(summary_path, scenario, outcomes, finished=True)
    return RunResult(folder, history, summary, setup)
