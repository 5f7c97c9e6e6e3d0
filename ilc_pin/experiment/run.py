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

from ..atomic import checked_path
from ..control.stability import check_sampled_stability
from ..errors import ConfigError, InputError, ResultsError, StorageError
from ..learning.loop import learn
from ..learning.outcome import LearningHistory, TrialOutcome
from ..sim.checks import LEFT_LIMITS, SATURATED, SINGULAR
from ..sim.engines import wall_clock
from ..sim.rollout import Rollout
from .feasibility import trial_screen
from .folders import check_inside
from .inputs import check_inputs, input_hashes, without_budget
from .results import (
    check_folder,
    claim_folder,
    load_trials,
    read_summary,
    save_trial,
    trials_elsewhere,
    verify_folder,
    write_summary,
)
from .scenario import Scenario
from .setup import Setup, build
from .trials import TrialPool, TrialRunner, make_learner

SLOW_TRIAL = 0.3
"""A trial slower than this [s] makes ``workers=None`` start processes for proposals."""


@dataclass
class RunResult:
    """What :func:`~.experiment.run.run` returns.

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
            another process); 1: all trials in this process, as always with
            an engine that runs by the wall clock (``[plant] engine =
            "realtime"``).

    Raises:
        ResultsError: ``folder`` holds another run (or, with ``resume``, none).
        ConfigError: ``workers`` below 1, or above 1 for a wall-clock engine.
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    folder = checked_path(folder, "a results folder")
    if not isinstance(scenario, Scenario):
        raise InputError(
            f"run needs a Scenario (Scenario.load(name)); got {type(scenario).__name__}"
        )
    workers = trial_workers(scenario, workers)
    check_folder(folder, resume)  # refused before the build's time is spent
    if resume:
        check_resume(folder, scenario)
    setup = setup or build(scenario)
    runner = TrialRunner(setup, scenario.learning.plant)
    if runner.controller is not None:  # before anything is written: a short margin is one line
        check_sampled_stability(runner.controller, setup.true_arm, setup.q0)
    with claim_folder(folder, resume):
        return _run(scenario, folder, resume, on_trial, setup, runner, workers)


def trial_workers(scenario: Scenario, workers: int | None) -> int | None:
    """The ``workers`` a run of ``scenario`` takes: 1 for an engine that runs by the wall clock.

    Raises:
        ConfigError: More than 1 for such an engine (``[plant] engine = "realtime"``).
    """
    if not wall_clock(scenario.plant.engine):
        return workers
    if workers not in (None, 1):
        raise ConfigError(
            f"[plant] engine = {scenario.plant.engine!r} runs its trials by the wall clock, one "
            f"after another; leave out --workers (got {workers})"
        )
    return 1


def check_resume(folder: Path, scenario: Scenario | None = None) -> dict:
    """The summary of the run in ``folder``, if ``scenario`` may continue it; refused otherwise.

    The run's trials must match its summary, its configuration must be
    ``scenario``'s (default: its own) but for a trial budget (more trials
    continue it; fewer than it has are refused), and every input file it
    recorded must be unchanged (:func:`~ilc_pin.experiment.inputs.check_inputs`).

    Raises:
        ResultsError: Saying what does not match and how to go on.
    """
    for inside in ("trials", "next"):  # before anything is read through a planted link
        check_inside(folder, folder / inside / "x")
    summary = read_summary(folder)
    verify_folder(folder, summary)
    if trials_elsewhere(folder, summary):
        raise ResultsError(
            f"{folder} holds trials run elsewhere (ilc-pin trials); continue it with "
            f"ilc-pin trials tell {folder} LOG"
        )
    scenario = scenario or Scenario.from_dict(summary["config"])
    if without_budget(summary["config"]) != without_budget(scenario.data):
        raise ResultsError(
            f"{folder} was made with another configuration; resume it with the same "
            "scenario and options, or choose a new --out folder"
        )
    done = len(summary["trials"])
    if scenario.learning.trials < done:
        raise ResultsError(
            f"{folder} already has {done} trials; a trial budget of "
            f"{scenario.learning.trials} cannot continue it: give at least {done}"
        )
    recorded = summary.get("inputs")
    if isinstance(recorded, dict):
        check_inputs(folder, recorded, scenario)
    return summary


def _run(
    scenario: Scenario,
    folder: Path,
    resume: bool,
    on_trial: Callable[[int, TrialOutcome], None] | None,
    setup: Setup,
    runner: TrialRunner,
    workers: int | None,
) -> RunResult:
    """:func:`run` in a folder it holds."""
    summary_path = folder / "summary.json"
    replay: list[Rollout] = []
    files: list[str | None] = []
    inputs = None
    if resume:
        summary = check_resume(folder, scenario)  # again, now that the folder is held
        replay = load_trials(folder, summary)
        files = [row["file_sha256"] for row in summary["trials"]]
        inputs = summary.get("inputs")
    if not isinstance(inputs, dict):  # a new run, or one written before inputs were recorded
        inputs = input_hashes(scenario)
    options = scenario.learning
    if not resume:  # the folder is this run's from now on, before anything else is in it
        write_summary(summary_path, scenario, [], arm=setup.choices(), inputs=inputs)
    try:
        check_inside(folder, folder / "trials" / "001.npz")
        (folder / "trials").mkdir(exist_ok=True)
    except OSError as e:
        raise StorageError(f"cannot write into {folder}: {e.strerror}; choose another --out") from e
    learner = make_learner(setup)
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
            if learner.forecast is not None and len(batch) == 1:  # predicted next to measured
                outcome.rollout.meta["predicted"] = learner.forecast.as_dict()
            files[len(outcomes) :] = [save_trial(outcome.rollout, folder, len(outcomes) + 1)]
            outcomes.append(outcome)
            results.append(outcome)
            write_summary(
                summary_path, scenario, outcomes, files=files, arm=setup.choices(), inputs=inputs
            )
        if len(fresh):
            slowest = max(slowest, (time.perf_counter() - clock) / len(fresh))
        runner.continue_after(start, results)
        return results

    try:
        screen = trial_screen(setup, options.plant)
        history = learn(
            learner,
            None,
            options.trials,
            on_trial=on_trial,
            batch=evaluate,
            screen=screen,
            first_failed=lambda outcome: first_trial_advice(scenario, outcome),
        )
    finally:
        if pool is not None:
            pool.close()
    summary = write_summary(
        summary_path,
        scenario,
        outcomes,
        finished=True,
        files=files,
        stopped=history.stopped,
        arm=setup.choices(),
        inputs=inputs,
    )
    return RunResult(folder, history, summary, setup)


RAW_GAINS = ("K1", "null_damping", "adaptation")
"""``[controller]`` keys that are one arm's numbers (their arm-relative forms travel)."""


def first_trial_advice(scenario: Scenario, outcome: TrialOutcome) -> str:
    """Why a run stops after its first trial failed, and what to change (one line).

    The first trial runs the learner's first θ: a controller that fails
    there fails every trial the same way, and the budget would be spent near
    θ₀ on the same failure.
    """
    rollout = outcome.rollout
    reason = rollout.reason if rollout is not None else "it did not run"
    raw = [key for key in RAW_GAINS if key in scenario.data.get("controller", {})]
    gains = (
        f"leave out the raw [controller] {', '.join(raw)} (the arm-relative defaults scale to "
        "this arm)"
        if raw
        else "lower [controller] task_damping or adaptation_rate"
    )
    saturated = float(np.mean(rollout.saturated)) if rollout is not None else 0.0
    if saturated > 0.1:
        held = (
            f"its torque was held at the effort limits for {100 * saturated:.0f} % of the ticks: "
        )
        change = (
            f"{'' if SATURATED in reason else held}the arm needs more torque than they allow "
            "(check [arm] effort_limit and the arm's masses, or ask for a gentler task)"
        )
    elif LEFT_LIMITS in reason:
        change = f"start further from that limit ([arm] q0), shorten the task, or {gains}"
    elif SINGULAR in reason:
        change = "choose a start ([arm] q0) or a task that stays clear of the singularity"
    else:
        change = f"{gains}, or raise [controller] rate"
    return (
        f"trial 1 failed at the untouched reference θ₀ ({reason}), so the controller, not "
        f"the reference, is the problem; {change}"
    )
