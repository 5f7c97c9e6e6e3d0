"""Learning the target impedance together with the reference (``[learning] impedance``).

The coordinates are checked against the impedance they stand for, the
learner's models (free-space residuals, predicted trials) against ideal
trials integrated separately, and the learning against the reference-only
learner with the same budget.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.environments import NoEnvironment
from ilc_pin.errors import ConfigError
from ilc_pin.experiment.feasibility import trial_screen
from ilc_pin.experiment.impedance_search import FACTOR_RANGE, ImpedanceSearch
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import IDEAL_PERIOD, build
from ilc_pin.experiment.trials import (
    free_space_residuals,
    ideal_rollout,
    predicted_costs_of,
)
from ilc_pin.learning.outcome import residual_vector
from ilc_pin.learning.prediction import prediction_period
from ilc_pin.sim.metrics import impedance_residual

JOINT = {"learning.impedance": ["G_D", "C_D"]}


def _setup(case: str = "paper-s1-ks10", plant: str = "ideal", **more):
    return build(Scenario.load(case).with_overrides(**{"learning.plant": plant, **JOINT, **more}))


def test_the_coordinates_are_log_factors_on_the_roots_or_the_parameters() -> None:
    base = TargetImpedance.create(M_D=0.1, C_D=0.5, G_D=0.6, dim=2)  # Ξ = 3, Ω = 2
    search = ImpedanceSearch(base, ("G_D", "C_D"), False, "larger", 4)
    assert search.coordinates == ("Ξ", "Ω") and search.size == 2
    same = search.impedance(np.zeros(2))
    assert np.allclose(same.G_D, base.G_D) and np.allclose(same.C_D, base.C_D)
    scaled = search.impedance(np.log([2.0, 1.5]))  # Ξ = 6, Ω = 3: C' = 9, G' = 18
    assert np.allclose(scaled.C_D, 0.9 * np.eye(2)) and np.allclose(scaled.G_D, 1.8 * np.eye(2))
    assert np.allclose(scaled.M_D, base.M_D)  # not learned
    assert np.allclose(np.sort(np.diag(scaled.Xi + 0 * scaled.Omega)), [6.0, 6.0])
    described = search.describe(np.log([2.0, 1.5]))
    assert set(described) == {"G_D", "C_D"} and np.allclose(described["G_D"], [1.8, 1.8])
    theta, eta = search.split(search.start(np.array([1.0, 2.0, 3.0, 4.0])))
    assert theta.tolist() == [1.0, 2.0, 3.0, 4.0] and eta.tolist() == [0.0, 0.0]
    damping = TargetImpedance.create(M_D=0.1, C_D=[0.5, 0.7], G_D=0.6, dim=2)
    alone = ImpedanceSearch(damping, ("C_D",), False, "larger", 4)
    assert np.allclose(np.diag(alone.impedance(np.log([1.5])).C_D), [0.75, 1.05])
    per_axis = ImpedanceSearch(base, ("G_D",), True, "larger", 4)
    assert per_axis.size == 2
    assert np.allclose(np.diag(per_axis.impedance(np.log([0.5, 0.9])).G_D), [0.3, 0.54])


def test_impedances_that_cannot_be_run_are_refused_with_the_reason() -> None:
    base = TargetImpedance.create(M_D=0.1, C_D=0.5, G_D=0.6, dim=2)  # roots 3 and 2
    stiffness = ImpedanceSearch(base, ("G_D",), False, "larger", 4)
    assert stiffness.problem(np.zeros(1)) == ""
    # G' = 6·1.1 = 6.6 > C'²/4 = 6.25: Ξ and Ω would be complex
    assert "cannot be realised" in stiffness.problem(np.log([1.1]))
    both = ImpedanceSearch(base, ("G_D", "C_D"), False, "larger", 4)
    assert "beyond the range" in both.problem(np.log([1.01 * FACTOR_RANGE, 1.0]))
    # on the roots every η in range is realisable, critically damped ones included
    etas = np.random.default_rng(0).uniform(-np.log(FACTOR_RANGE), np.log(FACTOR_RANGE), (50, 2))
    assert all(both.problem(eta) == "" for eta in etas)
    critical = both.impedance(np.log([2.0 / 3.0, 1.0]))  # Ξ = Ω = 2
    assert np.allclose(critical.C_prime**2, 4 * critical.G_prime)
    coupled = TargetImpedance.create(M_D=0.1, C_D=[[0.5, 0.1], [0.1, 0.5]], G_D=0.3, dim=2)
    with pytest.raises(ConfigError, match="needs a diagonal C_D"):
        ImpedanceSearch(coupled, ("C_D",), True, "larger", 4)


@pytest.mark.parametrize(
    ("learning", "message"),
    [
        ({"learning.impedance": ["G_d"]}, "did you mean 'G_D'"),
        ({"learning.impedance": ["G_D", "G_D"]}, "names a parameter twice"),
        ({**JOINT, "learning.learner": "paper"}, "trust-region learner only"),
    ],
)
def test_bad_impedance_keys_are_one_line(learning: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Scenario.load("paper-s1-ks10").with_overrides(**learning)


def test_the_free_space_model_of_a_candidate_is_its_ideal_trial() -> None:
    setup = _setup()
    alone = build(Scenario.load("paper-s1-ks10").with_overrides(**{"learning.plant": "ideal"}))
    theta = np.array([0.3, 0.4])
    z = np.concatenate([theta, np.log([0.5, 0.7])])
    rho = free_space_residuals(setup)(np.vstack([setup.search.start(theta), z]))
    assert np.allclose(rho[0], free_space_residuals(alone)(theta), rtol=1e-12, atol=1e-15)
    _, impedance = setup.trial_of(z)
    trial = ideal_rollout(setup, NoEnvironment(2), theta, dt=IDEAL_PERIOD, impedance=impedance)
    expected = residual_vector(trial, setup.cost)
    assert np.allclose(rho[1], expected, rtol=1e-9, atol=1e-12)
    assert not np.allclose(rho[1], rho[0])  # the impedance changed the free-space path


def test_predicted_trials_use_the_candidate_impedance() -> None:
    setup = _setup()
    theta = np.array([0.3, 0.4])
    zs = np.vstack([np.concatenate([theta, np.log(f)]) for f in ([1.0, 1.0], [0.5, 0.7])])
    zs = np.vstack([zs, np.concatenate([theta, np.log([20.0, 1.0])])])  # out of range
    predicted = predicted_costs_of(setup)(zs, NoEnvironment(2))
    for z, value in zip(zs[:2], predicted[:2], strict=True):
        _, impedance = setup.trial_of(z)
        dt = prediction_period(impedance, NoEnvironment(2))
        trial = ideal_rollout(setup, NoEnvironment(2), theta, dt, impedance)
        assert value == pytest.approx(trial.cost(setup.cost).total, rel=1e-9)
    assert predicted[0] != pytest.approx(predicted[1], rel=1e-3)
    assert predicted[2] == np.inf


def test_the_screen_refuses_an_impedance_before_its_trial() -> None:
    setup = _setup(plant="arm")
    screen = trial_screen(setup, "arm")
    theta = setup.neutral_theta()
    assert screen(setup.search.start(theta)) == ""
    assert "beyond the range" in screen(np.concatenate([theta, np.log([20.0, 1.0])]))
    slow = _setup(plant="arm", **{"controller.rate": 10.0})  # Ξ dt = 0.3 for the scenario's
    fast = np.concatenate([theta, np.log([9.9, 9.9])])  # Ξ = 29.7 /s: Ξ dt = 2.97 > 2
    for plant in ("arm", "ideal"):
        screen = trial_screen(slow, plant)
        assert screen(slow.search.start(theta)) == ""
        assert "at 10 Hz" in screen(fast) and "2.97" in screen(fast)


def test_learning_the_impedance_lowers_v_below_the_reference_alone(tmp_path: Path) -> None:
    trials = {"learning.plant": "ideal", "learning.trials": 20}
    alone = run(Scenario.load("paper-s1-ks10").with_overrides(**trials), tmp_path / "a", workers=1)
    joint = run(
        Scenario.load("paper-s1-ks10").with_overrides(**trials, **JOINT), tmp_path / "j", workers=1
    )
    best = joint.summary["best"]
    assert best["V"] < 0.97 * alone.summary["best"]["V"]  # 5.6 % lower when measured
    found = joint.summary["trials"][best["trial"] - 1]["impedance"]
    assert found["G_D"][0] < 0.6 and found["C_D"][0] < 0.5  # softer, in a divergent field
    xi, omega = np.array([3.0, 2.0]) * np.exp(best["theta"][2:])  # the factors on Ξ and Ω
    assert np.allclose([0.1 * xi * omega, 0.1 * (xi + omega)], [found["G_D"][0], found["C_D"][0]])


def test_the_arm_obeys_each_trials_learned_impedance(tmp_path: Path) -> None:
    scenario = Scenario.load("paper-s1-ks10").with_overrides(**{"learning.trials": 2}, **JOINT)
    result = run(scenario, tmp_path / "arm", workers=1)
    second = result.rollouts[1]  # the free-space Gauss–Newton step moved the impedance
    _, learned = result.setup.trial_of(np.array(second.meta["theta"]))
    assert not np.allclose(learned.G_D, result.setup.impedance.G_D)
    own = np.sqrt(np.mean(impedance_residual(second, learned) ** 2))
    scenario_s = np.sqrt(np.mean(impedance_residual(second, result.setup.impedance) ** 2))
    assert own < 0.5 * scenario_s  # it obeyed the learned impedance, not the scenario's


def test_per_axis_learning_gives_each_axis_its_own_impedance(tmp_path: Path) -> None:
    scenario = Scenario.load("paper-s1-ks10").with_overrides(
        **{"learning.plant": "ideal", "learning.trials": 6, "learning.impedance_per_axis": True},
        **JOINT,
    )
    result = run(scenario, tmp_path / "axes", workers=1)
    search = result.setup.search
    assert search.size == 4 and search.coordinates == ("Ξ", "Ω")
    rows = result.summary["trials"]
    assert all(len(row["theta"]) == 2 + 4 for row in rows)
    moved = [row["impedance"] for row in rows if row["impedance"]["G_D"][0] != 0.6]
    assert moved and any(m["G_D"][0] != m["G_D"][1] for m in moved)  # the axes part ways
    for row in rows:  # the stored values are those of the row's own coordinates
        assert np.allclose(
            search.describe(np.array(row["theta"][2:]))["C_D"], row["impedance"]["C_D"]
        )
