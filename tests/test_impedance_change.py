"""A target impedance changed between trials: obeyed from the next trial on, with nothing compiled.

On the paper's two-link arm (scenario 1, K_s = 10 N/m) and its reference
closest to the task, the controller learns two trials under A (M_D = 0.1,
C_D = 0.5, G_D = 0.6: Ξ = 3, Ω = 2), then switches to B (C_D = 0.8,
G_D = 1.2: Ξ = 6, Ω = 2). Measured: the third trial's impedance residual
has an RMS of 6.1e-4 N against B and 9.6e-2 N against A (the second
trial's: 1.9e-3 N against A, 1.1e-1 N against B), and a controller
switched to B (or to C: M_D = 0.2, another Ω) runs the trial a fresh one
built with it runs from the same state, to 0 (compiled) and 1.6e-14
relative (Python: the implicit step the switched controller cached in its
last trial, at a period equal to 1e-12 but not bit for bit).
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import ilc_pin.control.law as law
import ilc_pin.sim.compiled_step as compiled_step
import ilc_pin.symbolic.cache as cache
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.control.stability import RINGING, impedance_problem
from ilc_pin.errors import IlcPinError, InputError
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.metrics import impedance_residual
from ilc_pin.sim.rollout import Rollout

ARRAYS = ("x", "xdot", "x_r", "f_ext", "f_measured", "q", "dq", "tau", "eps", "s", "psi")
B = dict(M_D=0.1, C_D=0.8, G_D=1.2)
C = dict(M_D=0.2, C_D=1.4, G_D=2.4)  # Ξ = 4, Ω = 3: another filter step, another M_D⁻¹ too


@pytest.fixture(scope="module")
def setup() -> Setup:
    return build(Scenario.load("paper-s1-ks10"))


@pytest.fixture(scope="module")
def impedance_b() -> TargetImpedance:
    return TargetImpedance.create(**B, dim=2)


def trial(setup: Setup, controller: AdaptiveImpedanceController, engine: str, duration=None):
    """One trial of the scenario at the reference closest to the task."""
    return simulate(
        setup.true_arm,
        controller,
        setup.environment,
        setup.reference.at(setup.neutral_theta()),
        setup.task.duration if duration is None else duration,
        setup.q0,
        task=setup.task,
        sensor=setup.sensor,
        friction=setup.friction,
        engine=engine,
    )


def fresh(setup: Setup, impedance: TargetImpedance) -> AdaptiveImpedanceController:
    return AdaptiveImpedanceController(
        setup.arm, impedance, setup.initial_estimate, setup.gains, origin=setup.origin
    )


def residual_rms(rollout: Rollout, impedance: TargetImpedance) -> float:
    residual = np.linalg.norm(impedance_residual(rollout, impedance), axis=1)
    return float(np.sqrt(np.mean(residual**2)))


def assert_same_trial(a: Rollout, b: Rollout, tol: float = 1e-9) -> None:
    assert (a.status, a.reason) == (b.status, b.reason)
    np.testing.assert_array_equal(a.t, b.t)
    for key in ARRAYS:
        x, y = getattr(a, key), getattr(b, key)
        assert np.max(np.abs(x - y)) <= tol * (1.0 + np.max(np.abs(x))), key
    assert a.T_e == b.T_e or (np.isnan(a.T_e) and np.isnan(b.T_e))


@pytest.mark.parametrize("gains", [B, C], ids=["B", "C"])
@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_a_switched_controller_runs_the_trial_of_a_fresh_one(setup, gains, engine) -> None:
    impedance_b = TargetImpedance.create(**gains, dim=2)
    controller = setup.controller()
    for _ in range(2):  # learn under A: Ψ̂ moves, excitation is reached (T_e = 0.46 s)
        assert trial(setup, controller, engine, duration=1.0).status == "ok"
    assert controller.excitation is not None
    psi, excitation = controller.psi.copy(), controller.excitation
    controller.set_impedance(impedance_b)
    assert controller.impedance is impedance_b
    np.testing.assert_array_equal(controller.psi, psi)  # everything learned carries over
    assert controller.excitation is excitation
    other = fresh(setup, impedance_b)
    other.load_state(controller.export_state())
    np.testing.assert_array_equal(controller.gain_vector, other.gain_vector)
    for P, Q in zip(
        controller.filter_step(controller.dt), other.filter_step(other.dt), strict=True
    ):
        np.testing.assert_array_equal(P, Q)
    switched, built = trial(setup, controller, engine, 1.0), trial(setup, other, engine, 1.0)
    assert switched.status == "ok"
    assert_same_trial(switched, built)


def test_the_trial_after_a_switch_obeys_the_new_impedance(setup, impedance_b) -> None:
    A = setup.impedance
    assert (A.Xi[0, 0], A.Omega[0, 0], impedance_b.Xi[0, 0]) == pytest.approx((3, 2, 6))
    controller = setup.controller()
    before = [trial(setup, controller, "compiled") for _ in range(2)][-1]
    controller.set_impedance(impedance_b)
    after = trial(setup, controller, "compiled")
    assert before.status == after.status == "ok"
    assert residual_rms(before, A) < 5e-3 < 0.05 < residual_rms(before, impedance_b)  # 1.9e-3, 0.11
    assert residual_rms(after, impedance_b) < 2e-3  # 6.1e-4
    assert residual_rms(after, A) > 50 * residual_rms(after, impedance_b)  # 9.6e-2: 160 times
    assert np.max(np.abs(after.x - before.x)) > 0.05  # a stiffer target moves the arm: 8.4 cm


def test_a_switch_compiles_nothing(setup, monkeypatch) -> None:
    controller = setup.controller()
    trial(setup, controller, "compiled", 0.2)  # everything this structure needs is built now
    trial(setup, controller, "python", 0.05)
    controller.start(setup.q0, np.zeros(2), setup.reference.at(setup.neutral_theta()))
    for _ in range(3):
        controller.step(setup.q0, np.zeros(2), np.zeros(2))
    calls = []

    def refuse(name):
        def built(*args, **kwargs):
            calls.append(name)
            raise AssertionError(f"{name} was called after an impedance change")

        return built

    for module, name in [
        (cache, "compile_library"),
        (cache, "load_or_compile"),
        (cache, "built_file"),  # every file written into the cache goes through one of these
        (importlib.import_module("ilc_pin.symbolic.regressors"), "built_file"),
        (compiled_step, "compile_library"),
        (compiled_step, "load_or_compile"),
        (compiled_step, "build_step"),
        (law, "build_tick"),
        (law, "build_update"),
    ]:
        monkeypatch.setattr(module, name, refuse(name))
    for C_D, G_D in ((0.8, 1.2), (1.1, 2.4)):
        controller.set_impedance(TargetImpedance.create(0.1, C_D, G_D, 2))
        assert trial(setup, controller, "compiled", 0.2).status == "ok"
        assert trial(setup, controller, "python", 0.05).status == "ok"
        controller.start(setup.q0, np.zeros(2), setup.reference.at(setup.neutral_theta()))
        for _ in range(3):
            controller.step(setup.q0, np.zeros(2), np.zeros(2))
    assert not calls


def test_a_switch_in_a_fixed_rate_run_ends_it(setup, impedance_b) -> None:
    controller = setup.controller()
    reference = setup.reference.at(setup.neutral_theta())
    controller.start(setup.q0, np.zeros(2), reference)
    for _ in range(3):
        controller.step(setup.q0, np.zeros(2), np.zeros(2))
    controller.set_impedance(impedance_b)
    with pytest.raises(IlcPinError, match="call controller.start"):
        controller.step(setup.q0, np.zeros(2), np.zeros(2))
    other = fresh(setup, impedance_b)
    other.load_state(controller.export_state())
    taus = []
    for c in (controller, other):  # the next run obeys B: as a fresh controller's
        c.start(setup.q0, np.zeros(2), reference)
        taus.append([c.step(setup.q0 + 0.01 * k, np.full(2, 0.1), np.zeros(2)) for k in range(5)])
    np.testing.assert_allclose(taus[0], taus[1], rtol=1e-12, atol=1e-12)


def test_an_impedance_of_another_dimension_is_refused(setup) -> None:
    controller = setup.controller()
    with pytest.raises(InputError) as refused:
        controller.set_impedance(TargetImpedance.create(**B, dim=3))
    assert "\n" not in str(refused.value) and "3-dimensional" in str(refused.value)
    with pytest.raises(InputError, match="TargetImpedance"):
        controller.set_impedance(B)  # type: ignore[arg-type]
    assert controller.impedance is setup.impedance


def test_the_check_accepts_the_paper_impedance(setup) -> None:
    controller = setup.controller()
    assert impedance_problem(setup.impedance, setup.gains) == ""
    assert impedance_problem(setup.impedance, 1000.0) == ""
    assert impedance_problem(setup.impedance, controller, setup.true_arm, setup.q0) == ""
    assert impedance_problem(dict(M_D=0.1, C_D=0.5, G_D=0.6), controller) == ""  # dim: the task's
    assert impedance_problem(dict(B, dim=2), setup.gains) == ""


def test_the_check_refuses_complex_factors(setup) -> None:
    why = impedance_problem(dict(M_D=0.1, C_D=0.3, G_D=0.6, dim=2), setup.gains)  # 9 < 4·6
    assert "no real Ξ, Ω" in why and "\n" not in why
    by_hand = TargetImpedance(**{**vars(setup.impedance), "Omega": np.array([[0, 1], [-1, 0.0]])})
    why = impedance_problem(by_hand, setup.gains)
    assert why.startswith("Omega") and "real and positive" in why


def test_the_check_refuses_an_impedance_too_fast_for_the_rate(setup) -> None:
    fast = dict(M_D=0.001, C_D=3.0, G_D=0.6, dim=2)  # Ξ = 2999.8/s: Ξ dt = 3.0 at 1 kHz
    controller = setup.controller()
    for why in (
        impedance_problem(fast, setup.gains),
        impedance_problem(fast, 1000.0),
        impedance_problem(fast, controller, setup.true_arm, setup.q0),
    ):
        assert "rate Ξ = 3e+03/s" in why and "k·dt/m = 3" in why and "≥ 3000 Hz" in why
        assert "\n" not in why
    assert impedance_problem(fast, 4000.0) == ""  # Ξ dt = 0.75
    assert impedance_problem(fast, 2000.0) == ""  # 1.5: rings, but holds
    assert "k·dt/m = 1.5" in impedance_problem(fast, 2000.0, limit=RINGING)


def test_the_check_refuses_another_dimension(setup) -> None:
    controller = setup.controller()
    why = impedance_problem(TargetImpedance.create(**B, dim=3), controller)
    assert why == "the impedance is 3-dimensional; the controller's task has 2"
    with pytest.raises(InputError, match="dim"):
        impedance_problem(B, 1000.0)
