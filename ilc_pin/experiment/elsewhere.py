"""A learning run whose trials happen elsewhere: on a robot, under any impedance controller.

``ilc-pin trials`` keeps the results folder of ``ilc-pin run`` (``summary.json``
format 4, ``trials/NNN.npz``, the lock against a second writer) and adds
``next/``, the trial to run next:

* ``next/reference.csv``, header ``t,xr_1,...,xr_m``: the reference at the
  control rate from t = 0, in task coordinates from the start point with
  world-aligned axes (those of the scenario);
* ``next/trial.json``: the trial's number, θ, duration [s], rate [Hz], the
  task origin in the base frame [m], and the learner's prediction of it (V
  and peak force [N], and whether the safety rule shrank the step,
  :mod:`ilc_pin.learning.safety`). Once the run is finished it holds
  ``"finished": true`` and reference.csv is gone.

Every command rebuilds the learner and replays the recorded trials into it
(the learner is deterministic: the same outcomes give the same next θ), so
the folder is all the state there is. A log is checked completely before
anything is written: a refused one changes nothing.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, checked_path, write_json
from ..environments.free import NoEnvironment
from ..errors import InputError, ResultsError
from ..learning.outcome import LearningHistory, TrialOutcome, trial_outcome
from ..learning.sequential import OneTrialLearner
from ..learning.trust_region import learned_environment
from .folders import check_inside
from .inputs import check_inputs, input_hashes
from .limits import MAX_SUMMARY_BYTES
from .logs import TrialLog
from .results import (
    NEXT_TRIAL,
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
from .trials import predicted_trials_of, trial_learner

REFERENCE = Path("next") / "reference.csv"
"""The next trial's reference, in a results folder of trials run elsewhere."""


@dataclass
class TrialsRun:
    """A run of trials elsewhere, its recorded trials replayed into a fresh learner.

    Attributes:
        folder: The results folder.
        setup: The built scenario.
        learner: The learner, told every recorded trial.
        outcomes: The recorded trials, in order.
        files: SHA-256 of each trial's file.
        theta: The next trial's θ, or None once the run is finished.
        inputs: SHA-256 of the run's input files (:mod:`~ilc_pin.experiment.inputs`).
    """

    folder: Path
    setup: Setup
    learner: OneTrialLearner
    outcomes: list[TrialOutcome]
    files: list[str | None]
    theta: np.ndarray | None = None
    inputs: dict[str, str] | None = None

    @property
    def number(self) -> int:
        """The next trial's number (from 1)."""
        return len(self.outcomes) + 1

    @property
    def history(self) -> LearningHistory:
        """The run's trials, as :func:`~ilc_pin.learning.loop.learn` returns them."""
        early = self.learner.converged and len(self.outcomes) < self.setup.scenario.learning.trials
        stopped = self.learner.convergence if early else self.learner.stop_reason
        return LearningHistory(list(self.outcomes), stopped, list(self.learner.screened))

    def propose(self) -> None:
        """Ask the learner for the next θ (None once the budget is spent or it has converged)."""
        budget = self.setup.scenario.learning.trials
        self.theta = None
        if len(self.outcomes) < budget and not self.learner.converged:
            theta = self.learner.propose()[0]
            self.theta = None if self.learner.converged else theta

    def forecast(self) -> dict:
        """The prediction of the next trial: V, peak force [N], shrink and a note.

        The safety rule's (:class:`~ilc_pin.learning.safety.Forecast`) where
        the learner made one; else in the environment learned from the trials
        so far, or in free space before the first has measured one.
        """
        assert self.theta is not None
        feasible = [o for o in self.outcomes if o.feasible]
        environment = learned_environment(feasible) or NoEnvironment(self.setup.arm.task_dim)
        forecast = self.learner.forecast  # the safety rule's, anchored at the best trial
        if forecast is not None:
            value, peak = forecast.value, forecast.peak_force
        else:
            value, peak = predicted_trials_of(self.setup)(self.theta[None, :], environment)[0]
        notes = [self.learner.note, forecast.note if forecast is not None else ""]
        if isinstance(environment, NoEnvironment):
            notes.append("predicted in free space: no trial has measured the environment yet")
        return {
            "V": float(value) if np.isfinite(value) else None,
            "peak_force": float(peak) if np.isfinite(peak) else None,
            "shrink": forecast.shrink if forecast is not None else 1.0,
            "note": "; ".join(n for n in notes if n),
        }


def start(scenario: Scenario, folder: str | Path) -> TrialsRun:
    """Start a run whose trials happen elsewhere: the folder, and ``next/`` for trial 1.

    The trials run on a robot: the scenario's ``[learning] plant`` becomes
    ``"arm"`` (the learner screens θ with the arm's kinematics and reruns its
    incumbent when V drifts).

    Raises:
        ResultsError: ``folder`` holds another run or files of none.
    """
    scenario = scenario.with_overrides(**{"learning.plant": "arm"})
    folder = checked_path(folder, "a results folder")
    setup = build(scenario)
    with claim_folder(folder, what="trials-start") as held:
        inputs = input_hashes(scenario)
        write_summary(held / "summary.json", scenario, [], arm=setup.choices(), inputs=inputs,
                      elsewhere=True)  # fmt: skip
        (held / "trials").mkdir(exist_ok=True)
        run = TrialsRun(held, setup, trial_learner(setup), [], [], inputs=inputs)
        run.propose()
        write_next(run)
    return run


def read_trials_summary(folder: Path) -> dict:
    """The verified ``summary.json`` of a run of trials elsewhere in ``folder``.

    Raises:
        ResultsError: ``folder`` holds no such run (a run of simulated trials
            has no ``next/`` file), or its files were changed.
    """
    summary = read_summary(folder)
    verify_folder(folder, summary)
    if not trials_elsewhere(folder, summary):
        raise ResultsError(
            f"{folder} is a run of simulated trials (no {NEXT_TRIAL}); start one whose "
            "trials happen elsewhere with ilc-pin trials start SCENARIO --out RUN"
        )
    return summary


def next_missing(run: TrialsRun) -> list[Path]:
    """The files of ``next/`` the run needs but lacks (deleted by hand).

    ``ilc-pin trials status`` writes them again (:func:`write_next`).
    """
    needed = [NEXT_TRIAL] if run.theta is None else [NEXT_TRIAL, REFERENCE]
    return [run.folder / p for p in needed if not (run.folder / p).is_file()]


def open_run(folder: str | Path) -> TrialsRun:
    """The run in ``folder``, its trials replayed, its next θ proposed.

    Raises:
        ResultsError: ``folder`` holds no run of trials elsewhere, its files
            were changed, or its trials do not replay to the θ they ran at.
    """
    folder = checked_path(folder, "a results folder")
    summary = read_trials_summary(folder)
    scenario = Scenario.from_dict(summary["config"])
    inputs = summary.get("inputs")
    if isinstance(inputs, dict):
        check_inputs(folder, inputs, scenario)  # before the arm of a changed URDF is built
    setup = build(scenario)
    files = [row["file_sha256"] for row in summary["trials"]]
    run = TrialsRun(folder, setup, trial_learner(setup), [], files, inputs=inputs)
    for number, rollout in enumerate(load_trials(folder, summary), start=1):
        run.propose()
        recorded = np.array(rollout.meta["theta"])
        if run.theta is None or not np.allclose(run.theta, recorded, rtol=0, atol=1e-12):
            raise ResultsError(
                f"{folder}: trial {number} ran at θ = {recorded.tolist()}, but the learner "
                "replays to another θ (another ilc-pin version or scenario?); the folder cannot "
                "be continued"
            )
        outcome = trial_outcome(recorded, rollout, setup.cost)
        run.learner.tell([outcome])
        run.outcomes.append(outcome)
    run.propose()
    return run


def pending(run: TrialsRun) -> dict:
    """``next/trial.json`` of the run, checked against the learner's next θ.

    Raises:
        ResultsError: The run is finished, or the file asks for another θ than
            the learner now proposes.
    """
    path = run.folder / NEXT_TRIAL
    missing = next_missing(run)
    if missing:
        names = ", ".join(str(p.relative_to(run.folder)) for p in missing)
        raise ResultsError(
            f"{run.folder}: {names} missing; ilc-pin trials status {run.folder} writes "
            f"{'it' if len(missing) == 1 else 'them'} again"
        )
    trial = _read_json(path)
    if run.theta is None:
        raise ResultsError(f"{run.folder}: the run is finished ({len(run.outcomes)} trials)")
    if stale(run, trial):
        raise ResultsError(
            f"{path} is of trial {trial.get('trial')}, which is recorded (a tell was "
            f"interrupted); ilc-pin trials status {run.folder} writes trial {run.number}'s"
        )
    asked = np.asarray(trial.get("theta", []), dtype=float)
    same = asked.shape == run.theta.shape and np.allclose(asked, run.theta, rtol=0, atol=1e-12)
    if trial.get("trial") != run.number or not same:
        raise ResultsError(
            f"{path} asks for trial {trial.get('trial')} at θ = {trial.get('theta')}, but the "
            f"recorded trials lead to trial {run.number} at θ = {run.theta.tolist()}; it was "
            "changed by hand, or by another ilc-pin version"
        )
    return trial


def stale(run: TrialsRun, trial: dict) -> bool:
    """True if ``next/trial.json`` (read as ``trial``) lags the recorded trials.

    A ``tell`` stopped after it recorded a trial but before it wrote ``next/``
    leaves it so; :func:`write_next` writes it again.
    """
    if trial.get("finished"):
        return run.theta is not None
    return trial.get("trial") != run.number and trial.get("trial") == len(run.outcomes)


def tell(run: TrialsRun, log: TrialLog, trial: int | None = None) -> TrialOutcome:
    """Record the measured next trial of ``run``, then write the trial after it into ``next/``.

    Args:
        run: The run (:func:`open_run`), in a folder this process holds.
        log: The trial's log.
        trial: The trial number the robot says it ran, if it says (the
            log's own, if it names one, must agree).

    Returns:
        The trial's outcome (V from the measurements, the prediction in its
        rollout's ``meta["predicted"]``).

    Raises:
        InputError: The log names another trial, or cannot be this trial's
            (:meth:`~ilc_pin.learning.outcome.TrialOutcome.from_measurements`);
            nothing is written then.
    """
    expected = pending(run)
    for named in (trial, log.trial):
        if named is not None and named != run.number:
            raise InputError(f"the log is of trial {named}, but the next trial is {run.number}")
    assert run.theta is not None
    outcome = TrialOutcome.from_measurements(
        run.setup, run.theta, log.t, log.x, log.f, **log.joints
    )
    assert outcome.rollout is not None
    number = run.number
    if run.outcomes and _told_again(run.outcomes[-1], outcome):
        raise InputError(
            f"the log holds trial {number - 1}'s measurements, sample for sample, and trial "
            f"{number - 1} is recorded already, but trial {number} runs another reference: "
            f"was a tell retried? Run trial {number} ('ilc-pin trials status' shows it) and "
            "tell its log"
        )
    outcome.rollout.meta["predicted"] = expected["predicted"]
    run.files.append(save_trial(outcome.rollout, run.folder, number))
    run.outcomes.append(outcome)
    scenario = run.setup.scenario
    path, files, inputs, arm = (
        run.folder / "summary.json",
        run.files,
        run.inputs,
        run.setup.choices(),
    )
    write_summary(path, scenario, run.outcomes, files=files, arm=arm, inputs=inputs, elsewhere=True)
    run.learner.tell([outcome])
    run.propose()
    if run.theta is None:
        write_summary(
            path, scenario, run.outcomes, finished=True, files=files, arm=arm, inputs=inputs,
            elsewhere=True,
        )  # fmt: skip
    write_next(run)
    return outcome


def _told_again(last: TrialOutcome, told: TrialOutcome) -> bool:
    """Whether ``told`` repeats the recorded ``last`` trial: another θ, the same measurements.

    A trial at another θ follows another reference, so its log cannot match
    the last one's to the bit; one at the same θ (a deterministic robot
    simulation) may.
    """
    a, b = last.rollout, told.rollout
    if a is None or b is None or np.array_equal(last.theta, told.theta):
        return False
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("t", "x", "f_ext"))


def write_next(run: TrialsRun) -> None:
    """Write ``next/trial.json`` and ``next/reference.csv`` (or that the run is finished)."""
    check_inside(run.folder, run.folder / NEXT_TRIAL)
    (run.folder / "next").mkdir(exist_ok=True)
    s = run.setup
    if run.theta is None:
        with contextlib.suppress(FileNotFoundError):
            (run.folder / REFERENCE).unlink()
        stopped = run.learner.convergence or "the learner has converged"
        budget = len(run.outcomes) >= s.scenario.learning.trials
        write_json(
            run.folder / NEXT_TRIAL,
            {"finished": True, "trials": len(run.outcomes),
             "why": "the trial budget is spent" if budget else stopped},
        )  # fmt: skip
        return
    rate, duration = float(s.gains.rate), float(s.task.duration)
    times = np.arange(int(round(duration * rate)) + 1) / rate
    theta, _ = s.trial_of(run.theta)
    reference = s.reference.at(theta).sample(times)
    m = reference.shape[1]
    header = ",".join(["t", *(f"xr_{j + 1}" for j in range(m))])
    with atomic_path(run.folder / REFERENCE) as tmp:
        table = np.column_stack([times, reference])
        np.savetxt(tmp, table, "%.12g", ",", header=header, comments="")
    write_json(
        run.folder / NEXT_TRIAL,
        {
            "trial": run.number,
            "theta": run.theta.tolist(),
            "duration": duration,
            "rate": rate,
            "samples": len(times),
            "task": s.arm.task,
            "origin": s.origin.tolist(),
            "predicted": run.forecast(),
            "reference": REFERENCE.name,
            "log": f"t,x_1..x_{m},f_1..f_{m} or t,q_1..q_{s.arm.nv},dq_1..dq_{s.arm.nv},"
            f"f_1..f_{m} (CSV or NPZ), or a ROS 2 bag",
        },
    )


def read_next(folder: Path) -> dict:
    """``next/trial.json`` of a run, read checked.

    Raises:
        ResultsError: It cannot be read, or is no trial description.
    """
    return _read_json(folder / NEXT_TRIAL)


def _read_json(path: Path) -> dict:
    try:
        if path.stat().st_size > MAX_SUMMARY_BYTES:
            raise ValueError(f"larger than {MAX_SUMMARY_BYTES // 2**20} MiB")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ResultsError(f"{path}: not readable ({e}); the run cannot be continued") from None
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: not a trial description; the run cannot be continued")
    return data
