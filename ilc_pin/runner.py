"""A learning run of a scenario: trials on the chosen plant, saved trial by trial.

Results folder::

    summary.json        config, versions, every trial's V and parts, θ, status, best
    trials/NNN.npz      each trial's Rollout
    *.png               the paper's figures (see :mod:`ilc_pin.plots`)
    viewer.html         a 3D replay that opens in a browser without a server

The trials of one proposal of the learner (finite-difference probes, the
paper law's two candidate rates) all start from the controller state the
proposal found, so they can run at once on as many processes (``workers``);
the run then continues from the state left by the proposal's last trial that
counts. The results therefore do not depend on the number of workers.

The summary is rewritten after every trial, so a killed run keeps every
finished trial. ``resume`` replays the finished trials into a fresh learner
and controller (both are deterministic: the same outcomes give the same next
θ) and continues where the run stopped, so the final summary equals that of
an uninterrupted run.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import platform
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from . import __version__
from .config import ConfigError, Scenario, Setup
from .controller import AdaptiveImpedanceController, Excitation
from .environment import Environment, NoEnvironment
from .learning import (
    Learner,
    LearningHistory,
    PaperLearner,
    TrialOutcome,
    TrustRegionLearner,
    learn,
    residual_vector,
)
from .simulate import Rollout, simulate, simulate_ideal
from .surrogate import predicted_costs

RESULTS_FORMAT = 2
"""Version of the results folder layout, bumped whenever an older reader would misread it."""

PREDICTION_PERIOD = 4e-3
"""Sampling period of the learner's predicted trials [s]."""


def make_learner(setup: Setup) -> Learner:
    """The scenario's learner, starting at θ₀."""
    options = setup.scenario.learning
    neutral = setup.neutral_theta()
    if options["learner"] == "paper":
        return PaperLearner(
            setup.theta0,
            sigma0=options.get("sigma0", 0.05),
            kappa=options.get("kappa", 0.5),
            safeguard=options.get("safeguard", False),
            neutral=neutral,
        )
    return TrustRegionLearner(
        setup.theta0,
        free_space=free_space_residuals(setup),
        difference=options.get("difference", 1e-2),
        neutral=neutral,
        refresh=options["plant"] == "arm",  # the adapting controller makes V drift
        predict=predicted_costs_of(setup) if options.get("predict", True) else None,
    )


def free_space_residuals(setup: Setup) -> Callable[[np.ndarray], np.ndarray]:
    """``θ ↦ ρ`` of the target impedance with no environment: the learner's model of the plant.

    It needs no trial: only the known target impedance, reference, task and cost.
    Sampled like the scenario's trials (the ideal plant at 1 kHz, the arm at
    the control rate), so that its residuals line up with theirs.
    """
    arm = setup.scenario.learning["plant"] == "arm"
    dt = 1.0 / setup.gains.rate if arm else 1e-3
    free = NoEnvironment(setup.arm.task_dim)

    def residuals(theta: np.ndarray) -> np.ndarray:
        return residual_vector(ideal_rollout(setup, free, theta, dt), setup.cost)

    return residuals


def predicted_costs_of(setup: Setup) -> Callable[[np.ndarray, Environment], np.ndarray]:
    """``(θ batch, environment) ↦ V``: the target impedance's trials in a model environment.

    The learner's prediction of a trial (see :mod:`ilc_pin.surrogate`): only
    the known target impedance, reference, task and cost, and the
    environment the learner fitted to its trials.
    """

    def costs(thetas: np.ndarray, environment: Environment) -> np.ndarray:
        return predicted_costs(
            setup.impedance,
            environment,
            lambda times: setup.reference.sample(times, thetas),
            setup.task.sample,
            setup.cost,
            setup.task.duration,
            len(thetas),
            dt=PREDICTION_PERIOD,
        )

    return costs


def ideal_rollout(setup: Setup, environment: Environment, theta: np.ndarray, dt: float) -> Rollout:
    """One trial at θ on the ideal plant (the target impedance) in ``environment``."""
    m = setup.arm.task_dim
    return simulate_ideal(
        setup.impedance,
        environment,
        setup.reference.at(theta),
        setup.task.duration,
        np.zeros(m),
        dt=dt,
        task=setup.task,
        substeps=int(setup.scenario.learning.get("substeps", 1)),
    )


class TrialRunner:
    """Runs trials of a scenario on its plant; the controller's estimate carries over.

    Args:
        setup: The built scenario.
        plant: ``"arm"`` (the true arm under the adaptive controller) or
            ``"ideal"`` (the target impedance itself).
    """

    def __init__(self, setup: Setup, plant: str):
        self.setup = setup
        self.plant = plant
        self.controller: AdaptiveImpedanceController | None = (
            setup.controller() if plant == "arm" else None
        )

    def __call__(self, theta: np.ndarray) -> TrialOutcome:
        """One trial at θ."""
        s = self.setup
        if self.controller is None:
            rollout = ideal_rollout(s, s.environment, theta, dt=1e-3)
        else:
            rollout = simulate(
                s.true_arm,
                self.controller,
                s.environment,
                s.reference.at(theta),
                s.task.duration,
                s.q0,
                task=s.task,
                sensor=s.sensor,
                record_lyapunov=False,
                friction=s.friction,
                substeps=s.substeps,
            )
        rollout.meta.update(theta=[float(v) for v in theta])
        return self.outcome(theta, rollout)

    def outcome(self, theta: np.ndarray, rollout: Rollout) -> TrialOutcome:
        """The learner's view of a finished trial."""
        if rollout.failed:
            return TrialOutcome(np.array(theta, dtype=float), None, None, rollout)
        cost = self.setup.cost
        return TrialOutcome(
            np.array(theta, dtype=float),
            rollout.cost(cost),
            residual_vector(rollout, cost),
            rollout,
        )

    def restore_after(self, rollout: Rollout) -> None:
        """Put the controller in the state it had after a finished trial (for resuming)."""
        if self.controller is None or rollout.failed:
            return  # a failed trial leaves the estimate as it was
        excitation = None
        if rollout.Q_e.size:
            excitation = Excitation(rollout.T_e, rollout.Q_e, rollout.r_e)
        self.controller.restore((rollout.psi[-1].copy(), excitation))

    def snapshot(self) -> tuple | None:
        """The controller state trials start from (None on the ideal plant)."""
        return None if self.controller is None else self.controller.snapshot()

    def batch(
        self, thetas: np.ndarray, start: tuple | None, pool: TrialPool | None = None
    ) -> Iterator[TrialOutcome]:
        """Trials of one proposal, each from the controller state ``start``, in order.

        Args:
            thetas: Parameters, shape (k, n_θ).
            start: :meth:`snapshot` from before the proposal.
            pool: Processes to run them on; None runs them here, one by one.

        Yields:
            Each trial's outcome as soon as it and the ones before it are done.
            The controller is left at ``start``: see :meth:`continue_after`.
        """
        if pool is not None and len(thetas) > 1:
            for theta, rollout in zip(thetas, pool.trials(thetas, start), strict=True):
                rollout.meta.update(theta=[float(v) for v in theta])
                yield self.outcome(theta, rollout)
            return
        for theta in thetas:
            if self.controller is not None and start is not None:
                self.controller.restore(start)
            yield self(theta)
        if self.controller is not None and start is not None:
            self.controller.restore(start)

    def continue_after(self, start: tuple | None, outcomes: list[TrialOutcome]) -> None:
        """Leave the controller as the last trial of ``outcomes`` that counts left it."""
        if self.controller is None or start is None:
            return
        self.controller.restore(start)
        for outcome in outcomes:
            if outcome.rollout is not None:
                self.restore_after(outcome.rollout)


class TrialPool:
    """Processes that run trials of one scenario (see :meth:`TrialRunner.batch`).

    Each process builds the scenario once and keeps its controller; a trial
    restores the estimate it is sent, so it computes what the parent would.

    Args:
        scenario: The scenario.
        plant: ``"arm"`` or ``"ideal"``.
        workers: Number of processes.
    """

    def __init__(self, scenario: Scenario, plant: str, workers: int):
        self.workers = workers
        self._executor = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_trial_worker,
            initargs=(scenario.data, plant),
        )

    def trials(self, thetas: np.ndarray, start: tuple | None) -> Iterator[Rollout]:
        """The rollouts of trials at ``thetas``, each from ``start``, in order."""
        return self._executor.map(_worker_trial, [(theta, start) for theta in thetas])

    def close(self) -> None:
        """Stop the processes."""
        self._executor.shutdown(cancel_futures=True)


_WORKER_RUNNER: TrialRunner | None = None


def _start_trial_worker(data: dict, plant: str) -> None:
    global _WORKER_RUNNER
    _WORKER_RUNNER = TrialRunner(Scenario.from_dict(data).build(), plant)


def _worker_trial(task: tuple[np.ndarray, tuple | None]) -> Rollout:
    theta, start = task
    assert _WORKER_RUNNER is not None
    if _WORKER_RUNNER.controller is not None and start is not None:
        _WORKER_RUNNER.controller.restore(start)
    rollout = _WORKER_RUNNER(theta).rollout
    assert rollout is not None
    return rollout


SLOW_TRIAL = 0.3
"""A trial slower than this [s] makes ``workers=None`` start processes for proposals."""


@dataclass
class RunResult:
    """What :func:`run` returns."""

    folder: Path
    history: LearningHistory
    summary: dict


def versions() -> dict[str, str]:
    """Versions of ilc-pin and the libraries it stands on."""
    return {
        "ilc_pin": __version__,
        "pinocchio": pin.__version__,
        "casadi": ca.CasadiMeta.version(),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def run(
    scenario: Scenario,
    folder: str | Path,
    resume: bool = False,
    on_trial: Callable[[int, TrialOutcome], None] | None = None,
    plots: bool = True,
    viewer: bool = True,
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
        plots: Write the PNG figures at the end.
        viewer: Write ``viewer.html`` (a Meshcat replay, see :mod:`ilc_pin.viz`) at the end.
        setup: ``scenario.build()``, if the caller has already built it.
        workers: Processes for the trials of one proposal. None: the
            machine's cores, once a trial has taken more than
            :data:`SLOW_TRIAL` (fast trials are cheaper here than shipped to
            another process); 1: all trials in this process.
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    folder = Path(folder)
    trials_dir = folder / "trials"
    summary_path = folder / "summary.json"
    done: list[Path] = []
    if resume:
        if not summary_path.is_file():
            raise ConfigError(f"{folder}: nothing to resume (no summary.json)")
        previous = read_summary(folder)
        if previous["config"] != scenario.data:
            raise ConfigError(
                f"{folder} was made with another configuration; resume it with the same "
                "scenario and options, or choose a new --out folder"
            )
        done = sorted(trials_dir.glob("*.npz"))
    elif summary_path.exists():
        raise ConfigError(
            f"{folder} already holds a run; use --resume {folder} to continue it or choose "
            "another --out folder"
        )
    setup = setup or scenario.build()
    trials_dir.mkdir(parents=True, exist_ok=True)
    options = scenario.learning
    runner = TrialRunner(setup, options["plant"])
    learner = make_learner(setup)
    replay = [Rollout.load(p) for p in done]
    outcomes: list[TrialOutcome] = []
    pool: TrialPool | None = None
    slowest = 0.0

    def evaluate(batch: np.ndarray) -> list[TrialOutcome]:
        nonlocal pool, slowest
        start = runner.snapshot()
        results: list[TrialOutcome] = []
        for theta in batch:  # trials already on disk
            index = len(outcomes)
            if index >= len(replay):
                break
            rollout = replay[index]
            recorded = np.array(rollout.meta["theta"])
            if not np.allclose(recorded, theta, rtol=0, atol=1e-12):
                raise ConfigError(
                    f"{folder}: trial {index} was run at θ = {recorded.tolist()} but the "
                    f"learner now proposes {theta.tolist()}; the folder does not belong to "
                    "this run"
                )
            results.append(runner.outcome(theta, rollout))
            outcomes.append(results[-1])
        fresh = batch[len(results) :]
        wanted = workers if workers is not None else (os.cpu_count() or 1)
        if pool is None and len(fresh) > 1 and wanted > 1:
            if workers is not None or slowest > SLOW_TRIAL:
                pool = TrialPool(scenario, options["plant"], min(wanted, len(fresh)))
        clock = time.perf_counter()
        for outcome in runner.batch(fresh, start, pool):
            assert outcome.rollout is not None
            outcome.rollout.save(trials_dir / f"{len(outcomes):03d}.npz")
            outcomes.append(outcome)
            results.append(outcome)
            write_summary(summary_path, scenario, outcomes)
        if len(fresh):
            slowest = max(slowest, (time.perf_counter() - clock) / len(fresh))
        runner.continue_after(start, results)
        return results

    try:
        history = learn(learner, None, int(options["trials"]), on_trial=on_trial, batch=evaluate)
    finally:
        if pool is not None:
            pool.close()
    summary = write_summary(summary_path, scenario, outcomes, finished=True)
    if plots:
        from .plots import write_figures

        write_figures(folder, setup, history)
    if viewer:
        from .viz import write_html

        write_html(
            setup, [o.rollout for o in outcomes if o.rollout is not None], folder / "viewer.html"
        )
    return RunResult(folder, history, summary)


def load_results(folder: str | Path) -> tuple[Scenario, dict, list[Rollout]]:
    """Read a results folder: its scenario, ``summary.json`` and every saved trial.

    Raises:
        ConfigError: The folder holds no run.
    """
    folder = Path(folder)
    summary = read_summary(folder)
    scenario = Scenario.from_dict(summary["config"])
    rollouts = [Rollout.load(p) for p in sorted((folder / "trials").glob("*.npz"))]
    return scenario, summary, rollouts


def read_summary(folder: str | Path) -> dict:
    """``summary.json`` of a results folder, refused unless this version can read the folder.

    Raises:
        ConfigError: No summary, an unreadable one, or one of another results format.
    """
    path = Path(folder) / "summary.json"
    if not path.is_file():
        raise ConfigError(
            f"{folder}: not a results folder (no summary.json); make one with ilc-pin run"
        )
    try:
        summary = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not a readable summary ({e}); rerun into a new folder") from e
    found = summary.get("format") if isinstance(summary, dict) else None
    if found != RESULTS_FORMAT:
        made_by = summary.get("versions", {}).get("ilc_pin", "?") if found is not None else "?"
        raise ConfigError(
            f"{folder} was written in results format {found} (ilc-pin {made_by}); this "
            f"ilc-pin {__version__} reads format {RESULTS_FORMAT} only. Rerun the scenario "
            "into a new folder: its trials cannot be read safely"
        )
    return summary


def write_summary(
    path: Path, scenario: Scenario, outcomes: list[TrialOutcome], finished: bool = False
) -> dict:
    """Write ``summary.json`` for the trials so far; returns it."""
    trials = []
    best_value = float("inf")
    best_index = None
    for i, o in enumerate(outcomes):
        if o.feasible and o.value < best_value:
            best_value, best_index = o.value, i
        trials.append(
            {
                "trial": i,
                "theta": [float(v) for v in o.theta],
                "status": o.rollout.status if o.rollout is not None else "failed",
                "reason": o.rollout.reason if o.rollout is not None else "",
                "saturated_samples": int(o.rollout.saturated.sum()) if o.rollout else 0,
                "sensor_faults": int(o.rollout.sensor_fault.sum()) if o.rollout else 0,
                "V": o.value if o.feasible else None,
                "tracking": o.cost.tracking if o.cost else None,
                "force": o.cost.force if o.cost else None,
                "best_V_so_far": best_value if best_index is not None else None,
            }
        )
    summary = {
        "format": RESULTS_FORMAT,
        "scenario": scenario.name,
        "config": scenario.data,
        "versions": versions(),
        "finished": finished,
        "trials_used": len(outcomes),
        "trials": trials,
        "best": None
        if best_index is None
        else {"trial": best_index, "theta": trials[best_index]["theta"], "V": best_value},
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(path)
    return summary
