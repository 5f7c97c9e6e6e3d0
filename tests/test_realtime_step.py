"""The hard real-time step: limits, gravity modes, a streamed reference, measured periods, hold.

Each property is checked against an independent computation: the reference
tick (``controller.tick``, NumPy around the CasADi tick) at the same times,
Pinocchio's gravity and mass matrix of the arm, or the torques' own differences.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ilc_pin.errors import IlcPinError, InputError
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.trial import interaction, plant_acceleration


@pytest.fixture(scope="module")
def two_link() -> Setup:
    return build(Scenario.load("paper-s1-ks100"))


@pytest.fixture(scope="module")
def panda() -> Setup:
    return build(Scenario.load("panda-wall"))


def with_gains(setup: Setup, **changes) -> Setup:
    return dataclasses.replace(setup, gains=dataclasses.replace(setup.gains, **changes))


def closed_loop(setup: Setup, ticks: int, step, theta=None):
    """The true arm under ``step(k, q, dq, f) -> joint torque``; yields (k, q, dq, f, tau)."""
    arm, q, dq = setup.true_arm, setup.q0.copy(), np.zeros(setup.arm.nv)
    dt = 1.0 / setup.gains.rate
    contact = interaction(arm.task_position_and_jacobian, setup.environment.force, setup.origin)
    for k in range(ticks):
        x, xdot, f, _ = contact(q, dq, k * dt)
        tau = step(k, q, dq, f)
        yield k, q, dq, f, tau
        accel = plant_acceleration(arm.forward_dynamics, contact, tau, 0.0)
        q, dq = rk4_step(accel, q, dq, k * dt, dt)


def test_the_torque_rate_limit_holds_on_every_tick_of_a_wall_pressing_trial(panda) -> None:
    """1000 N·m/s as libfranka's, and 100 N·m/s, which the law exceeds: every Δτ/dt obeys it."""
    reference = panda.reference.at(np.array([0.06, 0.0, 0.0]))  # deeper into the wall
    for limit in (1000.0, 100.0):
        setup = with_gains(panda, torque_rate_limit=limit)
        c = setup.controller()
        c.start(setup.q0, np.zeros(7), reference)
        taus, limited = [], 0

        def step(k, q, dq, f, c=c):
            c.step(q, dq, f)
            return c.tau_held

        for _ in closed_loop(setup, 1500, step):
            taus.append(c.tau)
            limited += c.rate_limited
        taus = np.array(taus)
        rate = np.abs(np.diff(taus, axis=0)) * setup.gains.rate
        assert rate.max() <= limit * (1 + 1e-9)
        assert np.all(np.abs(taus) <= c.effort_limit + 1e-12)
        assert np.abs(taus[0]).max() <= limit / setup.gains.rate * (1 + 1e-9)  # from rest
        if limit == 100.0:
            assert limited > 0  # the law asked for more: the limit acted


def test_robot_gravity_leaves_out_exactly_g_of_q(panda) -> None:
    """Same state, same inputs: the two modes differ by Pinocchio's g(q) of the nominal arm."""
    robot = with_gains(panda, gravity="robot").controller()
    command = panda.controller()
    rng = np.random.default_rng(3)
    q = panda.q0 + 0.01 * rng.standard_normal(7)
    dq, f = 0.02 * rng.standard_normal(7), np.array([1.0, -2.0, 0.5])
    reference = panda.reference.at(panda.theta0)
    for c in (robot, command):
        c.start(panda.q0, np.zeros(7), reference)
        c.step(panda.q0, np.zeros(7), np.zeros(3))
    for _ in range(3):
        difference = command.step(q, dq, f) - robot.step(q, dq, f)
        assert not (command.saturated or robot.saturated)  # no limit between them
        g = panda.arm.gravity_torque(q)
        assert np.max(np.abs(difference - g)) < 1e-9 * np.max(np.abs(g))
        assert np.allclose(robot.tau_held, command.tau_held, atol=1e-9)  # the joints get the same
    assert np.allclose(robot.gravity_torque(q), panda.arm.gravity_torque(q), atol=1e-9)


def test_a_simulated_trial_is_the_same_whoever_compensates_gravity(two_link) -> None:
    """The plant adds the robot's g(q): applied torques and paths agree in both engines."""
    reference = two_link.reference.at(np.array([0.6, 0.4]))
    robot = with_gains(two_link, gravity="robot")
    for engine in ("compiled", "python"):
        a, b = (
            simulate(s.true_arm, s.controller(), s.environment, reference, 0.5, s.q0, engine=engine)
            for s in (two_link, robot)
        )
        assert np.allclose(a.tau, b.tau, atol=1e-8) and np.allclose(a.x, b.x, atol=1e-10)


def test_a_streamed_reference_is_used_and_the_sampled_one_is_its_default(two_link) -> None:
    reference = two_link.reference.at(np.array([0.6, 0.4]))
    sampled, streamed, moved = (two_link.controller() for _ in range(3))
    q, dq, f = two_link.q0, np.zeros(2), np.zeros(2)
    sampled.start(q, dq, reference)
    streamed.start(q, dq)
    moved.start(q, dq)
    dt = sampled.dt
    for k in range(20):
        x_r = reference(k * dt)
        tau = sampled.step(q, dq, f)
        assert np.array_equal(tau, streamed.step(q, dq, f, x_r=x_r))
        other = moved.step(q, dq, f, x_r=x_r + np.array([0.01, 0.0]))
    assert np.max(np.abs(other - tau)) > 1e-3  # a streamed reference moves the torque


def test_a_late_tick_integrates_its_measured_period(two_link) -> None:
    """step(dt=...) equals the reference tick at the measured times, irregular and late ones too."""
    reference = two_link.reference.at(np.array([0.6, 0.4]))
    stepped, ticked = two_link.controller(), two_link.controller()
    stepped.start(two_link.q0, np.zeros(2))
    ticked.reset(two_link.q0, np.zeros(2))
    periods = np.tile([1e-3, 0.9e-3, 1.1e-3, 2e-3, 1e-3], 200)  # a lost packet every 5 ticks
    times = np.concatenate([[0.0], np.cumsum(periods)])
    worst = 0.0

    def step(k, q, dq, f):
        x_r = reference(times[k])
        tau = stepped.step(q, dq, f, x_r=x_r, dt=periods[k - 1] if k else None)
        expected = ticked.tick(times[k], q, dq, f, x_r)
        nonlocal worst
        worst = max(worst, np.max(np.abs(tau - expected)) / (1 + np.max(np.abs(expected))))
        return expected

    for _ in closed_loop(two_link, 600, step):
        pass
    assert worst < 1e-9
    assert stepped.t == pytest.approx(times[599])
    assert stepped.excitation is not None and ticked.excitation is not None  # both regimes
    assert stepped.excitation.T_e == pytest.approx(ticked.excitation.T_e)


def test_bad_periods_and_inputs_leave_the_run_as_it_was(two_link) -> None:
    reference = two_link.reference.at(np.array([0.6, 0.4]))
    c, fresh = two_link.controller(), two_link.controller()
    q, dq, f = two_link.q0, np.zeros(2), np.zeros(2)
    c.start(q, dq, reference)
    fresh.start(q, dq, reference)
    c.step(q, dq, f)
    fresh.step(q, dq, f)
    for dt, what in [(0.0, "stale time stamp"), (-1e-3, "stale time stamp"),
                     (1.0, "no tick of this run"), (float("nan"), "stale time stamp")]:  # fmt: skip
        with pytest.raises(InputError, match=what) as error:
            c.step(q, dq, f, dt=dt)
        assert "\n" not in str(error.value)
    with pytest.raises(InputError, match=r"dt \(measured period\) \[s\] must be"):
        c.step(q, dq, f, dt="1 ms")
    assert c.step(q, dq, f, dt=np.float64(1e-3)) is not None and fresh.step(q, dq, f) is not None
    for bad in [dict(q=np.array([np.nan, 0.0])), dict(dq=np.array([0.0, np.inf])),
                dict(x_r=np.array([np.nan, 0.0])), dict(q=np.zeros(3))]:  # fmt: skip
        args = dict(q=q, dq=dq, f_ext=f) | bad
        with pytest.raises(InputError):
            c.step(**args)
    assert np.array_equal(c.step(q, dq, f, dt=1e-3), fresh.step(q, dq, f, dt=1e-3))
    assert np.array_equal(c.psi, fresh.psi) and c.t == fresh.t


def test_hold_is_damping_plus_the_estimates_gravity(panda) -> None:
    """``−k_N M̂ q̇ + ĝ(q)`` with Pinocchio's M and g of the estimated arm; robot mode: no ĝ."""
    estimate = panda.arm.with_parameters(panda.initial_estimate)
    rng = np.random.default_rng(5)
    q, dq = panda.q0 + 0.05 * rng.standard_normal(7), 0.3 * rng.standard_normal(7)
    k_N = panda.gains.null_damping_rate
    for gravity in ("command", "robot"):
        c = with_gains(panda, gravity=gravity).controller()
        with pytest.raises(IlcPinError, match="before controller.hold"):
            c.hold(q, dq)
        c.start(panda.q0, np.zeros(7), panda.reference.at(panda.theta0))
        expected = -k_N * estimate.mass_matrix(q) @ dq
        if gravity == "command":
            expected += estimate.gravity_torque(q)
        held = c.hold(q, dq)
        assert np.allclose(held, np.clip(expected, -c.effort_limit, c.effort_limit), atol=1e-8)
        # measurements gone bad: the last finite state a step took (here the start), no velocity
        bad = c.hold(np.full(7, np.nan), dq)
        at_start = estimate.gravity_torque(panda.q0) if gravity == "command" else np.zeros(7)
        assert np.allclose(bad, at_start, atol=1e-8)


def test_hold_ramps_within_the_torque_rate_limit(panda) -> None:
    setup = with_gains(panda, torque_rate_limit=500.0)
    c = setup.controller()
    c.start(setup.q0, np.zeros(7), setup.reference.at(setup.theta0))
    taus = [c.hold(setup.q0, np.zeros(7)) for _ in range(200)]
    steps = np.abs(np.diff(np.vstack([np.zeros(7), taus]), axis=0))
    assert steps.max() <= 500.0 / setup.gains.rate * (1 + 1e-9)
    g = setup.arm.with_parameters(setup.initial_estimate).gravity_torque(setup.q0)
    assert np.allclose(taus[-1], g, atol=1e-8)  # it reached the estimate's gravity


def test_gains_refuse_bad_limits_and_modes() -> None:
    from ilc_pin.control.gains import ControllerGains

    for bad, match in [
        (dict(gravity="firmware"), "gravity must be one of"),
        (dict(torque_rate_limit=-1.0), "torque_rate_limit must be a positive"),
        (dict(torque_rate_limit="fast"), "torque_rate_limit must be numbers"),
    ]:
        with pytest.raises(InputError, match=match):
            ControllerGains(**bad)
    with pytest.raises(InputError, match="3 entries for 7 joints"):
        ControllerGains(torque_rate_limit=[1.0, 2.0, 3.0]).rate_limits(7)


def test_a_late_tick_moves_the_torque_no_further_than_an_on_time_one(panda) -> None:
    """The robot compares consecutive commands at its own cycle: the bound is limit / rate."""
    setup = with_gains(panda, torque_rate_limit=200.0)
    c = setup.controller()
    c.start(setup.q0, np.zeros(7), setup.reference.at(np.array([0.06, 0.0, 0.0])))
    previous = np.zeros(7)
    far = setup.q0 + 0.05  # far from where the impedance wants the arm: the law asks for a lot
    for k in range(50):
        tau = c.step(far, np.zeros(7), np.zeros(3), dt=2e-3 if k % 2 else 1e-3)
        assert np.max(np.abs(tau - previous)) <= 200.0 / setup.gains.rate * (1 + 1e-9)
        previous = tau
    assert c.rate_limited


def test_the_first_command_moves_from_the_torque_the_robot_holds(panda) -> None:
    setup = with_gains(panda, torque_rate_limit=100.0)
    held = setup.arm.gravity_torque(setup.q0)  # as a robot's own controller held the arm
    c = setup.controller()
    c.start(setup.q0, np.zeros(7), setup.reference.at(setup.theta0), tau=held)
    assert np.array_equal(c.tau, held)
    tau = c.step(setup.q0, np.zeros(7), np.zeros(3))
    assert np.max(np.abs(tau - held)) <= 100.0 / setup.gains.rate * (1 + 1e-9)
