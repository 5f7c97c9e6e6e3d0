"""The simulated plant: energy conservation, RK4 accuracy, and the Rollout record."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import load_arm

import ilc_pin
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.gains import ControllerGains
from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.environments import DivergentField, ForceSensor, NoEnvironment
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.checks import LIMIT_GRACE, first_problem
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.rollout import Rollout
from ilc_pin.sim.trial import interaction, plant_acceleration


def free_step(arm: ilc_pin.Arm, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, t: float, h: float):
    """One RK4 step of the engines' plant in free space, ``τ`` held."""
    contact = interaction(arm.task_position_and_jacobian, NoEnvironment(arm.task_dim).force, 0.0)
    return rk4_step(plant_acceleration(arm.forward_dynamics, contact, tau, 0.0), q, dq, t, h)


def energy(arm: ilc_pin.Arm, q: np.ndarray, dq: np.ndarray) -> float:
    """Kinetic + potential energy by Pinocchio's own energy routines."""
    T = pin.computeKineticEnergy(arm.model, arm.data, q, dq)
    U = pin.computePotentialEnergy(arm.model, arm.data, q)
    return float(T + U)


@pytest.mark.parametrize("key", ["two_link", "panda"])
def test_plant_conserves_energy_without_torque(key: str) -> None:
    """Zero torque, no damping, no environment: |ΔE| / E_scale < 1e-8 over 2 s.

    The step is the simulator's default (1 kHz control, 4 RK4 substeps: 0.25 ms).
    """
    arm = load_arm(key)
    rng = np.random.default_rng(2)
    q = arm.random_configuration(rng) * 0.5
    dq = rng.normal(size=arm.nv)
    E0 = energy(arm, q, dq)
    scale = pin.computeKineticEnergy(arm.model, arm.data, q, dq) + abs(E0)
    zero = np.zeros(arm.nv)
    drift = 0.0
    h = 0.25e-3
    for k in range(8000):
        q, dq = free_step(arm, q, dq, zero, k * h, h)
        drift = max(drift, abs(energy(arm, q, dq) - E0) / scale)
    assert drift < 1e-8


def test_plant_step_is_fourth_order(two_link) -> None:
    """Halving h divides the one-second error by about 2⁴ (against a very fine solution)."""
    q0, dq0 = np.array([0.3, -0.8]), np.array([1.0, -0.5])
    tau = np.array([5.0, -2.0])

    def run(h: float) -> np.ndarray:
        q, dq = q0, dq0
        for k in range(int(round(1.0 / h))):
            q, dq = free_step(two_link, q, dq, tau, k * h, h)
        return np.concatenate([q, dq])

    exact = run(1e-4)
    e1, e2 = np.abs(run(0.02) - exact).max(), np.abs(run(0.01) - exact).max()
    assert 10 < e1 / e2 < 22


def test_rollout_saves_and_loads(tmp_path, two_link) -> None:
    imp = TargetImpedance.create(0.1, 0.5, 0.6, 2)
    q0 = np.array([np.pi / 3, -2 * np.pi / 3])
    ctrl = AdaptiveImpedanceController(
        two_link,
        imp,
        two_link.estimated_parameters(0.8),
        ControllerGains(adaptation=10.0),
        origin=two_link.task_position(q0),
    )
    env = DivergentField([-0.1, 0.25], 0.3, 100.0)

    def task(t: float) -> np.ndarray:
        return t**2 / 16 * np.array([0.0, 0.5])

    sensor = ForceSensor(noise_std=0.05, bias=0.1, seed=3)
    run = simulate(two_link, ctrl, env, task, 0.5, q0, task=task, sensor=sensor)
    path = run.save(tmp_path / "trial.npz")
    back = Rollout.load(path)
    for name in ("t", "x", "q", "tau", "eps", "psi", "f_ext", "f_measured", "lyapunov"):
        assert np.array_equal(getattr(back, name), getattr(run, name)), name
    assert back.status == run.status and back.meta == run.meta and back.plant == "arm"
    # the controller saw the sensor's reading, the plant felt the true force
    assert np.allclose((run.f_measured - run.f_ext).mean(axis=0), 0.1, atol=0.01)
    with pytest.raises(ilc_pin.IlcPinError, match="not a rollout file"):
        Rollout.load(tmp_path / "missing.npz")


def test_one_tick_checked_alone_gets_the_answer_of_a_batch() -> None:
    """``first_problem`` on one tick (its quick path) equals the batch test of the same tick.

    2000 ticks mix every way to fail: a NaN or inf in q, q̇ or τ, a joint just
    past a limit, and Jacobians near and at the singular threshold. Each is
    also checked as the first of two ticks, the second a clear one, which
    takes the batch arithmetic: the same verdict and the same reason.
    """
    rng = np.random.default_rng(5)
    n, m = 3, 2
    limits = (np.full(n, -2.0), np.full(n, 2.0))
    threshold, names = 1e-3, "abc"
    clear_row = (np.zeros(n), np.zeros(n), np.zeros(n), np.eye(m, n))
    outcomes = []
    for _ in range(2000):
        q, dq, tau = rng.uniform(-2.1, 2.1, n), rng.normal(size=n), rng.normal(size=n)
        J = rng.normal(size=(m, n)) * rng.choice([1.0, 1e-2, 3e-2])
        if rng.random() < 0.1:
            (q, dq, tau)[rng.integers(3)][rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        alone = first_problem(q[None], dq[None], tau[None], J[None], limits, threshold, names)
        rows = [np.stack([a, b]) for a, b in zip((q, dq, tau, J), clear_row, strict=True)]
        batch = first_problem(*rows, limits, threshold, names)
        assert alone == batch
        outcomes.append(alone is None)
    assert 200 < sum(outcomes) < 1800  # both verdicts were tried


def test_a_joint_grazing_its_limit_within_the_grace_does_not_fail_the_trial() -> None:
    """[−1.5, 1.5]: q = −1.5002 (an OpenMANIPULATOR-X's overshoot) passes; past 3 mrad it fails.

    The reason names the joint and the URDF's limits, not the widened ones.
    """
    limits = (np.array([-1.5, -np.inf]), np.array([1.5, 0.5]))
    tick = (np.zeros(2), np.zeros(2), np.eye(2))
    assert LIMIT_GRACE * 3.0 == pytest.approx(3e-3)
    for q, fails in (([-1.5002, 0.0], False), ([-1.5031, 0.0], True), ([0.0, 0.5062], False),
                     ([0.0, 0.5064], True), ([0.0, -1e9], False)):  # fmt: skip
        row = (np.array(q), *tick)
        problem = first_problem(*(a[None] for a in row), limits, 1e-6, ["j1", "j2"])
        assert (problem is not None) is fails, (q, problem)
        if fails:
            assert problem is not None
            name = "j1" if q[0] else "j2"
            assert f"joint {name!r} left its limits" in problem[1]
            assert "[-1.5, 1.5]" in problem[1] or "[-inf, 0.5]" in problem[1]
