"""The benchmark baseline (bench/baseline.py) computes what the controller and plant compute.

The baseline is NumPy + Pinocchio per call, the project's controller is
CasADi-generated: two independent derivations of the same closed loop,
compared tick by tick on the paper's scenario and on the Panda.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from ilc_pin.control.excitation import Excitation
from ilc_pin.control.state import ControllerState
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.trial import interaction, plant_acceleration

BENCH = Path(__file__).resolve().parent.parent / "bench"
TOL = 1e-9


def _load_bench(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


BaselineStep = _load_bench("baseline").BaselineStep

CASES: dict[str, tuple[int, np.ndarray | None]] = {  # ticks, θ (None: the scenario's θ₀)
    "paper-s1-ks100": (300, np.array([0.6, 0.4])),
    "panda-wall": (100, None),
}


def scenario_case(name: str):
    s = build(Scenario.load(name))
    theta = CASES[name][1]
    return s, s.reference.at(s.theta0 if theta is None else theta)


def frozen_excitation(r: int, psi: np.ndarray, seed: int = 3) -> Excitation:
    """Interval-excitation data as if reached earlier: ``Q_e`` SPD, ``r_e = Q_e Ψ`` for a Ψ."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(r, r))
    Q_e = A @ A.T / r + 0.1 * np.eye(r)
    return Excitation(0.5, Q_e, Q_e @ (psi * (1.0 + 0.3 * rng.uniform(-1, 1, r))))


def contact_of(s, origin: np.ndarray):
    """``(q, q̇, t) ↦ (x, ẋ, f_ext, J)`` of the true arm, as the engines form it."""
    return interaction(s.true_arm.task_position_and_jacobian, s.environment.force, origin)


def close(name: str, ours: np.ndarray, theirs: np.ndarray, k: int) -> float:
    """Assert agreement to ``TOL`` (relative, or absolute near zero); return the deviation."""
    np.testing.assert_allclose(ours, theirs, rtol=TOL, atol=TOL, err_msg=f"{name} at tick {k}")
    return float(np.max(np.abs(ours - theirs), initial=0.0))


def run_side_by_side(s, reference, ticks: int, fixed_rate: bool, excitation=None) -> dict:
    """Reference controller + the engines' plant beside :class:`BaselineStep`; max deviations."""
    c = s.controller()
    if excitation is not None:
        c.load_state(ControllerState(c.psi, excitation(c)))
    baseline = BaselineStep(c, s.true_arm, s.environment)
    q = s.q0.copy()
    dq = np.zeros(len(q))
    contact = contact_of(s, c.origin)
    if fixed_rate:
        c.start(q, dq, reference)
    else:
        c.reset(q, dq)
    baseline.reset(q, dq)
    qb, dqb = q.copy(), dq.copy()
    dev = dict.fromkeys(("tau", "q", "dq", "psi", "x_a"), 0.0)
    for k in range(ticks):
        t = k * c.dt
        _, _, f, _ = contact(q, dq, t)
        x_r = reference(t)
        tau = c.step(q, dq, f) if fixed_rate else c.tick(t, q, dq, f, x_r)
        accel = plant_acceleration(s.true_arm.forward_dynamics, contact, tau, 0.0)
        q, dq = rk4_step(accel, q, dq, t, c.dt)
        qb, dqb, tau_b = baseline.step(t, qb, dqb, x_r)
        dev["tau"] = max(dev["tau"], close("tau", tau_b, tau, k))
        dev["q"] = max(dev["q"], close("q", qb, q, k))
        dev["dq"] = max(dev["dq"], close("dq", dqb, dq, k))
        dev["psi"] = max(dev["psi"], close("psi", baseline.psi, c.psi, k))
        if not fixed_rate:  # the compiled run keeps x_a in its own state vector
            dev["x_a"] = max(dev["x_a"], close("x_a", baseline.x_a, c.x_a, k))
        close("eps", baseline.eps, c.eps, k)
        assert baseline.saturated == c.saturated
        assert (baseline.excitation is None) == (c.excitation is None), f"T_e differs at tick {k}"
    assert baseline.projected == c.projected
    if c.excitation is not None:
        assert baseline.excitation.T_e == pytest.approx(c.excitation.T_e, abs=1e-12)
        np.testing.assert_allclose(baseline.excitation.Q_e, c.excitation.Q_e, rtol=TOL)
        np.testing.assert_allclose(baseline.excitation.r_e, c.excitation.r_e, rtol=TOL, atol=TOL)
    return dev


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("fixed_rate", [False, True], ids=["tick", "start-step"])
def test_baseline_matches_controller_and_plant(name: str, fixed_rate: bool) -> None:
    s, reference = scenario_case(name)
    dev = run_side_by_side(s, reference, CASES[name][0], fixed_rate)
    print(f"\n{name} ({'start/step' if fixed_rate else 'tick'}): max deviations {dev}")


def test_paper_scenario_reaches_excitation_in_both() -> None:
    """The 300 ticks cover T_e, so the implicit prediction-error step is compared too."""
    s, reference = scenario_case("paper-s1-ks100")
    c = s.controller()
    baseline = BaselineStep(c, s.true_arm, s.environment)
    q, dq = s.q0.copy(), np.zeros(2)
    baseline.reset(q, dq)
    for k in range(300):
        q, dq, _ = baseline.step(k * baseline.dt, q, dq, reference(k * baseline.dt))
    assert baseline.excitation is not None and baseline.excitation.T_e < 0.3


@pytest.mark.parametrize("fixed_rate", [False, True], ids=["tick", "start-step"])
def test_baseline_matches_redundant_arm_with_frozen_excitation(fixed_rate: bool) -> None:
    """The Panda does not reach excitation in 100 ticks; give both the same frozen Q_e, r_e."""
    s, reference = scenario_case("panda-wall")
    dev = run_side_by_side(
        s,
        reference,
        100,
        fixed_rate,
        excitation=lambda c: frozen_excitation(c.r, c.psi_initial),
    )
    print(f"\npanda-wall, frozen excitation: max deviations {dev}")


def test_baseline_substeps_match_simulate() -> None:
    """With 4 RK4 substeps per tick the baseline loop reproduces ``simulate``'s rollout."""
    s, reference = scenario_case("paper-s1-ks100")
    c = s.controller()
    baseline = BaselineStep(c, s.true_arm, s.environment, substeps=4)
    run = simulate(
        s.true_arm, c, s.environment, reference, 0.2, s.q0, substeps=4, record_lyapunov=False
    )
    q, dq = s.q0.copy(), np.zeros(2)
    baseline.reset(q, dq)
    for k, t in enumerate(run.t):
        close("q", q, run.q[k], k)
        close("dq", dq, run.dq[k], k)
        q, dq, tau = baseline.step(t, q, dq, reference(t))
        close("tau", tau, run.tau[k], k)
        close("psi", baseline.psi, run.psi[k], k)


def test_tick_handles_sensor_faults_and_saturation_like_the_controller() -> None:
    s, reference = scenario_case("paper-s1-ks100")
    c = s.controller()
    baseline = BaselineStep(c, s.true_arm, s.environment)
    baseline.effort_limit = c.effort_limit = np.array([5.0, 2.0])  # saturate the gravity load
    rng = np.random.default_rng(1)
    q, dq = s.q0.copy(), np.zeros(2)
    c.reset(q, dq)
    baseline.reset(q, dq)
    saturated = faults = 0
    for k in range(60):
        t = k * c.dt
        q_k = q + 0.01 * rng.normal(size=2)
        dq_k = 0.1 * rng.normal(size=2)
        f = rng.normal(size=2) if k % 7 else np.array([np.nan, 1.0])
        tau = c.tick(t, q_k, dq_k, f, reference(t))
        close("tau", baseline.tick(t, q_k, dq_k, f, reference(t)), tau, k)
        close("psi", baseline.psi, c.psi, k)
        assert baseline.sensor_fault == c.sensor_fault
        assert baseline.saturated == c.saturated
        saturated += c.saturated
        faults += c.sensor_fault
    assert saturated > 0 and faults > 0


def test_pose_task_is_refused_with_a_hint() -> None:
    import ilc_pin
    from ilc_pin.errors import TaskError

    s, _ = scenario_case("paper-s1-ks100")
    ur5 = ilc_pin.Arm.from_robot("ur5", "tool0", "pose")
    with pytest.raises(TaskError, match="task='xyz'"):
        BaselineStep(s.controller(), ur5, s.environment)
