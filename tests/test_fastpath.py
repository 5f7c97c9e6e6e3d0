"""The compiled closed loop and ``controller.step`` compute the reference's trial, to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest

from ilc_pin.environments import ForceSensor
from ilc_pin.errors import IlcPinError
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.compiled_step import compiled_loop
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.rollout import Rollout
from ilc_pin.sim.trial import interaction, plant_acceleration

ARRAYS = ("x", "xdot", "x_r", "x_t", "f_ext", "f_measured", "q", "dq", "tau", "eps", "psi")


def assert_same_trial(reference: Rollout, compiled: Rollout, tol: float = 1e-9) -> None:
    """Same length, status, reason, excitation and every recorded array to ``tol`` (relative)."""
    assert (compiled.status, compiled.reason) == (reference.status, reference.reason)
    assert len(compiled.t) == len(reference.t)
    np.testing.assert_array_equal(compiled.t, reference.t)
    np.testing.assert_array_equal(compiled.saturated, reference.saturated)
    np.testing.assert_array_equal(compiled.sensor_fault, reference.sensor_fault)
    for key in ARRAYS:
        a, b = getattr(reference, key), getattr(compiled, key)
        scale = 1.0 + np.max(np.abs(a)) if a.size else 1.0
        assert np.max(np.abs(a - b), initial=0.0) <= tol * scale, key
    if np.isnan(reference.T_e):
        assert np.isnan(compiled.T_e)
    else:
        assert compiled.T_e == reference.T_e
        assert np.max(np.abs(compiled.Q_e - reference.Q_e)) <= tol * np.max(np.abs(reference.Q_e))


def trials(setup: Setup, theta: np.ndarray, engine: str, count: int, **options) -> list[Rollout]:
    """``count`` trials in a row from one controller (the estimate carries over)."""
    controller = setup.controller()
    reference = setup.reference.at(theta)
    kwargs = dict(task=setup.task, sensor=setup.sensor, friction=setup.friction) | options
    return [
        simulate(
            setup.true_arm,
            controller,
            setup.environment,
            reference,
            setup.task.duration,
            setup.q0,
            engine=engine,
            **kwargs,
        )  # fmt: skip
        for _ in range(count)
    ]


def test_paper_trials_match_the_reference() -> None:
    """Scenario 1 (K_s = 100): the trial that reaches excitation, then one that starts excited."""
    setup = build(Scenario.load("paper-s1-ks100"))
    theta = np.array([0.6, 0.4])
    python = trials(setup, theta, "python", 2)
    compiled = trials(setup, theta, "compiled", 2)
    assert 0 < python[0].T_e < 4.0 and python[1].Q_e.size  # both regimes are exercised
    for a, b in zip(python, compiled, strict=True):
        assert a.status == "ok"
        assert_same_trial(a, b)
        assert b.meta["engine"] == "compiled"
    lyapunov = np.nanmax(np.abs(python[0].lyapunov - compiled[0].lyapunov))
    assert lyapunov <= 1e-9 * np.nanmax(np.abs(python[0].lyapunov))


def test_noise_bias_friction_and_heavier_links_match_the_reference() -> None:
    """Every input of the plant and sensor: seeded noise drawn in the reference's order, too."""
    setup = build(
        Scenario.load("paper-s1-ks500").with_overrides(
            **{
                "plant.mass_scale": 1.1,
                "plant.friction": 0.05,
                "sensor.noise_std": 0.2,
                "sensor.bias": [0.05, -0.02],
                "sensor.seed": 3,
            }
        )
    )
    theta = np.array([0.3, 0.2])
    a, b = trials(setup, theta, "python", 1)[0], trials(setup, theta, "compiled", 1)[0]
    assert np.std(a.f_measured - a.f_ext) > 0.1  # the noise is really there
    assert_same_trial(a, b)


def test_a_failing_trial_fails_at_the_same_tick_with_the_same_message() -> None:
    """θ₀ = [5, 3] with an unbounded estimate: the arm leaves its joint limits at t = 0.73 s.

    With effort limits of 10⁴ N·m, clipped on few ticks: at the paper's 150 N·m a tick whose
    law's torque is within round-off of the limit adapts in one engine and not the other
    (eq. 34 pauses on a clipped tick), and the two chaotic paths part before they fail.
    """
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(
            **{"controller.estimate_radius": 1e12, "arm.effort_limit": 1e4}
        )
    )
    a = trials(setup, setup.theta0, "python", 1, record_lyapunov=False)[0]
    b = trials(setup, setup.theta0, "compiled", 1, record_lyapunov=False)[0]
    assert a.status == "failed" and "left its limits" in a.reason and len(a.t) < 2000
    assert_same_trial(a, b)


def test_a_diverging_trial_agrees_until_it_turns_chaotic() -> None:
    """θ₀ = [5, 3]: agreement to 1e-9 while the estimate doubles, until the torque saturates.

    From then on the clipped torque and the estimate's bound switch on
    round-off, which grows exponentially (the paths part by 1e-6 within
    0.3 s); both trials are marked as not counting, which is all the
    learner uses.
    """
    setup = build(Scenario.load("paper-s1-ks100"))
    a = trials(setup, setup.theta0, "python", 1, record_lyapunov=False)[0]
    b = trials(setup, setup.theta0, "compiled", 1, record_lyapunov=False)[0]
    assert a.failed and b.failed
    k = int(np.flatnonzero(a.saturated)[0])  # the first saturated tick, near t = 0.7 s
    assert k > 500 and np.linalg.norm(a.psi[k]) > 2 * np.linalg.norm(a.psi[0])
    for key in ("q", "dq", "tau", "psi", "x"):
        A, B = getattr(a, key)[:k], getattr(b, key)[:k]
        assert np.max(np.abs(A - B)) <= 1e-9 * (1 + np.max(np.abs(A))), key


def test_a_projected_estimate_is_degraded_in_both() -> None:
    """A tight bound (ρ = 0.3 around Ψ̂₀) that the adaptation runs into in an ordinary trial."""
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(**{"controller.estimate_radius": 0.3})
    )
    theta = np.array([0.6, 0.4])
    a = trials(setup, theta, "python", 1)[0]
    b = trials(setup, theta, "compiled", 1)[0]
    assert a.status == "degraded" and "bound" in a.reason
    assert_same_trial(a, b)


def test_uneven_check_period_and_window_match_the_reference() -> None:
    """Checks every 15 ticks and a 0.5 s window: window samples go in one at a time."""
    setup = build(
        Scenario.load("paper-s1-ks10").with_overrides(
            **{"controller.excitation_check_period": 0.015, "controller.window": 0.5}
        )
    )
    theta = np.array([0.6, 0.4])
    a = trials(setup, theta, "python", 1, record_lyapunov=False)[0]
    b = trials(setup, theta, "compiled", 1, record_lyapunov=False)[0]
    assert 0 < a.T_e < 4.0
    assert_same_trial(a, b)


def test_redundant_panda_matches_the_reference() -> None:
    """7 joints, null-space posture, the wall: 1 s of the shipped panda-wall scenario."""
    setup = build(Scenario.load("panda-wall").with_overrides(**{"task_trajectory.duration": 1.0}))
    a = trials(setup, setup.theta0, "python", 1, record_lyapunov=False)[0]
    b = trials(setup, setup.theta0, "compiled", 1, record_lyapunov=False)[0]
    assert a.status == "ok" and np.max(np.abs(a.f_ext)) > 1.0  # it is pressing on the wall
    assert_same_trial(a, b)


def test_virtual_machine_fallback_computes_the_same() -> None:
    """Without a compiler the step runs in CasADi's VM, tick by tick: same numbers."""
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(**{"task_trajectory.duration": 0.4})
    )
    controller = setup.controller()
    loop = compiled_loop(controller, setup.true_arm, setup.environment, 1, backend="vm")
    assert loop.backend == "vm"
    theta = np.array([0.6, 0.4])
    a = trials(setup, theta, "python", 1)[0]
    b = simulate(
        setup.true_arm, setup.controller(), setup.environment, setup.reference.at(theta),
        setup.task.duration, setup.q0, task=setup.task, engine="compiled", backend="vm",
    )  # fmt: skip
    assert b.meta["engine"] == "compiled (CasADi VM)"
    assert_same_trial(a, b)


class NaNSensor(ForceSensor):
    """A sensor that drops out: every 50th sample is NaN."""

    def measure(self, f: np.ndarray) -> np.ndarray:
        self.count = getattr(self, "count", 0) + 1
        return np.full_like(f, np.nan) if self.count % 50 == 0 else f


def test_what_has_no_compiled_form_takes_the_reference_path() -> None:
    """A user callable environment or sensor: ``auto`` runs Python, ``compiled`` says why not."""
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(**{"task_trajectory.duration": 0.2})
    )
    theta = np.array([0.6, 0.4])
    field = setup.environment

    def user_field(x: np.ndarray, xdot: np.ndarray, t: float) -> np.ndarray:
        return field.force(x, xdot, t)

    controller = setup.controller()
    reference = setup.reference.at(theta)
    auto = simulate(setup.true_arm, controller, user_field, reference, 0.2, setup.q0)
    assert auto.meta["engine"] == "python"
    with pytest.raises(IlcPinError, match="no CasADi form"):
        simulate(
            setup.true_arm, controller, user_field, reference, 0.2, setup.q0, engine="compiled"
        )
    faulty = simulate(
        setup.true_arm, setup.controller(), field, reference, 0.2, setup.q0, sensor=NaNSensor()
    )
    assert faulty.status == "degraded" and faulty.sensor_fault.sum() == 4
    with pytest.raises(IlcPinError, match="not the plain ForceSensor"):
        simulate(
            setup.true_arm, controller, field, reference, 0.2, setup.q0, sensor=NaNSensor(),
            engine="compiled",
        )  # fmt: skip


@pytest.mark.parametrize("name", ["paper-s1-ks100", "panda-wall"])
def test_fixed_rate_step_matches_tick(name: str) -> None:
    """``controller.step(q, q̇, f)`` after ``start`` equals ``tick(t, q, q̇, f, x_r(t))``, 1500 ticks.

    Then both go on with ``tick`` for 250 more: the steps hand their state back.

    The 2-link arm reaches excitation within them, so both compiled updates
    (with and without the regression filters) are compared.
    """
    setup = build(Scenario.load(name))
    theta = np.array([0.6, 0.4]) if setup.arm.nv == 2 else setup.theta0
    reference = setup.reference.at(theta)
    ticked, stepped = setup.controller(), setup.controller()
    arm, q, dq = setup.true_arm, setup.q0.copy(), np.zeros(setup.arm.nv)
    ticked.reset(q, dq)
    stepped.start(q, dq, reference)
    dt = ticked.dt

    contact = interaction(arm.task_position_and_jacobian, setup.environment.force, ticked.origin)

    worst = 0.0
    for k in range(1500):  # the closed loop of the reference tick, with the step alongside
        t = k * dt
        x, J = arm.task_position_and_jacobian(q)
        f = setup.environment.force(x - ticked.origin, J @ dq, t)
        tau = ticked.tick(t, q, dq, f, reference(t))
        worst = max(
            worst,
            np.max(np.abs(tau - stepped.step(q, dq, f))) / (1 + np.max(np.abs(tau))),
            np.max(np.abs(ticked.psi - stepped.psi)) / (1 + np.max(np.abs(ticked.psi))),
            np.max(np.abs(ticked.eps - stepped.eps)),
        )
        q, dq = rk4_step(plant_acceleration(arm.forward_dynamics, contact, tau, 0.0), q, dq, t, dt)
    for k in range(1500, 1750):  # then reference ticks on both: the steps handed their state back
        t = k * dt
        x, J = arm.task_position_and_jacobian(q)
        f = setup.environment.force(x - ticked.origin, J @ dq, t)
        tau = ticked.tick(t, q, dq, f, reference(t))
        worst = max(worst, np.max(np.abs(tau - stepped.tick(t, q, dq, f, reference(t)))))
        q, dq = rk4_step(plant_acceleration(arm.forward_dynamics, contact, tau, 0.0), q, dq, t, dt)
    assert worst < 1e-9
    if name == "paper-s1-ks100":
        assert ticked.excitation is not None and stepped.excitation is not None
        assert stepped.excitation.T_e == ticked.excitation.T_e


def test_step_before_start_is_a_clear_error() -> None:
    controller = build(Scenario.load("paper-s1-ks100")).controller()
    with pytest.raises(IlcPinError, match="start"):
        controller.step(np.zeros(2), np.zeros(2), np.zeros(2))


def test_pose_task_matches_the_reference() -> None:
    """A 6D pose task (ur5, square J, SO(3) log in the task) pressing a wall for 1 s."""
    import ilc_pin
    from ilc_pin.control.controller import AdaptiveImpedanceController
    from ilc_pin.control.gains import ControllerGains
    from ilc_pin.control.impedance import TargetImpedance
    from ilc_pin.environments import Wall
    from ilc_pin.trajectory import Bezier

    arm = ilc_pin.Arm.from_robot("ur5", ee_frame="tool0", task="pose")
    q0 = np.array([0.0, -1.2, 1.6, -1.9, -1.57, 0.0])
    impedance = TargetImpedance.create(1.0, 40.0, 300.0, 6)
    reference = Bezier(np.zeros(6), [0.08, 0, 0, 0, 0, 0], 2, 1.0).at(np.zeros(6))
    wall = Wall([0.05, 0.0, 0.0], [-1.0, 0.0, 0.0], stiffness=2000.0, damping=10.0)
    rollouts = []
    for engine in ("python", "compiled"):
        controller = AdaptiveImpedanceController(
            arm, impedance, arm.estimated_parameters(0.5),
            ControllerGains(K1=10.0, adaptation=10.0), origin=arm.task_position(q0),
        )  # fmt: skip
        rollouts.append(
            simulate(
                arm, controller, wall, reference, 1.0, q0, engine=engine, record_lyapunov=False
            )
        )
    a, b = rollouts
    assert a.status == "ok" and np.max(np.abs(a.f_ext[:, 0])) > 1.0
    assert np.all(a.f_ext[:, 3:] == 0)  # the wall pushes on the position part only
    assert_same_trial(a, b)


def test_a_trial_whose_torque_is_clipped_over_a_tenth_of_its_ticks_keeps_no_estimate() -> None:
    """The rule itself: 10 % of the ticks clipped still counts; one tick more is degraded.

    A degraded trial leaves the controller as it found it: the estimate the
    trial adapted (here 3 % from where it started) is dropped.
    """
    from ilc_pin.sim.checks import SATURATED, SATURATED_SHARE, conclude_trial

    setup = build(Scenario.load("paper-s1-ks100"))
    K = 4000
    allowed = int(SATURATED_SHARE * K)
    assert allowed == 400
    for clipped, kept in ((allowed, True), (allowed + 1, False)):
        controller = setup.controller()
        start = controller.export_state()
        rollout = simulate(
            setup.true_arm, controller, setup.environment, setup.reference.at(np.array([0.6, 0.4])),
            setup.task.duration, setup.q0, task=setup.task, sensor=setup.sensor,
        )  # fmt: skip
        adapted = controller.export_state().psi
        assert rollout.status == "ok" and not rollout.saturated.any()
        assert np.linalg.norm(adapted - start.psi) > 0.03 * np.linalg.norm(start.psi)
        saturated = np.arange(K) < clipped
        flags = {
            "t": np.arange(K) * 1e-3,
            "sensor_fault": np.zeros(K, bool),
            "saturated": saturated,
        }
        status, reason, excitation = conclude_trial(controller, start, "ok", "", flags)
        after = controller.export_state().psi
        if kept:
            assert (status, reason) == ("ok", "") and excitation is not None
            assert np.array_equal(after, adapted)
        else:
            assert status == "degraded" and excitation is None
            assert f"{SATURATED} on {allowed + 1} of {K} ticks (10 %)" in reason
            assert np.array_equal(after, start.psi)


def test_an_arm_too_weak_for_its_task_stops_the_run_after_trial_1_in_both_engines(
    tmp_path,
) -> None:
    """The paper's arm with 45 and 12 N·m (it holds 39 N·m at q0): clipped on 97 % of trial 1."""
    from ilc_pin.experiment.run import run

    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"arm.effort_limit": [45.0, 12.0], "learning.trials": 4}
    )
    setup = build(scenario)
    a = trials(setup, setup.theta0, "python", 1)[0]
    b = trials(setup, setup.theta0, "compiled", 1)[0]
    assert_same_trial(a, b)  # held at the limits, it falls until it stretches out, singular
    assert a.failed and a.saturated.mean() > 0.97 and "singular configuration" in a.reason
    summary = run(scenario, tmp_path / "run", workers=1).summary
    assert summary["trials_used"] == 1 and summary["best"] is None
    stopped = summary["stopped"]
    assert stopped.startswith("trial 1 failed at the untouched reference θ₀ (")
    assert "the arm needs more torque than they allow" in stopped
    assert stopped.count("held at the effort limits") == 1  # said once, not twice
