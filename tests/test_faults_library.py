"""Bad values passed to the library, and numbers that stop being numbers.

Library calls with values of the wrong shape, not finite or out of range
raise one-line ``InputError``s and leave their objects usable. Trials whose
state, force or V is not finite are ``failed`` with a reason, learners never
propose a θ that is not finite, and an environment too stiff for the plant's
RK4 step is refused when the scenario is built.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import ilc_pin
from ilc_pin.errors import InputError, UnstableGains
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario, scenario_names
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.experiment.trials import IDEAL_PERIOD, ideal_rollout
from ilc_pin.learning.learner import Learner
from ilc_pin.learning.loop import learn
from ilc_pin.learning.outcome import TrialOutcome, trial_outcome
from ilc_pin.learning.paper import PaperLearner
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.ideal import integrate_ideal, simulate_ideal
from ilc_pin.sim.trial import Trial
from ilc_pin.trajectory import Bezier, PointToPoint, QuinticBlend


@pytest.fixture(scope="module")
def setup() -> Setup:
    return build(Scenario.load("paper-s1-ks100"))


def one_line(error: pytest.ExceptionInfo) -> str:
    message = str(error.value)
    assert "\n" not in message and message
    return message


# ------------------------------------------------------------ the controller


def test_nan_q_is_refused_and_a_rejected_first_step_leaves_the_run_usable(setup) -> None:
    """A raising first step changes nothing: the next valid step is a fresh run's first step."""
    reference = setup.reference.at(np.array([0.6, 0.4]))
    q, dq, f = setup.q0, np.zeros(2), np.zeros(2)
    controller, fresh = setup.controller(), setup.controller()
    controller.start(q, dq, reference)
    fresh.start(q, dq, reference)
    bad = [
        ((np.array([np.nan, 0.0]), dq, f), r"q \(joint positions\) must be finite, shape \(2,\)"),
        (([1.0, 2.0, 3.0], dq, f), r"q .* must have shape \(2,\); got shape \(3,\)"),
        ((q, [np.inf, 0.0], f), r"dq .* must be finite, shape \(2,\); got \[inf, 0.0\]"),
        ((q, dq, np.zeros(3)), r"f_ext .* must have shape \(2,\); got shape \(3,\)"),
        (("q", dq, f), r"q .* must be 2 numbers"),
    ]
    for args, message in bad:
        with pytest.raises(InputError, match=message) as error:
            controller.step(*args)
        one_line(error)
    # no start() again: the run goes on from its first tick, as the fresh one does
    for k in range(3):
        tau = controller.step(q, dq, f)
        assert np.array_equal(tau, fresh.step(q, dq, f)) and np.all(np.isfinite(tau))
        if k == 1:  # a rejected step in the middle does not count a tick either
            with pytest.raises(InputError, match="q"):
                controller.step(np.array([0.5, np.nan]), dq, f)
    assert controller.t == fresh.t == pytest.approx(2 * controller.dt)
    # a NaN force is a sensor fault, not bad input: held force, finite torque
    tau = controller.step(q, dq, np.array([np.nan, 0.0]))
    assert controller.sensor_fault and np.all(np.isfinite(tau))


def test_tick_refuses_bad_values_before_changing_anything(setup) -> None:
    controller = setup.controller()
    q, dq, zero = setup.q0, np.zeros(2), np.zeros(2)
    controller.reset(q, dq)
    tau = controller.tick(0.0, q, dq, zero, zero)
    before = (controller.t, controller.psi.copy(), controller.x_a.copy())
    for args, message in [
        ((0.001, q, dq, zero, [np.nan, 0.0]), r"x_r \(reference\) must be finite"),
        ((float("nan"), q, dq, zero, zero), r"t \[s\] must be a finite number; got nan"),
        ((-1.0, q, dq, zero, zero), "time went backwards"),
        ((0.001, np.array([np.inf, 0]), dq, zero, zero), "q .* must be finite"),
        ((0.001, q, dq, zero, np.zeros(5)), r"x_r .* must have shape \(2,\)"),
    ]:
        with pytest.raises(InputError, match=message) as error:
            controller.tick(*args)
        one_line(error)
    assert controller.t == before[0]
    assert np.array_equal(controller.psi, before[1]) and np.array_equal(controller.x_a, before[2])
    assert np.all(np.isfinite(controller.tick(0.001, q, dq, zero, zero)))
    assert np.all(np.isfinite(tau))


def test_start_refuses_what_is_no_reference(setup) -> None:
    controller = setup.controller()
    q, dq = setup.q0, np.zeros(2)
    for reference, message in [
        (5.0, "start takes a reference"),
        (lambda t: np.zeros(3), r"must give shape \(2,\) at each time; got \(3,\)"),
        (lambda t: np.array([np.nan, 0.0]), r"not finite at t = 0 s"),
    ]:
        with pytest.raises(InputError, match=message):
            controller.start(q, dq, reference, duration=1.0)
    with pytest.raises(InputError, match=r"give duration= \[s\], or stream x_r"):
        controller.start(q, dq, lambda t: np.zeros(2))  # a plain function has no duration
    with pytest.raises(InputError, match="unknown keep_estimat"):
        controller.start(q, dq, setup.task, keep_estimat=True)

    def late_nan(t: float) -> np.ndarray:  # finite for 2 ticks, then NaN
        return np.zeros(2) if t < 1.5e-3 else np.array([np.nan, 0.0])

    # the whole reference is sampled at start: its NaN is found there, not at a tick
    with pytest.raises(InputError, match=r"reference x_r\(t\) is not finite at t = 0.002 s"):
        controller.start(q, dq, late_nan, duration=0.01)
    controller.start(q, dq)  # a streamed reference: a NaN sample is refused at its step
    controller.step(q, dq, np.zeros(2), x_r=np.zeros(2))
    controller.step(q, dq, np.zeros(2), x_r=np.zeros(2))
    for _ in range(2):  # the tick is not run, nor counted
        with pytest.raises(InputError, match=r"x_r \(reference\) must be finite"):
            controller.step(q, dq, np.zeros(2), x_r=np.array([np.nan, 0.0]))
    assert controller.t == pytest.approx(0.001)
    with pytest.raises(InputError, match="this run has no reference"):
        controller.step(q, dq, np.zeros(2))


def test_controller_construction_refuses_bad_values(setup) -> None:
    arm, imp, pi = setup.arm, setup.impedance, setup.initial_estimate
    with pytest.raises(InputError, match=r"origin must have shape \(2,\)"):
        ilc_pin.AdaptiveImpedanceController(arm, imp, pi, origin=np.zeros(3))
    with pytest.raises(InputError, match="controller rate .* got inf"):
        gains = ilc_pin.ControllerGains(rate=float("inf"))
        ilc_pin.AdaptiveImpedanceController(arm, imp, pi, gains)
    with pytest.raises(ilc_pin.ParameterError, match="must be finite"):
        ilc_pin.AdaptiveImpedanceController(arm, imp, np.full(pi.size, np.nan))
    with pytest.raises(ilc_pin.IlcPinError, match="rate must be positive"):
        ilc_pin.ControllerGains(rate=0.0)
    controller = setup.controller()
    with pytest.raises(InputError, match="psi"):
        controller.load_state(ilc_pin.ControllerState(np.full(controller.r, np.nan)))
    assert np.all(np.isfinite(controller.psi))


# ------------------------------------------------- trials and references


BAD_DURATIONS = [-1.0, 0.0, float("nan"), float("inf"), "4 s", 1e-6]


@pytest.mark.parametrize("duration", BAD_DURATIONS)
def test_bad_durations_are_one_line_everywhere(setup, duration) -> None:
    theta = np.array([0.6, 0.4])
    calls = [
        lambda: simulate(
            setup.true_arm, setup.controller(), None, setup.reference.at(theta), duration, setup.q0
        ),
        lambda: simulate_ideal(setup.impedance, None, setup.task, duration, np.zeros(2)),
        lambda: Trial(
            setup.true_arm,
            setup.controller(),
            setup.environment,
            setup.task,
            duration,
            setup.q0,
            np.zeros(2),
        ),  # fmt: skip
    ]
    if duration != 1e-6:  # a reference may be shorter than one control period
        calls += [
            lambda: Bezier([0, 0], [0, 0.5], 2, duration),
            lambda: PointToPoint([0, 0], [0, 0.5], duration),
            lambda: QuinticBlend([0.05, 0], [0.05, 0], duration),
        ]
    for call in calls:
        with pytest.raises(InputError, match="duration") as error:
            call()
        one_line(error)


def test_bad_start_theta_and_trial_values_are_one_line(setup) -> None:
    arm, reference = setup.true_arm, setup.reference
    good = reference.at(np.array([0.6, 0.4]))
    cases = [
        (
            lambda: simulate(arm, setup.controller(), None, good, 1.0, [1.0, 2.0, 3.0]),
            r"q0 .*\(2,\)",
        ),
        (lambda: simulate(arm, setup.controller(), None, good, 1.0, [np.nan, 0]), "q0 .* finite"),
        (lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, [0.0]), r"dq0"),
        (lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, substeps=0), "subst"),
        (lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, substeps=1.5), "sub"),
        (
            lambda: simulate(
                arm, setup.controller(), None, good, 1.0, setup.q0, friction=[1, 2, 3]
            ),
            "friction must be one number or 2",
        ),  # fmt: skip
        (lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, friction=-1), "fric"),
        (
            lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, engine="gpu"),
            "unknown engine",
        ),  # fmt: skip
        (
            lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, backend="x"),
            "unknown backend",
        ),  # fmt: skip
        (
            lambda: simulate(arm, setup.controller(), None, lambda t: [np.nan, 0], 1.0, setup.q0),
            r"reference x_r\(t\) is not finite at t = 0 s",
        ),  # fmt: skip
        (
            lambda: simulate(arm, setup.controller(), None, lambda t: np.zeros(3), 1.0, setup.q0),
            r"must give shape \(2,\)",
        ),  # fmt: skip
        (
            lambda: simulate(arm, setup.controller(), None, good, 1.0, setup.q0, sensor=5),
            "sensor must be a ForceSensor",
        ),
        (lambda: reference.at([np.nan, 1.0]), "θ must be finite"),
        (lambda: reference.at([1.0, 2.0, 3.0]), r"2 parameters: θ must have shape \(2,\)"),
        (lambda: reference.sample(np.zeros(3), np.ones((2, 2, 2))), "θ must have shape"),
        (lambda: simulate_ideal(setup.impedance, None, good, 1.0, np.zeros(3)), r"x0 .*\(2,\)"),
        (lambda: simulate_ideal(setup.impedance, None, good, 1.0, np.zeros(2), dt=0), "dt"),
        (lambda: simulate_ideal(setup.impedance, None, good, 1e9, np.zeros(2)), "at most"),
        (lambda: Bezier([0, 0], [0, 0.5], 1, 4.0), "degree >= 2"),
        (lambda: Bezier([0, np.nan], [0, 0.5], 2, 4.0), "start must be finite"),
        (lambda: PointToPoint([0], [0, 1], 1.0), "one length"),
        (lambda: ilc_pin.Cost(Q=float("nan")), "Q must be finite"),
        (lambda: PaperLearner([np.nan, 1.0]), "theta0 must be finite"),
        (lambda: PaperLearner([1.0], sigma0=float("nan")), "sigma0"),
        (lambda: ilc_pin.TrustRegionLearner([1.0], radius=-1), "radius"),
        (lambda: learn(PaperLearner([1.0]), lambda theta: None, -3), "trials"),
    ]
    for call, message in cases:
        with pytest.raises(InputError, match=message) as error:
            call()
        one_line(error)
    assert issubclass(InputError, ValueError)  # callers that catch ValueError see them too


# ------------------------------------------------------ non-finite numbers


def test_a_diverging_paper_law_fails_its_trials_and_proposes_only_finite_theta(tmp_path) -> None:
    """σ₀ = 1000 on the ideal plant: θ jumps 10⁴ out; those trials fail, the law backs off.

    Before, the law ran on to V = 2e226, then inf with status ``ok``, then
    NaN θ for every trial after.
    """
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.trials": 24, "learning.plant": "ideal", "learning.learner": "paper",
           "learning.sigma0": 1000.0}
    )  # fmt: skip
    result = run(scenario, tmp_path / "run", workers=1)
    trials = result.summary["trials"]
    assert len(trials) == 24
    thetas = np.array([t["theta"] for t in trials])
    assert np.all(np.isfinite(thetas))
    failed = [t for t in trials if t["status"] == "failed"]
    assert len(failed) >= 8 and all(t["V"] is None for t in failed)
    for t in failed:
        assert re.search(r"the state diverged at t = \d\.\d{3} s: .* non-finite", t["reason"])
    # the region is 10³ × the arm's 0.9 m reach; θ far beyond it fails before 1.5 s
    assert all(np.max(np.abs(t["theta"])) > 1700 for t in failed)
    ok = [t for t in trials if t["status"] == "ok"]
    assert len(ok) >= 3 and all(np.isfinite(t["V"]) for t in ok)  # it backed off to θ that run
    json.dumps(result.summary, allow_nan=False)
    for rollout in result.rollouts:
        if rollout.status == "failed":
            assert len(rollout.t) < 1501  # stopped early, not integrated to 1e226
    assert result.history.stopped == ""


def test_an_infinite_force_fails_the_arm_trial_instead_of_reaching_the_controller(setup) -> None:
    """The plant turns an inf force into an inf velocity: failed at that tick, no InputError."""

    def field(x: np.ndarray, xdot: np.ndarray, t: float) -> np.ndarray:
        return np.array([np.inf, 0.0]) if t >= 0.3 else np.zeros(2)

    controller = setup.controller()
    before = controller.psi.copy()
    reference = setup.reference.at(np.array([0.6, 0.4]))
    rollout = simulate(setup.true_arm, controller, field, reference, 0.5, setup.q0)
    assert rollout.status == "failed" and rollout.reason.startswith("t = 0.300 s: the state")
    assert len(rollout.t) == 301 and np.all(np.isfinite(rollout.tau[:-1]))
    assert np.array_equal(controller.psi, before)  # nothing of it leaks into the estimate


def test_a_v_that_overflows_is_a_failed_trial(setup) -> None:
    """A reference 10¹⁶⁰ m out on the ideal plant: the state is finite, V = ∫x² is not."""
    theta = np.array([1e160, 0.0])
    rollout = simulate_ideal(
        setup.impedance, None, setup.reference.at(theta), 1.0, np.zeros(2), task=setup.task
    )
    assert rollout.status == "ok" and np.all(np.isfinite(rollout.x))
    outcome = trial_outcome(theta, rollout, setup.cost)
    assert not outcome.feasible and outcome.value == np.inf
    assert rollout.status == "failed" and rollout.reason.startswith("V is not finite")
    broken = simulate_ideal(setup.impedance, None, setup.task, 1.0, np.zeros(2))
    broken.x[500:] = np.nan
    assert not trial_outcome(np.zeros(2), broken, setup.cost).feasible
    assert broken.reason == "the state became non-finite at t = 0.500 s"


def test_the_paper_law_stops_rather_than_propose_an_infinite_theta(setup) -> None:
    told: list[np.ndarray] = []

    def evaluate(theta: np.ndarray) -> TrialOutcome:
        told.append(theta)
        return trial_outcome(
            theta, ideal_rollout(setup, setup.environment, theta, 1e-3), setup.cost
        )

    learner = PaperLearner(setup.theta0, sigma0=1e308)  # σ₀ V overflows
    history = learn(learner, evaluate, 10)
    assert len(told) == 1 and np.all(np.isfinite(told))
    assert "not finite" in history.stopped and history.stopped == learner.stop_reason


def test_the_loop_never_runs_a_non_finite_theta() -> None:
    class Broken(Learner):
        def propose(self) -> np.ndarray:
            return np.array([[np.nan]])

        def _update(self, outcomes: list[TrialOutcome]) -> None:
            pass

    ran: list[np.ndarray] = []
    history = learn(Broken(np.zeros(1)), lambda theta: ran.append(theta), 5)  # type: ignore
    assert not ran and not history.outcomes and "not finite" in history.stopped


# -------------------------------------------------- stiffness and RK4 steps


def raw_cost(setup: Setup, substeps: int) -> float:
    """V at θ₀ integrated without any check (the integrator itself), on the ideal plant."""
    m = setup.arm.task_dim
    t, x, _, _, f = integrate_ideal(
        setup.impedance, setup.environment, setup.reference.at(setup.theta0).sample,
        setup.task.duration, np.zeros(m), dt=IDEAL_PERIOD, substeps=substeps,
    )  # fmt: skip
    return setup.cost.evaluate(t, x, setup.task.sample(t), f).total


def test_an_environment_too_stiff_for_rk4_is_refused_with_the_substeps_that_hold() -> None:
    paper = Scenario.load("paper-s1-ks100")
    ideal = paper.with_overrides(**{"environment.stiffness": 1e12, "learning.plant": "ideal"})
    with pytest.raises(UnstableGains) as error:
        build(ideal)
    message = one_line(error)
    for fragment in ("stiffness = 1e+12 N/m", "ω·h = 3.16e+03", "≈ 2.8", "[learning] substeps",
                     "to ≥ 4542", "lower the stiffness to ≤ 4.85e+04 N/m"):  # fmt: skip
        assert fragment in message, fragment
    with pytest.raises(UnstableGains, match=r"apparent mass .* raise \[plant\] substeps"):
        build(paper.with_overrides(**{"environment.stiffness": 1e12}))

    # the soft toy at 10⁶ N/m (M_D = 1 kg, ω = 1000 rad/s): ω·h = 1 at 1 substep
    toy = Scenario.load("paper-experiment").with_overrides(
        **{"learning.plant": "ideal", "environment.stiffness": 1e6, "environment.damping": 0.0}
    )
    with pytest.raises(UnstableGains, match="ω·h = 1 .* to ≥ 2,") as error:
        build(toy)
    passing = build(toy.with_overrides(**{"learning.substeps": 2}))
    refused = raw_cost(passing, 1)  # what the refused step would have given
    at_2, at_4 = raw_cost(passing, 2), raw_cost(passing, 4)
    assert abs(refused - at_2) / at_2 > 0.02  # outside the safe step, V depends on it (3.4 %)
    assert abs(at_2 - at_4) / at_4 < 0.01  # inside, halving the step moves V by 0.64 %
    rollout = ideal_rollout(passing, passing.environment, passing.theta0, IDEAL_PERIOD)
    assert rollout.status == "ok" and rollout.cost(passing.cost).total == pytest.approx(at_2)
    with pytest.raises(UnstableGains, match="substeps"):  # the library refuses it too
        simulate_ideal(passing.impedance, passing.environment, passing.task, 1.0, np.zeros(2),
                       substeps=1)  # fmt: skip


def test_every_shipped_scenario_builds_on_both_plants() -> None:
    for name in scenario_names():
        for plant in ("arm", "ideal"):
            build(Scenario.load(name).with_overrides(**{"learning.plant": plant}))
