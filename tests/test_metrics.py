"""Trial metrics: the start burst, the impedance residual, the estimate error, the Lyapunov terms.

Each is checked against a second, independent computation: the residual
against ``M_D (ε̇ + Ω ε)`` (eq. 19) from the controller's own ε, the burst
against the environment's force at the start point, the Lyapunov term
against Pinocchio's kinetic energy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ilc_pin.experiment.results import load_results, trial_path
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import IDEAL_PERIOD, build
from ilc_pin.experiment.trials import ideal_rollout
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.lyapunov import lyapunov_terms
from ilc_pin.sim.metrics import impedance_residual, start_burst_end, trial_metrics
from ilc_pin.sim.rollout import Rollout

THETA = np.array([0.6, 0.4])


@pytest.fixture(scope="module")
def case():
    """Scenario 1 with K_s = 500: a start burst, saturation and an adapting estimate."""
    setup = build(Scenario.load("paper-s1-ks500"))
    controller = setup.controller()
    rollout = simulate(
        setup.true_arm,
        controller,
        setup.environment,
        setup.reference.at(THETA),
        setup.task.duration,
        setup.q0,
        task=setup.task,
        friction=setup.friction,
        record_lyapunov=False,
    )
    psi_true = controller.reg.base.project(setup.true_arm.inertial_parameters())
    return setup, controller, rollout, psi_true


def test_the_impedance_residual_is_eq_19_of_the_controllers_own_error(case) -> None:
    setup, _, rollout, _ = case
    imp = setup.impedance
    residual = impedance_residual(rollout, imp)
    eps_dot = np.gradient(rollout.eps, rollout.t, axis=0)
    second = (eps_dot + rollout.eps @ imp.Omega.T) @ imp.M_D.T  # M_D (ε̇ + Ω ε)
    scale = np.abs(residual).max()
    assert scale > 1.0  # saturation at K_s = 500 keeps the arm off its target impedance
    gap = np.linalg.norm(residual - second, axis=1)
    assert np.median(gap) < 1e-4 * scale  # the same quantity two ways, up to differencing
    assert np.quantile(gap, 0.99) < 0.05 * scale  # apart only at the torque's jumps


def test_the_ideal_plant_obeys_its_target_impedance(case) -> None:
    setup, _, _, _ = case
    rollout = ideal_rollout(setup, setup.environment, THETA, dt=IDEAL_PERIOD)
    metrics = trial_metrics(rollout, setup.impedance)
    assert metrics["impedance_rms"] < 1e-3 * metrics["start_force"]
    assert metrics["estimate_error"] is None and metrics["saturated_samples"] == 0


def test_the_start_burst_is_the_fields_force_at_the_start_point(case) -> None:
    setup, _, rollout, _ = case
    metrics = trial_metrics(rollout, setup.impedance)
    at_start = setup.environment.force(np.zeros(2), np.zeros(2), 0.0)
    assert metrics["start_force"] == pytest.approx(np.linalg.norm(at_start), rel=1e-9)
    assert metrics["start_force"] > 10.0  # K_s = 500, 0.27 m inside a 0.3 m field
    force = np.linalg.norm(rollout.f_ext, axis=1)
    left = start_burst_end(force)  # it leaves the field and never comes back
    assert 0 < left < len(force) and force[left] <= 1e-3 * force[0] < force[left - 1]
    assert metrics["peak_force"] == 0.0
    back = ideal_rollout(setup, setup.environment, np.array([0.0, 0.3]), dt=IDEAL_PERIOD)
    force = np.linalg.norm(back.f_ext, axis=1)  # a reference that brushes the field again
    burst = start_burst_end(force)
    assert 0 < burst < len(force)
    assert np.all(np.diff(force[:burst]) <= 1e-3 * force[0])  # the force only falls in it
    assert force[burst] > force[burst - 1] or force[burst] <= 1e-3 * force[0]  # rises or vanished
    peak = trial_metrics(back, setup.impedance)["peak_force"]
    assert peak == pytest.approx(force[burst:].max())
    assert 0.0 < peak < force[0]


def test_start_bursts_of_made_up_forces() -> None:
    assert start_burst_end(np.array([0.0, 1.0, 2.0])) == 0  # no force at the start: no burst
    assert start_burst_end(np.array([3.0, 2.0, 1.0])) == 3  # only falling: all of it
    assert start_burst_end(np.array([3.0, 2.0, 1.0, 1.5, 4.0])) == 3  # ends where it rises
    assert start_burst_end(np.array([3.0, 3.001, 2.0, 2.5])) == 3  # a rise from rest, then a fall
    assert start_burst_end(np.array([3.0, 2.0, 0.0, 0.0, 1.0])) == 2  # it vanished
    assert start_burst_end(np.array([3.0, 3.0, 3.5])) == 3  # it never falls: all burst


def test_the_estimate_error_is_relative_to_the_truth(case) -> None:
    setup, _, rollout, psi_true = case
    metrics = trial_metrics(rollout, setup.impedance, psi_true)
    assert 0.0 < metrics["estimate_error"] < 0.5  # the scenario starts from half the masses
    shifted = Rollout(**{**rollout.__dict__, "psi": np.tile(1.1 * psi_true, (len(rollout.t), 1))})
    assert trial_metrics(shifted, setup.impedance, psi_true)["estimate_error"] == pytest.approx(0.1)
    start = Rollout(**{**rollout.__dict__, "psi": rollout.psi[:1]})
    initial = setup.controller().psi_initial
    expected = np.linalg.norm(initial - psi_true) / np.linalg.norm(psi_true)
    assert trial_metrics(start, setup.impedance, psi_true)["estimate_error"] == pytest.approx(
        expected
    )


def test_the_first_lyapunov_term_is_the_kinetic_energy_of_s(case) -> None:
    setup, controller, rollout, psi_true = case
    terms = lyapunov_terms(rollout, setup.true_arm, psi_true, controller.adaptation)
    model = setup.true_arm.model
    data = model.createData()
    for k in (0, 700, 2500, len(rollout.t) - 1):  # L takes Pinocchio's energy; here M(q)
        M = pin.crba(model, data, rollout.q[k])
        M = np.triu(M) + np.triu(M, 1).T
        energy = 0.5 * rollout.s[k] @ M @ rollout.s[k]
        assert terms[k, 0] == pytest.approx(energy, rel=1e-10, abs=1e-15)
    assert np.all(terms >= 0.0)
    with pytest.raises(ValueError, match="arm trial"):
        ideal = ideal_rollout(setup, setup.environment, THETA, dt=IDEAL_PERIOD)
        lyapunov_terms(ideal, setup.true_arm, psi_true, controller.adaptation)


def test_summaries_number_trials_from_one_and_carry_the_metrics(tmp_path: Path) -> None:
    scenario = Scenario.load("paper-s1-ks500").with_overrides(**{"learning.trials": 2})
    result = run(scenario, tmp_path / "run", workers=1)
    _, summary, rollouts = load_results(result.folder)
    assert [row["trial"] for row in summary["trials"]] == [1, 2]
    assert summary["best"]["trial"] in (1, 2)
    first = Rollout.load(trial_path(result.folder, 1))
    assert first.meta["theta"] == summary["trials"][0]["theta"] == rollouts[0].meta["theta"]
    for row, rollout in zip(summary["trials"], rollouts, strict=True):
        expected = trial_metrics(rollout, result.setup.impedance)
        assert row["start_force"] == pytest.approx(expected["start_force"])
        assert row["impedance_rms"] == pytest.approx(expected["impedance_rms"])
        assert row["saturated_samples"] == expected["saturated_samples"] > 0
        assert 0.0 < row["estimate_error"] < 1.0
