"""Learners: the paper's law (eq. 12, Remark 2), the trust-region learner, and failed trials."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.cost import Cost, CostParts
from ilc_pin.environments import DivergentField
from ilc_pin.experiment.generic import generic_scenario
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner, make_learner, predicted_costs_of
from ilc_pin.learning import PaperLearner, TrialOutcome, TrustRegionLearner, learn, residual_vector
from ilc_pin.learning.prediction import predicted_costs
from ilc_pin.learning.surrogate import LearnedEnvironment
from ilc_pin.learning.trust_region import fitted_quadratic
from ilc_pin.sim.ideal import simulate_ideal
from ilc_pin.trajectory import Bezier, PointToPoint


def quadratic_trial(theta: np.ndarray, centre: float = 2.0, floor: float = 1.0) -> TrialOutcome:
    """V(θ) = |θ − c|² + V* with residuals ρ = [θ − c, √V*], so |ρ|² = V."""
    residual = np.concatenate([theta - centre, [np.sqrt(floor)]])
    return TrialOutcome(theta.copy(), CostParts(float(residual @ residual), 0.0), residual)


def test_paper_law_is_not_monotone_near_a_positive_optimum() -> None:
    """θ⁺ = θ − σV aims at V = 0; with V* = 1 > 0 it overshoots and V rises again."""
    learner = PaperLearner(np.array([0.0]), sigma0=0.05, kappa=0.5)
    history = learn(learner, quadratic_trial, 30)
    accepted = [learner.history[0].value]
    values = history.values
    assert values.min() < 1.05  # it gets near the optimum V* = 1 ...
    # ... but the iterate it keeps does not stay there: V of consecutive kept points rises
    kept = [min(values[i : i + 2]) for i in range(1, len(values) - 1, 2)]
    accepted.extend(kept)
    assert np.any(np.diff(accepted) > 1e-3)


def test_paper_law_with_safeguard_never_keeps_a_worse_point() -> None:
    learner = PaperLearner(np.array([0.0]), sigma0=0.05, kappa=0.5, safeguard=True)
    learn(learner, quadratic_trial, 30)
    assert learner.current is not None
    assert learner.current.value == pytest.approx(learner.best.value)
    assert learner.best.value < 1.05


def test_paper_law_backs_off_from_failed_trials() -> None:
    """Trials with θ > 3 fail; the learner backs off and its slope stays finite."""

    def trial(theta: np.ndarray) -> TrialOutcome:
        if theta[0] > 3.0:
            return TrialOutcome(theta.copy(), None)
        return quadratic_trial(theta, centre=2.9)

    learner = PaperLearner(np.array([5.0]), sigma0=0.3)
    history = learn(learner, trial, 16)
    assert not history.outcomes[0].feasible and history.outcomes[1].theta[0] == 2.5
    assert all(s is None or np.isfinite(s) for s in learner.slope)
    assert history.best is not None and history.best.theta[0] <= 3.0


def test_trust_region_solves_a_linear_least_squares_problem_in_four_trials() -> None:
    """θ₀, two difference probes, one Gauss–Newton step: the exact minimiser of |Aθ − b|²."""
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(30, 2)), rng.normal(size=30)
    best = np.linalg.lstsq(A, b, rcond=None)[0]

    def trial(theta: np.ndarray) -> TrialOutcome:
        r = A @ theta - b
        return TrialOutcome(theta.copy(), CostParts(float(r @ r), 0.0), r)

    learner = TrustRegionLearner(np.array([3.0, -2.0]))
    history = learn(learner, trial, 4)
    assert np.allclose(history.outcomes[3].theta, best, atol=1e-8)


def test_a_learner_that_converges_before_the_budget_says_why() -> None:
    """At the exact minimiser of |Aθ − b|² no step improves V: Δ halves below the tolerance."""
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(30, 2)), rng.normal(size=30)

    def trial(theta: np.ndarray) -> TrialOutcome:
        r = A @ theta - b
        return TrialOutcome(theta.copy(), CostParts(float(r @ r), 0.0), r)

    learner = TrustRegionLearner(np.array([3.0, -2.0]), tolerance=1e-3)
    history = learn(learner, trial, 100)
    assert 4 < len(history.outcomes) < 100 and learner.stop_reason == ""
    said = re.fullmatch(r"converged: its trust region shrank to Δ = (\S+) < tolerance 0\.001",
                        history.stopped)  # fmt: skip
    assert said is not None, history.stopped
    assert float(said.group(1)) == float(f"{learner.radius:.2g}") and learner.radius < 1e-3
    spent = learn(TrustRegionLearner(np.array([3.0, -2.0]), tolerance=1e-3), trial, 4)
    assert len(spent.outcomes) == 4 and spent.stopped == ""  # the budget, not convergence


def test_trust_region_failed_trial_shrinks_region_and_stays_out_of_the_model() -> None:
    calls = []

    def trial(theta: np.ndarray) -> TrialOutcome:
        calls.append(theta.copy())
        if len(calls) == 5:  # the first model step fails
            return TrialOutcome(theta.copy(), None)
        return quadratic_trial(theta, centre=2.0)

    learner = TrustRegionLearner(np.array([0.0, 0.0]), radius=0.5)
    learn(learner, trial, 4)  # θ₀, two probes, the Gauss–Newton step
    assert learner.stage == "model"
    incumbent, points = learner.current, len(learner.points)
    learn(learner, trial, 1)
    assert not learner.history[-1].feasible
    assert len(learner.points) == points and learner.current is incumbent
    assert learner.radius == pytest.approx(0.25 * np.linalg.norm(calls[4] - incumbent.theta))


def test_trust_region_model_recovers_a_quadratic_exactly() -> None:
    """Six trials of a quadratic V determine g and H; the model reproduces them."""
    A = np.array([[3.0, 1.0], [1.0, 2.0]])
    centre = np.array([0.4, -0.2])

    def trial(theta: np.ndarray) -> TrialOutcome:
        d = theta - centre
        residual = np.concatenate([np.linalg.cholesky(A).T @ d, [1.0]])
        return TrialOutcome(theta.copy(), CostParts(float(residual @ residual), 0.0), residual)

    learner = TrustRegionLearner(np.array([0.0, 0.0]), prior_weight=0.0)
    learner.tell([trial(np.zeros(2))])
    learner.tell([trial(np.array(t)) for t in ([0.1, 0.0], [0.0, 0.1])])  # the probes
    for t in ([0.2, 0.1], [-0.1, 0.2], [0.15, -0.1], [0.05, 0.05]):
        learner.points.append(trial(np.array(t)))
    g, H = fitted_quadratic(learner)
    x = learner.current.theta
    assert np.allclose(H, 2 * A, atol=1e-9)
    assert np.allclose(g, 2 * A @ (x - centre), atol=1e-9)


@pytest.mark.parametrize("theta0", [[0.0, 0.0], [5.0, 3.0]])
def test_trust_region_lowers_v_on_the_paper_case_and_never_accepts_worse(theta0) -> None:
    """Scenario 1 (K_s = 100) on the ideal plant: accepted V falls monotonically."""
    impedance = TargetImpedance.create(0.1, 0.5, 0.6, 2)
    field = DivergentField([-0.1, 0.25], 0.3, 100.0)
    reference = Bezier([0, 0], [0, 0.5], 2, 4.0)
    task = PointToPoint([0, 0], [0, 0.5], 4.0)
    cost = Cost(1.0, 1.0)

    def trial(theta: np.ndarray) -> TrialOutcome:
        rollout = simulate_ideal(
            impedance, field, reference.at(theta), 4.0, np.zeros(2), task=task, substeps=1
        )
        return TrialOutcome(theta.copy(), rollout.cost(cost), residual_vector(rollout, cost))

    learner = TrustRegionLearner(np.array(theta0))
    incumbents = []

    def trial_and_incumbent(theta: np.ndarray) -> TrialOutcome:
        if learner.current is not None:
            incumbents.append(learner.current.value)
        return trial(theta)

    history = learn(learner, trial_and_incumbent, 10)
    kept = history.best_so_far
    assert len(incumbents) >= 5 and np.all(np.diff(incumbents) <= 0)  # accepted V never rises
    assert kept[-1] < 0.5 * history.values[0] or kept[-1] < 0.42
    assert learner.current is not None and learner.current.value == kept[-1]


def test_residual_vector_squares_to_v() -> None:
    impedance = TargetImpedance.create(0.1, 0.5, 0.6, 2)
    rollout = simulate_ideal(
        impedance,
        DivergentField([-0.1, 0.25], 0.3, 100.0),
        Bezier([0, 0], [0, 0.5], 2, 4.0).at(np.array([0.3, 0.2])),
        4.0,
        np.zeros(2),
        task=PointToPoint([0, 0], [0, 0.5], 4.0),
        substeps=1,
    )
    cost = Cost(Q=np.array([[2.0, 0.3], [0.3, 1.0]]), R=0.5)
    r = residual_vector(rollout, cost)
    assert r @ r == pytest.approx(rollout.cost(cost).total, rel=1e-12)


def test_trust_region_refresh_remeasures_a_stale_incumbent() -> None:
    """A plant whose V drifts up after the first trial: a refresh re-runs the current θ."""
    count = []

    def drifting(theta: np.ndarray) -> TrialOutcome:
        count.append(1)
        offset = 0.0 if len(count) == 1 else 5.0  # the first trial was lucky
        return quadratic_trial(theta, floor=1.0 + offset)

    learner = TrustRegionLearner(np.array([0.0, 0.0]), radius=0.01, refresh=True)
    history = learn(learner, drifting, 12)
    thetas = history.thetas
    repeats = [i for i in range(1, len(thetas)) if np.array_equal(thetas[i], learner.theta0)]
    assert repeats  # θ₀ was run again once the steps kept failing against the lucky V
    assert learner.current.value > 5.0  # the incumbent's V is today's, not the lucky one


def test_trust_region_finds_the_curved_valley_optimum_of_scenario_2_in_ten_trials() -> None:
    """Q = 100, R = 1 from θ₀ = [5, 3], ideal plant: within 1 % of a grid search in 10 trials.

    The field bends V into a long curved valley, which a quadratic model of V
    cannot follow; the predicted trials can. The grid is two-level (0.1 over
    [−1, 1]², then 0.0125 around its best), on the plant the trials run on.
    """
    scenario = Scenario.load("paper-s2-q100-r1").with_overrides(**{"learning.plant": "ideal"})
    setup = build(scenario)

    def grid_values(thetas: np.ndarray) -> np.ndarray:
        return predicted_costs(
            setup.impedance,
            setup.environment,
            lambda t: setup.reference.sample(t, thetas),
            setup.task.sample,
            setup.cost,
            setup.task.duration,
            len(thetas),
            dt=1e-3,
        )

    axis = np.linspace(-1.0, 1.0, 21)
    coarse = np.array(np.meshgrid(axis, axis, indexing="ij")).reshape(2, -1).T
    centre = coarse[np.argmin(grid_values(coarse))]
    fine_axis = np.linspace(-0.1, 0.1, 17)
    fine = centre + np.array(np.meshgrid(fine_axis, fine_axis, indexing="ij")).reshape(2, -1).T
    grid_best = float(grid_values(fine).min())

    learner = make_learner(setup)
    assert learner.predict is not None
    incumbents: list[float] = []
    tell = learner.tell

    def tell_and_record(outcomes: list[TrialOutcome]) -> None:
        tell(outcomes)
        incumbents.append(learner.current.value)

    learner.tell = tell_and_record  # type: ignore[method-assign]
    history = learn(learner, TrialRunner(setup, "ideal"), 10)
    assert len(history.outcomes) == 10
    assert history.best_so_far[-1] <= 1.01 * grid_best
    assert np.all(np.diff(incumbents) <= 0.0)  # the accepted V never rises
    assert history.values[0] > 100 * grid_best  # and it did start far away


def test_predicting_learner_without_recorded_trials_takes_the_quadratic_step() -> None:
    """Outcomes without a rollout give nothing to learn an environment from."""

    def never(thetas: np.ndarray, environment: object) -> np.ndarray:
        raise AssertionError("no prediction without recorded trials")

    learner = TrustRegionLearner(np.array([0.0, 0.0]), predict=never)
    history = learn(learner, quadratic_trial, 8)
    assert history.best_so_far[-1] < 1.0 + 1e-6  # V* = 1 at θ = [2, 2]


def test_a_learner_whose_force_sensor_measured_nothing_probes_instead() -> None:
    """Trials that recorded no finite force leave no environment to learn: differences instead.

    The run goes on without an error; after θ₀ and the free-space step, the
    two finite-difference probes run (θ moved by 1 % in one coordinate each).
    """
    setup = build(Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"}))
    runner = TrialRunner(setup, "ideal")

    def blind(theta: np.ndarray) -> TrialOutcome:
        outcome = runner(theta)
        assert outcome.rollout is not None
        outcome.rollout.f_measured[:] = np.nan  # after V was measured: the sensor log is lost
        return outcome

    history = learn(make_learner(setup), blind, 6)
    thetas = np.array([o.theta for o in history.outcomes])
    assert len(thetas) == 6
    steps = thetas[2:4] - thetas[1]
    assert np.allclose(steps, np.diag(1e-2 * np.maximum(1.0, np.abs(thetas[1]))))
    assert history.best_so_far[-1] < history.values[1]


def test_trust_region_gauss_newton_leaves_unfelt_coordinates_and_caps_the_rest() -> None:
    """Past θ (a learned impedance): no step where ρ does not change, at most Δ where it does.

    ρ(z) = [θ₁ − 1, θ₂ − 2, 10 (η₁ − 3), 10⁻¹⁴ η₂]: the free-space GN step
    reaches θ = [1, 2] exactly (θ is never capped), moves η₁ by Δ towards 3,
    and leaves η₂, whose column is rounding, at 0 (the least-squares step
    would be 10⁻¹⁴ / 10⁻²⁸).
    """

    def rho(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        return np.column_stack([z[:, 0] - 1, z[:, 1] - 2, 10 * (z[:, 2] - 3), 1e-14 * z[:, 3]])

    learner = TrustRegionLearner(np.zeros(4), free_space=rho, affine=2, bound=2.0)
    start = learner.propose()[0]
    residual = rho(start)[0]
    learner.tell([TrialOutcome(start, CostParts(float(residual @ residual), 0.0), residual)])
    step = learner.propose()[0]
    assert np.allclose(step[:2], [1.0, 2.0])
    assert step[2] == pytest.approx(learner.radius) and step[3] == 0.0

    def rho3(z: np.ndarray) -> np.ndarray:  # the same without η₂
        return rho(np.pad(np.atleast_2d(z), ((0, 0), (0, 1))))[:, :3]

    far = TrustRegionLearner(np.zeros(3), free_space=rho3, affine=2, bound=0.1, radius=5.0)
    first = far.propose()[0]
    r = rho3(first)[0]
    far.tell([TrialOutcome(first, CostParts(float(r @ r), 0.0), r)])
    assert far.propose()[0][2] == pytest.approx(0.1)  # the bound holds where Δ would not


def test_after_one_trial_past_a_stiff_ball_the_learner_backs_off_to_near_the_optimum() -> None:
    """The generic scenario of a planar arm on the ideal plant: the ball is 10× stiffer than
    the target, so the first trial barely dents it, and its path alone does not show which
    way the force grows. The environment learned from it must still rank the two bends as
    the true ball does (backing off one ball depth lowers V, pressing in raises it), and the
    learner's second trial must back off: within 3 trials its best V lies within 5 % of the
    best of a scan of the true ideal plant along the bend (it pressed in, 7.9 → 19.1)."""
    data = generic_scenario("two_link_planar", gravity=(0.0, -9.81, 0.0), trials=3)
    setup = build(Scenario.from_dict(data).with_overrides(**{"learning.plant": "ideal"}))
    centre = np.array(data["environment"]["center"])
    forward = np.sign(centre) * (np.abs(data["task_trajectory"]["end"]) < 1e-12)  # ±x or ±y
    depth = data["environment"]["radius"] - float(np.abs(centre) @ np.abs(forward))
    learner = make_learner(setup)
    history = learn(learner, TrialRunner(setup, "ideal"), 3)

    predict = predicted_costs_of(setup)
    bends = np.outer([-1.0, 0.0, 1.0], depth * forward)  # back off, none, press in
    true = predict(bends, setup.environment)
    learned = predict(bends, LearnedEnvironment.from_rollouts([learner.history[0].rollout]))
    assert true[0] < true[1] < true[2] and learned[0] < learned[1] < learned[2], (true, learned)

    scan = predict(np.outer(np.linspace(-4.0, 1.0, 11), depth * forward), setup.environment)
    assert scan.min() < 0.5 * history.values[0]  # the optimum is far below θ₀
    assert history.values[1] < history.values[0]
    assert history.best_so_far[-1] < 1.05 * scan.min(), (history.values, scan.min())
