"""The learner's model of the environment and the trials it predicts (learning.surrogate)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.cost import Cost
from ilc_pin.environments import Environment
from ilc_pin.errors import IlcPinError
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import ideal_rollout, predicted_costs_of
from ilc_pin.learning.prediction import predicted_costs
from ilc_pin.learning.surrogate import LearnedEnvironment
from ilc_pin.trajectory import Bezier, PointToPoint


class Repeller(Environment):
    """``f = k p`` beyond ``|p| > 1``: a force that grows without bound."""

    dim = 2

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        return np.where(np.linalg.norm(p, axis=-1, keepdims=True) > 1.0, 1e4 * p, 0.0)


class Spring(Environment):
    """``f = −K p``: a linear environment, so the ideal plant is an LTI system."""

    def __init__(self, K: np.ndarray):
        self.K = np.asarray(K, dtype=float)
        self.dim = self.K.shape[0]

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        return -p @ self.K.T


@pytest.mark.parametrize("dim", [2, 3])
def test_an_affine_field_is_reproduced_exactly_and_past_the_samples_held(dim: int) -> None:
    """With no slope ridge, the local fits are exact for f = A p + b among the samples.

    Past them each component is the affine value held to the sign of that
    component over the neighbours (between their extremes where they have
    both): no force of a sign the samples did not show, none where they show 0.
    """
    rng = np.random.default_rng(dim)
    A, b = rng.normal(size=(dim, dim)) * 50, rng.normal(size=dim)
    p = rng.uniform(-0.5, 0.5, size=(3000, dim))  # samples that span every direction locally
    model = LearnedEnvironment(p, p @ A.T + b, ridge=0.0)
    among = rng.uniform(-0.4, 0.4, size=(500, dim))
    assert np.allclose(model.force(among, 0 * among, 0.0), among @ A.T + b, atol=1e-8)

    past = rng.uniform(0.6, 3.0, size=(500, dim)) * rng.choice([-1.0, 1.0], size=(500, dim))
    near = (p @ A.T + b)[model.tree.query(past, k=model.neighbours)[1]]  # (Q, k, d)
    smallest, largest = near.min(1), near.max(1)
    mixed = (smallest < 0) & (largest > 0)
    low = np.where(mixed, smallest, np.where(smallest >= 0, 0.0, -np.inf))
    high = np.where(mixed, largest, np.where(largest <= 0, 0.0, np.inf))
    affine = past @ A.T + b
    held = model.force(past, 0 * past, 0.0)
    assert np.allclose(held, np.clip(affine, low, high), atol=1e-8)
    assert np.any(np.abs(held - affine) > 1e-3)  # the hold did act out there
    same_sign = np.where(smallest >= 0, affine > 0, affine < 0)
    grows = ~mixed & same_sign & (np.abs(affine) > np.abs(near).max(1))
    assert np.allclose(held[grows], affine[grows])  # past the extremes, with the samples' sign
    assert grows.mean() > 0.5


def test_the_divergent_field_is_learned_where_the_trials_went() -> None:
    """Paper field (K_s = 100): the model matches the true force along fresh trials nearby."""
    setup = build(Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"}))
    seen = [
        ideal_rollout(setup, setup.environment, np.array(theta), 1e-3)
        for theta in ([0.0, 0.0], [0.2, 0.1], [0.4, 0.3], [0.1, 0.5])
    ]
    model = LearnedEnvironment.from_rollouts(seen)
    fresh = ideal_rollout(setup, setup.environment, np.array([0.25, 0.2]), 1e-3)
    error = model.force(fresh.x, fresh.xdot, 0.0) - fresh.f_ext
    peak = np.max(np.abs(fresh.f_ext))
    assert peak > 1.0  # the trial does go through the field
    assert np.sqrt(np.mean(error**2)) < 0.05 * peak
    assert np.max(np.abs(error)) < 0.25 * peak


@pytest.fixture(scope="module")
def boundary_riders():
    """Five trials of the paper's learner at K_s = 100, the last ones along the field's edge."""
    setup = build(Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"}))
    thetas = [[5.0, 3.0], [-0.017, 0.311], [-0.017, 0.577], [0.196, 0.239], [0.329, 0.336]]
    seen = [ideal_rollout(setup, setup.environment, np.array(t), 1e-3) for t in thetas]
    return setup, seen, LearnedEnvironment.from_rollouts(seen)


def test_past_the_edge_of_the_field_the_model_pulls_nowhere(boundary_riders) -> None:
    """The field pushes outwards inside its disc and is 0 past it; the model never pulls in.

    Probed on the radial lines through the samples the trials left near the
    edge, from 2 cm inside to 3 cm outside: outside, the learned force pulls
    inwards by less than 1 mN (an affine fit across the edge carried the inner
    slope on into a pull of 0.3 N) and pushes by no more than the largest
    force measured; inside, it pushes outwards like the field.
    """
    setup, _, model = boundary_riders
    field = setup.environment
    offsets = model.p - field.center
    r = np.linalg.norm(offsets, axis=1)
    edge = offsets[np.abs(r - field.radius) < 2e-3]
    assert len(edge) > 20  # the trials did ride the edge
    directions = edge / np.linalg.norm(edge, axis=1, keepdims=True)
    radii = np.linspace(field.radius - 0.02, field.radius + 0.03, 26)
    points = field.center + radii[None, :, None] * directions[:, None, :]  # (lines, radii, 2)
    outward = np.einsum("lrd,ld->lr", model.force(points, 0 * points, 0.0), directions)
    outside = radii > field.radius + 1e-3
    assert np.all(outward[:, outside] > -1e-3)
    assert np.all(outward[:, outside] <= np.abs(model.f).max() * np.sqrt(2))
    assert np.all(outward[:, radii < field.radius - 1e-3] > 0.0)


def test_near_the_optimum_the_predicted_best_is_the_true_best(boundary_riders) -> None:
    """On a 7 × 7 grid of ±0.12 around the last trial, the predictions rank θ as the trials do.

    This is where a learner's next steps go: within 3 % of the grid's true
    best V everywhere, and the θ predicted best is, on the true field, within
    0.3 % of the true best.
    """
    setup, _, model = boundary_riders
    predict = predicted_costs_of(setup)
    steps = np.linspace(-0.12, 0.12, 7)
    grid = np.array([[0.329 + a, 0.336 + b] for a in steps for b in steps])
    true = predict(grid, setup.environment)  # the ideal plant itself, in NumPy
    predicted = predict(grid, model)
    best = true.min()
    assert np.max(np.abs(predicted - true)) < 0.03 * best
    assert true[np.argmin(predicted)] < 1.003 * best


def test_from_rollouts_drops_sensor_faults_and_keeps_the_position_part() -> None:
    """Non-finite measured forces are left out; a 6D pose task is modelled on its 3 positions."""
    t = np.arange(0.0, 4.0, 1e-3)  # a trial's length, at a trial's speed
    x = np.zeros((len(t), 6))
    x[:, 0], x[:, 1], x[:, 2] = 0.25 * t, 0.25 * np.sin(t), 0.025 * t**2
    x[:, 3:] = 0.3  # orientation: not a position, must not enter the model
    f = np.zeros((len(t), 6))
    f[:, :3] = -20.0 * x[:, :3]
    f[::7, 1] = np.nan  # a faulty sensor

    class Record:  # the four fields from_rollouts reads from a Rollout
        pass

    record = Record()
    record.t, record.x, record.f_measured = t, x, f
    model = LearnedEnvironment.from_rollouts([record])  # type: ignore[list-item]
    assert model.dim == 3
    queries = x[5:-5:50]
    # along a path the samples span one direction: the ridge keeps the fit flat across it
    assert np.allclose(model.force(queries, queries, 0.0)[:, :3], -20.0 * queries[:, :3], atol=0.02)
    assert np.all(model.force(queries, queries, 0.0)[:, 3:] == 0.0)


def test_bad_samples_are_refused() -> None:
    with pytest.raises(IlcPinError, match="one shape"):
        LearnedEnvironment(np.zeros((20, 2)), np.zeros((20, 3)))
    with pytest.raises(IlcPinError, match="d ≤ 3"):
        LearnedEnvironment(np.zeros((20, 4)), np.zeros((20, 4)))
    with pytest.raises(IlcPinError, match="fewer than"):
        LearnedEnvironment(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(IlcPinError, match="at least one trial"):
        LearnedEnvironment.from_rollouts([])


def test_predicted_costs_match_an_independent_integration_of_the_lti_plant() -> None:
    """Eq. (6) with f = −K x is linear: scipy's adaptive integrator gives the same V."""
    impedance = TargetImpedance.create(0.1, 0.5, 0.6, 2)
    K = np.array([[40.0, 5.0], [5.0, 20.0]])
    reference = Bezier([0, 0], [0, 0.5], 2, 4.0)
    task = PointToPoint([0, 0], [0, 0.5], 4.0)
    cost = Cost(10.0, 0.5)
    thetas = np.array([[0.3, 0.2], [-0.4, 0.9], [1.0, -0.5]])
    predicted = predicted_costs(
        impedance,
        Spring(K),
        lambda t: reference.sample(t, thetas),
        task.sample,
        cost,
        4.0,
        3,
        dt=1e-3,
    )
    M, C, G = impedance.M_D, impedance.C_D, impedance.G_D
    t = np.linspace(0.0, 4.0, 4001)
    for theta, value in zip(thetas, predicted, strict=True):

        def rhs(time: float, y: np.ndarray, theta: np.ndarray = theta) -> np.ndarray:
            x, v = y[:2], y[2:]
            x_r = reference.sample(np.array([time]), theta)[0]
            return np.concatenate([v, np.linalg.solve(M, -K @ x - C @ v - G @ (x - x_r))])

        y = solve_ivp(rhs, (0.0, 4.0), np.zeros(4), t_eval=t, rtol=1e-11, atol=1e-13).y.T
        e, f = y[:, :2] - task.sample(t), -y[:, :2] @ K.T
        Q, R = cost.matrices(2)
        expected = np.trapezoid(
            np.einsum("ki,ij,kj->k", e, Q, e) + np.einsum("ki,ij,kj->k", f, R, f), t
        )
        assert value == pytest.approx(expected, rel=1e-7)


def test_a_diverging_prediction_is_infinite_and_leaves_the_others_alone() -> None:
    """A field that repels without bound blows one trial up; the rest are as if run alone."""
    impedance = TargetImpedance.create(0.1, 0.5, 0.6, 2)
    field = Repeller()  # reached only by the trial with θ far out
    reference = Bezier([0, 0], [0, 0.5], 2, 4.0)
    task = PointToPoint([0, 0], [0, 0.5], 4.0)
    cost = Cost(1.0, 1.0)
    thetas = np.array([[0.2, 0.1], [0.0, 40.0], [0.3, -0.2]])

    def run(batch: np.ndarray) -> np.ndarray:
        return predicted_costs(
            impedance,
            field,
            lambda t: reference.sample(t, batch),
            task.sample,
            cost,
            4.0,
            len(batch),
            dt=4e-3,
        )

    together = run(thetas)
    assert together[1] == np.inf
    assert together[0] == pytest.approx(run(thetas[:1])[0], rel=1e-12)
    assert together[2] == pytest.approx(run(thetas[2:])[0], rel=1e-12)
    assert np.all(np.isfinite(together[[0, 2]]))


def test_the_scenario_prediction_with_the_true_field_is_the_ideal_trial() -> None:
    """predicted_costs_of(setup) with the true environment gives the ideal plant's V."""
    setup = build(Scenario.load("paper-s2-q100-r1").with_overrides(**{"learning.plant": "ideal"}))
    thetas = np.array([[-0.25, 0.85], [0.1, 0.4]])
    predicted = predicted_costs_of(setup)(thetas, setup.environment)
    trials = [
        ideal_rollout(setup, setup.environment, theta, 1e-3).cost(setup.cost).total
        for theta in thetas
    ]
    # the prediction samples every 4 ms, the trial every 1 ms: the same V to the sampling error
    assert np.allclose(predicted, trials, rtol=2e-3)
