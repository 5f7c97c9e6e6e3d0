"""The adaptive impedance controller: its algebra, and the properties the paper proves."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PAPER_GRAVITY, load_arm, relative_error

import ilc_pin
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.gains import ControllerGains
from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.environments import DivergentField, NoEnvironment, Wall
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.ideal import simulate_ideal
from ilc_pin.symbolic.regressors import regressors

Q0 = np.array([np.pi / 3, -2 * np.pi / 3])  # paper §V.A


def paper_task(t: float) -> np.ndarray:
    """x_t = t²/16 · [0, 0.5] (eq. 43), also the reference with θ = 0."""
    return t**2 / 16 * np.array([0.0, 0.5])


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(a) ** 2, axis=1))))


@pytest.fixture(scope="module")
def paper_impedance() -> TargetImpedance:
    return TargetImpedance.create(0.1, 0.5, 0.6, 2)  # eq. (44)


def two_link_controller(two_link, impedance, scale=1.0, **gains) -> AdaptiveImpedanceController:
    """The paper's controller on the paper's arm: K₁ = 1 N·s/m and Γ⁻¹ = 1 unless given (§V.A)."""
    return AdaptiveImpedanceController(
        two_link,
        impedance,
        two_link.estimated_parameters(scale=scale),
        ControllerGains(**{"K1": 1.0, "adaptation": 1.0, **gains}),
        origin=two_link.task_position(Q0),
    )


# ----------------------------------------------------------------- algebra


def test_square_jacobian_reduces_to_paper_eq_27(two_link, paper_impedance) -> None:
    """τ = Jᵀ u with u = −f − K₁ε + Y_x(ẋ_e, x_e) Ψ̂ (eq. 27), Y_x by the task regressor."""
    K1 = 2.5
    ctrl = two_link_controller(two_link, paper_impedance, scale=0.7, K1=K1)
    pi_hat = two_link.estimated_parameters(scale=0.7)
    reg = regressors(two_link)
    imp = paper_impedance
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = np.array([rng.uniform(-1, 1), rng.uniform(0.5, 2.5)])  # away from q₂ = 0
        dq, f, x_r, x_a = rng.normal(size=(4, 2))
        ctrl.reset(q, dq)
        ctrl.x_a = x_a
        tau = ctrl.tick(0.0, q, dq, f, x_r)
        # the paper's operational-space quantities, from Pinocchio's kinematics
        x = two_link.task_position(q) - ctrl.origin
        J = two_link.task_jacobian(q)
        xdot = J @ dq
        eps = xdot + imp.Xi @ x - x_a  # eq. (18)
        x_e = x_a - imp.Xi @ x
        xdot_a = -imp.Omega @ x_a + imp.G_prime @ x_r + imp.F_prime @ f  # eq. (16), corrected
        xdot_e = xdot_a - imp.Xi @ xdot
        u = -f - K1 * eps + reg.task(q, dq, xdot_e, x_e) @ pi_hat  # eq. (27)
        assert relative_error(ctrl.eps, eps) < 1e-10
        assert relative_error(J @ ctrl.s, eps) < 1e-10  # J s = ε
        assert relative_error(tau, J.T @ u) < 1e-8


def test_reference_acceleration_is_exact_time_derivative() -> None:
    """q̈_r = d/dt q̇_r along (q̇, ẋ_a), by central differences, on the redundant Panda."""
    arm = load_arm("panda")
    imp = TargetImpedance.create(1.0, 40.0, 300.0, 3)
    ctrl = AdaptiveImpedanceController(arm, imp, arm.estimated_parameters(0.8))
    f = ctrl.tick_function
    rng = np.random.default_rng(1)
    q = np.array([0.1, -0.6, 0.2, -2.0, 0.1, 1.4, 0.5])
    dq, q_rest = rng.normal(size=(2, 7))
    force, x_r, x_a, origin = rng.normal(size=(4, 3))
    args = dict(
        f=force, x_r=x_r, origin=origin, psi=ctrl.psi, q_rest=q_rest, gains=ctrl.gain_vector
    )
    out = f(q=q, dq=dq, x_a=x_a, **args)
    dx_a = np.array(out["dx_a"]).ravel()
    h = 1e-6
    plus = f(q=q + h * dq, dq=dq, x_a=x_a + h * dx_a, **args)
    minus = f(q=q - h * dq, dq=dq, x_a=x_a - h * dx_a, **args)
    fd = (np.array(plus["qdot_r"]) - np.array(minus["qdot_r"])).ravel() / (2 * h)
    assert relative_error(np.array(out["qddot_r"]).ravel(), fd) < 1e-6
    J = np.array(out["J"])
    assert relative_error(J @ np.array(out["s"]).ravel(), np.array(out["eps"]).ravel()) < 1e-10


def test_bad_inputs_are_reported(two_link, paper_impedance) -> None:
    with pytest.raises(ilc_pin.ParameterError, match="20 entries .* or 6"):
        AdaptiveImpedanceController(two_link, paper_impedance, np.ones(7))
    with pytest.raises(ilc_pin.IlcPinError, match="3-dimensional but the arm's task 'xy'"):
        AdaptiveImpedanceController(
            two_link, TargetImpedance.create(1, 11, 30, 3), two_link.inertial_parameters()
        )
    ctrl = two_link_controller(two_link, paper_impedance)
    ctrl.tick(0.5, Q0, np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ilc_pin.IlcPinError, match="time went backwards"):
        ctrl.tick(0.4, Q0, np.zeros(2), np.zeros(2), np.zeros(2))


# ---------------------------------------------------------- closed loop


def test_exact_parameters_follow_the_ideal_impedance(two_link, paper_impedance) -> None:
    """Paper Scenario 1 (K_s = 100, θ = 0): the arm tracks the ideal plant within 2 mm RMS."""
    env = DivergentField([-0.1, 0.25], 0.3, 100.0)
    ctrl = two_link_controller(two_link, paper_impedance, scale=1.0)
    arm_run = simulate(two_link, ctrl, env, paper_task, 4.0, Q0, task=paper_task)
    ideal = simulate_ideal(paper_impedance, env, paper_task, 4.0, np.zeros(2), task=paper_task)
    assert not arm_run.failed and len(arm_run.t) == len(ideal.t) == 4001
    assert rms(arm_run.x - ideal.x) < 2e-3
    assert np.abs(arm_run.f_ext).max() > 2.0  # the field acts: K_s (r₀ − r) ≈ 3 N at the start
    # the cost of the arm's trial is close to the ideal one
    cost = ilc_pin.cost.Cost(1.0, 1.0)
    assert arm_run.cost(cost).total == pytest.approx(ideal.cost(cost).total, rel=0.05)


def test_adaptation_from_half_the_parameters(two_link, paper_impedance) -> None:
    """Start from 0.5 π with gravity on: the second trial's ε RMS is below 1e-2."""
    env = DivergentField([-0.1, 0.25], 0.3, 100.0)
    ctrl = two_link_controller(two_link, paper_impedance, scale=0.5, adaptation=10.0)
    first = simulate(two_link, ctrl, env, paper_task, 4.0, Q0, task=paper_task)
    second = simulate(two_link, ctrl, env, paper_task, 4.0, Q0, task=paper_task)
    assert not first.failed and not second.failed
    assert rms(first.eps) > 1e-2  # the first trial really had something to learn
    assert rms(second.eps) < 1e-2
    assert np.array_equal(second.psi[0], first.psi[-1])  # the estimate carried over


def exciting_reference(t: float) -> np.ndarray:
    return np.array([0.15 * np.sin(2.1 * t), 0.12 * (1 - np.cos(3.3 * t))])


def test_lyapunov_function_does_not_increase_in_free_space(two_link, paper_impedance) -> None:
    """L = ½ sᵀMs + ½ Ψ̃ᵀΓΨ̃ is non-increasing up to integration error (eq. 36–37).

    The controller is sampled with a zero-order hold, so L can rise by an
    amount that vanishes with the control period: at 4 kHz the largest rise
    is a small fraction of L(0), and at 1 kHz it is several times larger.
    """
    rises = {}
    for rate in (1000.0, 4000.0):
        ctrl = two_link_controller(two_link, paper_impedance, scale=0.5, adaptation=10.0, rate=rate)
        run = simulate(
            two_link,
            ctrl,
            NoEnvironment(2),
            exciting_reference,
            3.0,
            Q0,
            substeps=4000 // int(rate),
        )
        L = run.lyapunov.sum(axis=1)
        assert not run.failed and L[0] > 0.1
        rises[rate] = np.diff(L).max() / L[0]
        assert L[-1] < 0.2 * L[0]
    assert rises[4000.0] < 5e-5
    assert rises[1000.0] > 4 * rises[4000.0]


def test_composite_learning_converges_and_needs_the_prediction_error(
    two_link, paper_impedance
) -> None:
    """After T_e the estimate converges to the true base parameters (< 5 %), not without K₂."""
    psi_true = regressors(two_link).base.project(two_link.inertial_parameters())
    errors = {}
    for K2 in (1.0, 0.0):
        ctrl = two_link_controller(two_link, paper_impedance, scale=0.5, adaptation=10.0, K2=K2)
        run = simulate(
            two_link, ctrl, NoEnvironment(2), exciting_reference, 6.0, Q0, record_lyapunov=False
        )
        assert not run.failed
        error = np.linalg.norm(run.psi - psi_true, axis=1) / np.linalg.norm(psi_true)
        errors[K2] = error[-1]
        assert 0 < run.T_e < 2.0  # interval excitation is reached in both runs
        if K2 > 0:
            at_excitation = error[int(run.T_e / ctrl.dt)]
            assert at_excitation > 0.3  # the gradient term alone had not found Ψ by T_e
            # readable state: λ_min(Q_e) passed the threshold, and e_p = Q_e Ψ̂ − r_e is
            # Q_e Ψ̃ up to the filters' discretisation, so it shrank with Ψ̃
            assert ctrl.learning.level >= ctrl.gains.excitation_threshold
            Q_e = ctrl.excitation.Q_e
            start = Q_e @ (run.psi[0] - psi_true)
            e_p = ctrl.learning.prediction_error(ctrl.psi)
            assert np.linalg.norm(e_p) < 0.1 * np.linalg.norm(start)
    assert errors[1.0] < 0.05
    assert errors[0.0] > 0.3


def null_space_drift(arm: ilc_pin.Arm, run, q_rest: np.ndarray) -> float:
    """Largest |N (q − q_rest)| over the trial, N the Moore–Penrose null-space projector."""
    worst = 0.0
    for q in run.q[::50]:
        J = arm.task_jacobian(q)
        N = np.eye(arm.nv) - np.linalg.pinv(J) @ J
        worst = max(worst, float(np.linalg.norm(N @ (q - q_rest))))
    return worst


def pressing_reference(m: int):
    def reference(t: float) -> np.ndarray:
        x = np.zeros(m)
        s = min(t / 2.0, 1.0)
        x[0] = 0.08 * (10 * s**3 - 15 * s**4 + 6 * s**5)  # 3 cm into a wall 5 cm ahead
        x[2] = 0.03 * np.sin(1.5 * t)
        return x

    return reference


@pytest.mark.parametrize(
    ("key", "q0", "adaptation"),
    [
        ("panda", [0, -0.785, 0, -2.356, 0, 1.571, 0.785], 10.0),
        ("ur5", [0.0, -1.2, 1.5, -1.9, -1.57, 0.0], 50.0),
    ],
)
def test_arm_follows_reference_while_pressing_a_wall(key, q0, adaptation) -> None:
    """Panda (xyz, redundant, null-space posture) and UR5 (pose): ε RMS < 1e-2 once adapted."""
    arm = load_arm(key)
    q0 = np.array(q0)
    m = arm.task_dim
    imp = TargetImpedance.create(1.0, 40.0, 300.0, m)
    wall = Wall([0.05, 0.0, 0.0], [-1.0, 0.0, 0.0], stiffness=2000.0, damping=10.0)
    ctrl = AdaptiveImpedanceController(
        arm,
        imp,
        arm.estimated_parameters(scale=0.5, spread=0.2, seed=1),
        ControllerGains(adaptation=adaptation, K1=10.0),
        origin=arm.task_position(q0),
    )
    reference = pressing_reference(m)
    simulate(arm, ctrl, wall, reference, 4.0, q0, record_lyapunov=False)
    run = simulate(arm, ctrl, wall, reference, 4.0, q0, record_lyapunov=False)
    assert not run.failed
    assert rms(run.eps) < 1e-2
    pressing = run.f_ext[:, 0] < -1.0
    assert pressing.mean() > 0.3  # in contact, pushed back by the wall, for much of the trial
    assert run.x[:, 0].max() < 0.05 + 0.01  # the wall stops it within a centimetre
    if arm.is_redundant:
        assert null_space_drift(arm, run, q0) < 0.05  # [rad], the stated posture bound


def test_saturation_is_applied_and_recorded(paper_impedance) -> None:
    arm = ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=PAPER_GRAVITY)
    arm.model.effortLimit[:] = 20.0  # below what gravity needs at q(0)
    ctrl = two_link_controller(arm, paper_impedance)
    run = simulate(arm, ctrl, NoEnvironment(2), paper_task, 0.5, Q0, record_lyapunov=False)
    assert run.saturated.any()
    assert np.abs(run.tau).max() <= 20.0 + 1e-12


def test_the_estimate_does_not_adapt_on_ticks_clipped_at_the_effort_limits(paper_impedance):
    """Eq. (34) assumes the law's torque is applied; a clipped one is not, and the error it
    leaves is no parameter error (a Doosan M0609 at placeholder 30 N·m limits drove its estimate
    from 53 % to 2136 % off over four trials). Before T_e, Ψ̂ moves only by eq. (34)."""
    arm = ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=PAPER_GRAVITY)
    for limit, clipped in ((10.0, True), (150.0, False)):  # 10 N·m: below gravity at q(0)
        arm.model.effortLimit[:] = limit
        ticked, stepped = (two_link_controller(arm, paper_impedance, 0.5) for _ in range(2))
        ticked.reset(Q0, np.zeros(2), 0.0)
        stepped.start(Q0, np.zeros(2), None)
        psis, saturated = [ticked.psi.copy()], []
        for k in range(300):  # held at q(0): the law pulls towards the task, gravity down
            x_r = paper_task(k * ticked.dt)
            tau = ticked.tick(k * ticked.dt, Q0, np.zeros(2), np.zeros(2), x_r)
            assert np.allclose(stepped.step(Q0, np.zeros(2), np.zeros(2), x_r=x_r), tau,
                               rtol=1e-9, atol=1e-9)  # fmt: skip
            assert np.allclose(stepped.psi, ticked.psi, rtol=1e-9, atol=1e-12)
            saturated.append(ticked.saturated)
            psis.append(ticked.psi.copy())
        assert ticked.excitation is None  # before T_e: eq. (34) alone moves the estimate
        # the rate of a clipped tick k moves nothing over the period after it (k + 1 → k + 2)
        frozen = [np.array_equal(psis[k + 2], psis[k + 1]) for k in range(299) if saturated[k]]
        assert (sum(saturated) > 250 and all(frozen)) if clipped else not any(saturated)
        assert clipped or not np.array_equal(psis[-1], psis[0])  # unclipped ticks adapt


def test_failed_trial_keeps_partial_record_and_restores_estimate(two_link, paper_impedance):
    """A reference far out of reach (θ₀ = [5, 3] of the paper) fails; nothing leaks.

    With the estimate unbounded or bounded the arm leaves its joint limits. (The
    bounded run used to reach the estimate's bound and run on, degraded: its
    estimate diverged on the ticks its torque was clipped, 24 % of them, on
    which it no longer adapts.)
    """
    ctrl = two_link_controller(
        two_link, paper_impedance, scale=0.5, adaptation=10.0, estimate_radius=1e12
    )

    def out_of_reach(t: float) -> np.ndarray:
        return (t / 2 - t**2 / 8) * np.array([5.0, 3.0]) + paper_task(t)  # eq. (42)

    before = ctrl.psi.copy()
    run = simulate(two_link, ctrl, NoEnvironment(2), out_of_reach, 4.0, Q0)
    assert run.failed and "t = " in run.reason
    assert 1 < len(run.t) < 4001 and len(run.q) == len(run.t)
    assert np.array_equal(ctrl.psi, before) and np.all(np.isfinite(ctrl.psi))
    good = simulate(two_link, ctrl, NoEnvironment(2), paper_task, 1.0, Q0)
    assert not good.failed and np.all(np.isfinite(good.psi))
    bounded = two_link_controller(two_link, paper_impedance, scale=0.5, adaptation=10.0)
    run = simulate(two_link, bounded, NoEnvironment(2), out_of_reach, 2.0, Q0)
    assert run.failed and "joint 'joint2' left its limits" in run.reason
    assert run.saturated.mean() > 0.2 and np.array_equal(bounded.psi, bounded.psi_initial)


def test_the_tick_is_compiled_only_for_a_controller_ticked_many_times(tmp_path, monkeypatch):
    """The compiled loop asks one Python tick per trial: the tick library is never built for it.

    A controller ticked from Python builds it after ``TICKS_BEFORE_COMPILING``
    ticks in the virtual machine, the two give the same torques bit for bit,
    and a controller made after it uses the compiled tick from its first tick.
    """
    from ilc_pin.control import law

    monkeypatch.setenv("ILC_PIN_CACHE", str(tmp_path))
    arm = ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=(0.0, -9.81, 0.0))
    impedance = TargetImpedance.create(0.1, 0.5, 0.6, 2)
    ticks = lambda: sorted(p.name for p in tmp_path.rglob("controller_tick*.so"))  # noqa: E731
    fast = two_link_controller(arm, impedance, scale=0.5)
    run = simulate(arm, fast, NoEnvironment(2), paper_task, 0.5, Q0, engine="compiled")
    assert not run.failed and ticks() == []
    assert law.TICKS_BEFORE_COMPILING < 100
    with monkeypatch.context() as never:
        never.setattr(law, "TICKS_BEFORE_COMPILING", 10**6)
        again = two_link_controller(arm, impedance, scale=0.5)
        in_vm = simulate(arm, again, NoEnvironment(2), paper_task, 0.1, Q0, engine="python")
    assert ticks() == []  # 100 ticks, all in the virtual machine
    slow = two_link_controller(arm, impedance, scale=0.5)
    reference = simulate(arm, slow, NoEnvironment(2), paper_task, 0.1, Q0, engine="python")
    assert len(ticks()) == 1  # built once its 100 ticks passed the threshold
    later = two_link_controller(arm, impedance, scale=0.5)
    later.reset(Q0, np.zeros(2))
    later.tick(0.0, Q0, np.zeros(2), np.zeros(2), np.zeros(2))
    assert later._tick._compiled is None  # the compiled tick from the first one on
    assert np.array_equal(in_vm.tau, reference.tau) and np.array_equal(in_vm.q, reference.q)
