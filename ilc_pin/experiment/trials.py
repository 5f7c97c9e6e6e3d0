"""Trials of a scenario on its plant, one proposal of the learner at a time, here or on processes.

The trials of one proposal of the learner (the paper law's two candidate
rates, the trust-region learner's finite-difference probes without
predictions) all start from the controller state the
proposal found (a :class:`~ilc_pin.control.state.ControllerState`), so they
can run at once on as many processes; the run then continues from the state
left by the proposal's last trial that counts. The results therefore do not
depend on the number of processes.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..control.impedance import TargetImpedance
from ..control.state import ControllerState
from ..environments.base import Environment
from ..environments.free import NoEnvironment
from ..errors import WorkerError
from ..learning.learner import Learner
from ..learning.outcome import TrialOutcome, residual_vectors, trial_outcome
from ..learning.paper import PaperLearner
from ..learning.prediction import Impedances, ideal_batch, predicted_trials, prediction_period
from ..learning.safety import SafetyRule
from ..learning.sequential import OneTrialLearner
from ..learning.trust_region import TrustRegionLearner
from ..model.posture import reach
from ..sim.engines import simulate
from ..sim.ideal import DIVERGED, simulate_ideal
from ..sim.metrics import trial_metrics
from ..sim.rollout import Rollout
from .feasibility import trial_screen
from .impedance_search import FACTOR_RANGE
from .scenario import Scenario
from .setup import IDEAL_PERIOD, Setup, build

IMPEDANCE_BOUND = 0.999 * np.log(FACTOR_RANGE)
"""The learner keeps a learned impedance's coordinates within this, inside the allowed range."""


def make_learner(setup: Setup) -> Learner:
    """The scenario's learner, starting at θ₀."""
    options = setup.scenario.learning
    neutral = setup.learned_start(setup.neutral_theta())

    def given(*names: str) -> dict:  # the learner's own defaults for the options not given
        return {k: getattr(options, k) for k in names if getattr(options, k) is not None}

    if options.learner == "paper":
        return PaperLearner(setup.theta0, neutral=neutral, **given("sigma0", "kappa", "safeguard"))
    return TrustRegionLearner(
        setup.learned_start(setup.theta0),
        free_space=free_space_residuals(setup),
        affine=len(setup.theta0),
        bound=None if setup.search is None else IMPEDANCE_BOUND,
        neutral=neutral,
        refresh=options.plant == "arm",  # the adapting controller makes V drift
        predict=predicted_costs_of(setup) if options.predict else None,
        safety=SafetyRule(predicted_trials_of(setup), options.max_force, options.max_cost_ratio),
        **given("difference"),
    )


def trial_learner(setup: Setup) -> OneTrialLearner:
    """The learner of ``run``, for trials run one at a time elsewhere (on a robot).

    :func:`make_learner` (its predictions, free-space model and safety rule)
    with the screening of the arm plant
    (:func:`~ilc_pin.experiment.feasibility.trial_screen`), asking for exactly
    one trial per proposal (:class:`~ilc_pin.learning.sequential.OneTrialLearner`).
    Propose with ``learner.propose()[0]``, tell it
    ``[TrialOutcome.from_measurements(setup, θ, t, x, f)]``.
    """
    return OneTrialLearner(make_learner(setup), trial_screen(setup, "arm"))


def free_space_residuals(setup: Setup) -> Callable[[np.ndarray], np.ndarray]:
    """``θ ↦ ρ`` of the target impedance with no environment: the learner's model of the plant.

    It needs no trial: only the known target impedance, reference, task and cost.
    Sampled like the scenario's trials (the ideal plant at 1 kHz, the arm at
    the control rate), so that its residuals line up with theirs. It takes
    θ (n_θ,) → ρ, or a batch (k, n_θ) → (k, len ρ), integrated at once
    (:func:`~ilc_pin.learning.prediction.ideal_batch`). A trial that leaves
    the :func:`divergence_region` has residuals of inf. With a learned
    impedance θ is the learned vector ``z``, each trial of the batch has its
    own impedance (:func:`per_impedance`), and one that cannot be realised
    has residuals of inf.
    """
    arm = setup.scenario.learning.plant == "arm"
    dt = 1.0 / setup.gains.rate if arm else IDEAL_PERIOD
    steps = int(round(setup.task.duration / dt))
    times = dt * np.arange(steps + 1)
    x_t = setup.task.sample(times)
    free = NoEnvironment(setup.arm.task_dim)
    bound = divergence_region(setup)

    def integrate(impedance: Impedances, thetas: np.ndarray) -> np.ndarray:
        x, f, kept = ideal_batch(
            impedance,
            free,
            lambda t: setup.reference.sample(t, thetas),
            steps,
            dt,
            setup.scenario.learning.substeps,
            bound,
        )
        rho = residual_vectors(times, x, x_t, f, setup.cost)
        rho[~kept] = np.inf
        return rho

    def residuals(theta: np.ndarray) -> np.ndarray:
        thetas = np.atleast_2d(theta)
        rho = per_impedance(setup, thetas, integrate)
        return rho if np.ndim(theta) == 2 else rho[0]

    return residuals


def per_impedance(
    setup: Setup,
    zs: np.ndarray,
    evaluate: Callable[[Impedances, np.ndarray], np.ndarray],
) -> np.ndarray:
    """``evaluate(impedances, θ batch)`` over a batch of learned vectors, in one call.

    Without a learned impedance ``zs`` are θ, all of the scenario's
    impedance. With one, each row gets the impedance of its own η (rows that
    share an η share it), and a row whose impedance cannot be run
    (:meth:`~ilc_pin.experiment.impedance_search.ImpedanceSearch.problem`)
    gets inf.
    """
    search = setup.search
    if search is None:
        return evaluate(setup.impedance, zs)
    thetas, etas = search.split(zs)
    unique, which = np.unique(etas, axis=0, return_inverse=True)
    which = which.ravel()
    runnable = {k: search.impedance(eta) for k, eta in enumerate(unique) if not search.problem(eta)}
    rows = np.flatnonzero([k in runnable for k in which])
    if not rows.size:  # every impedance refused: the shape of one evaluation, all inf
        return np.full_like(evaluate(setup.impedance, thetas[:1]), np.inf).repeat(len(zs), 0)
    values = evaluate([runnable[k] for k in which[rows]], thetas[rows])
    out = np.full((len(zs), *values.shape[1:]), np.inf)
    out[rows] = values
    return out


def predicted_costs_of(setup: Setup) -> Callable[[np.ndarray, Environment], np.ndarray]:
    """``(θ batch, environment) ↦ V``: the target impedance's trials in a model environment.

    The learner's prediction of a trial (see :mod:`ilc_pin.learning.prediction`): only
    the known target impedance, reference, task and cost, and the
    environment the learner fitted to its trials.
    """
    trials = predicted_trials_of(setup)

    def costs(zs: np.ndarray, environment: Environment) -> np.ndarray:
        return trials(zs, environment)[:, 0]

    return costs


def predicted_trials_of(setup: Setup) -> Callable[[np.ndarray, Environment], np.ndarray]:
    """``(θ batch (P, n_θ), environment) ↦ [V, peak |f|]`` (P, 2), the peak force in N.

    :func:`predicted_costs_of`'s trials with their peak force
    (:func:`~ilc_pin.learning.prediction.predicted_trials`).
    """

    def trials(zs: np.ndarray, environment: Environment) -> np.ndarray:
        def predict(impedance: Impedances, thetas: np.ndarray) -> np.ndarray:
            return predicted_trials(
                impedance,
                environment,
                lambda times: setup.reference.sample(times, thetas),
                setup.task.sample,
                setup.cost,
                setup.task.duration,
                len(thetas),
                dt=prediction_period(impedance, environment),
            )

        return per_impedance(setup, zs, predict)

    return trials


def ideal_rollout(
    setup: Setup,
    environment: Environment,
    theta: np.ndarray,
    dt: float,
    impedance: TargetImpedance | None = None,
) -> Rollout:
    """One trial at θ on the ideal plant (the target impedance) in ``environment``.

    ``impedance`` replaces the scenario's (a learned one).

    The ideal plant stands for the scenario's arm, so a trial whose state
    leaves :data:`~ilc_pin.sim.ideal.DIVERGED` × the larger of the arm's
    reach and the task's extent has diverged and fails there
    (:func:`divergence_region`): a θ the learner overshot to never integrates
    on to a V of 1e226.
    """
    m = setup.arm.task_dim
    return simulate_ideal(
        setup.impedance if impedance is None else impedance,
        environment,
        setup.reference.at(theta),
        setup.task.duration,
        np.zeros(m),
        dt=dt,
        task=setup.task,
        substeps=setup.scenario.learning.substeps,
        bound=divergence_region(setup),
    )


def divergence_region(setup: Setup) -> float:
    """The radius ``|x| = max_i |x_i|`` an ideal trial of ``setup`` may explore [m].

    :data:`~ilc_pin.sim.ideal.DIVERGED` × the larger of the arm's reach and
    the task's largest coordinate: 900 m for the paper's 0.9 m arm, so the
    paper's θ₀ = [5, 3] (a reference 2.5 m out) runs, and a θ of 2·10⁵ fails.
    """
    task = np.abs(setup.task.sample(np.linspace(0.0, setup.task.duration, 101))).max()
    return DIVERGED * max(reach(setup.arm), float(task))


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
        self.psi_true = (  # known in a simulation: the metrics compare the estimate with it
            None
            if self.controller is None
            else self.controller.reg.base.project(setup.true_arm.inertial_parameters())
        )

    def __call__(self, z: np.ndarray) -> TrialOutcome:
        """One trial at the learned vector ``z``: θ, then the learned impedance's η if any."""
        s = self.setup
        theta, impedance = s.trial_of(z)
        if self.controller is None:
            rollout = ideal_rollout(s, s.environment, theta, dt=IDEAL_PERIOD, impedance=impedance)
        else:
            if s.search is not None:
                self.controller.set_impedance(impedance)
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
                engine=s.scenario.plant.engine,
            )
        rollout.meta.update(
            theta=[float(v) for v in z],
            metrics=trial_metrics(rollout, impedance, self.psi_true),
        )
        if s.search is not None:
            rollout.meta.update(impedance=s.search.describe(s.search.split(z)[1]))
        return self.outcome(z, rollout)

    def outcome(self, theta: np.ndarray, rollout: Rollout) -> TrialOutcome:
        """The learner's view of a finished trial (:func:`~ilc_pin.learning.outcome.trial_outcome`).

        A trial whose state, force or V is not finite is marked ``failed``
        here, with the reason, before it is saved.
        """
        return trial_outcome(theta, rollout, self.setup.cost)

    def restore_after(self, rollout: Rollout) -> None:
        """Put the controller in the state it had after a finished trial (for resuming)."""
        if self.controller is None or rollout.failed:
            return  # a failed trial leaves the estimate as it was
        self.controller.load_state(rollout.final_state())

    def start_state(self) -> ControllerState | None:
        """The controller state trials start from (None on the ideal plant)."""
        return None if self.controller is None else self.controller.export_state()

    def batch(
        self, thetas: np.ndarray, start: ControllerState | None, pool: TrialPool | None = None
    ) -> Iterator[TrialOutcome]:
        """Trials of one proposal, each from the controller state ``start``, in order.

        Args:
            thetas: Parameters, shape (k, n_θ).
            start: :meth:`start_state` from before the proposal.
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
                self.controller.load_state(start)
            yield self(theta)
        if self.controller is not None and start is not None:
            self.controller.load_state(start)

    def continue_after(self, start: ControllerState | None, outcomes: list[TrialOutcome]) -> None:
        """Leave the controller as the last trial of ``outcomes`` that counts left it."""
        if self.controller is None or start is None:
            return
        self.controller.load_state(start)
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

    def trials(self, thetas: np.ndarray, start: ControllerState | None) -> Iterator[Rollout]:
        """The rollouts of trials at ``thetas``, each from ``start``, in order.

        Raises:
            WorkerError: A worker process died (killed, or out of memory); the
                trials yielded before it are kept by the caller.
        """
        try:
            yield from self._executor.map(_worker_trial, [(theta, start) for theta in thetas])
        except BrokenProcessPool:
            raise WorkerError(
                "a trial worker process died (killed or out of memory); the finished trials "
                "are kept in the results folder and --resume continues (fewer --workers leave "
                "each more memory)"
            ) from None

    def close(self) -> None:
        """Stop the processes."""
        self._executor.shutdown(cancel_futures=True)


_WORKER_RUNNER: TrialRunner | None = None


def _start_trial_worker(data: dict, plant: str) -> None:
    global _WORKER_RUNNER
    _WORKER_RUNNER = TrialRunner(build(Scenario.from_dict(data)), plant)


def _worker_trial(task: tuple[np.ndarray, ControllerState | None]) -> Rollout:
    theta, start = task
    assert _WORKER_RUNNER is not None
    if _WORKER_RUNNER.controller is not None and start is not None:
        _WORKER_RUNNER.controller.load_state(start)
    rollout = _WORKER_RUNNER(theta).rollout
    assert rollout is not None
    return rollout
