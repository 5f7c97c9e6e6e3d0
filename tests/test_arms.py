"""ilc-pin on public descriptions of real arms it was not written for (tests/data/arms).

Every arm in ``arms.toml`` is loaded with no options at all: the default
end-effector frame must be the arm's tool, the regressors must reproduce
Pinocchio's dynamics, and on every one panda-wall and the generic scenario
must run at 1 kHz with default gains, the generic one learning. The arms that
cannot be controlled are refused in one line that says why.
"""

from __future__ import annotations

import json
import logging
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import random_states, relative_error

import ilc_pin
from ilc_pin.app.cli import main
from ilc_pin.control.adaptation import SAMPLES
from ilc_pin.control.stability import (
    ADAPTATION_UNSTABLE,
    adaptation_margin,
    check_sampled_stability,
    damping_matrices,
    generalized_eigh,
    sampled_margin,
)
from ilc_pin.errors import UnstableGains
from ilc_pin.experiment.generic import generic_scenario
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.symbolic.regressors import regressors

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ARMS = Path(__file__).parent / "data" / "arms"
MANIFEST = tomllib.loads((ARMS / "arms.toml").read_text())
LOADABLE = [name for name, entry in MANIFEST.items() if "refused" not in entry]
REFUSED = [name for name, entry in MANIFEST.items() if "refused" in entry]


def load(name: str, **options) -> ilc_pin.Arm:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # estimated efforts are tested on their own
        return ilc_pin.Arm.from_urdf(ARMS / f"{name}.urdf", **options)


def generic(name: str, **overrides) -> Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Scenario.from_dict(generic_scenario(str(ARMS / f"{name}.urdf"), **overrides))


@pytest.mark.parametrize("name", LOADABLE)
def test_arm_loads_as_its_tool_and_regressors_match_pinocchio(name: str) -> None:
    """Y(q, q̇, w, a) π = M a + C(q, q̇) w + G against CRBA, Coriolis and RNEA; M̂ by momentum."""
    entry = MANIFEST[name]
    arm = load(name)
    assert arm.ee_frame == entry["ee_frame"]
    assert arm.nv == entry["joints"]
    assert np.all(arm.effort_limit > 0) and np.all(np.isfinite(arm.effort_limit))
    reg = regressors(arm, backend="vm")
    pi = arm.inertial_parameters()
    psi = reg.base.project(pi)
    for q, v, w, a in random_states(arm, count=8):
        M, C, G = arm.mass_matrix(q), arm.coriolis_matrix(q, v), arm.gravity_torque(q)
        expected = M @ a + C @ w + G
        assert relative_error(reg.slotine_li(q, v, w, a) @ pi, expected) < 1e-9
        assert relative_error(reg.slotine_li_base(q, v, w, a) @ psi, expected) < 1e-9
        assert relative_error(reg.slotine_li(q, v, v, a) @ pi, arm.inverse_dynamics(q, v, a)) < 1e-9
        assert relative_error(reg.mass_matrix(q, psi), M) < 1e-9


@pytest.mark.parametrize("name", REFUSED)
def test_an_arm_that_cannot_be_controlled_is_refused_in_one_line(name: str) -> None:
    with pytest.raises(ilc_pin.ModelError) as info:
        load(name)
    message = str(info.value)
    assert MANIFEST[name]["refused"] in message and "\n" not in message
    assert "<inertial>" in message  # and what to do about it


def test_a_refused_joint_can_be_locked_away() -> None:
    """Gen3 lite's J5 moves no mass; with it locked the 5 others are a controllable arm."""
    arm = load("gen3_lite", ee_frame="DUMMY", lock=["J5"])
    assert arm.nv == 5 and "J5" in arm.locked_joints
    q = arm.random_configuration(np.random.default_rng(0))
    assert np.linalg.eigvalsh(arm.mass_matrix(q))[0] > 0


def test_default_start_is_inside_the_limits_and_holdable() -> None:
    """The chosen q0 of every arm: within limits, gravity within effort, away from singularity."""
    for name in LOADABLE:
        data = generic_scenario(str(ARMS / f"{name}.urdf"))
        arm = load(name)
        q0 = np.array(data["arm"]["q0"])
        assert np.all(q0 >= arm.lower_limit) and np.all(q0 <= arm.upper_limit), name
        assert np.all(np.abs(arm.gravity_torque(q0)) < arm.effort_limit), name
        J = arm.task_jacobian(q0)
        assert np.sqrt(np.linalg.det(J @ J.T)) > 1e-6, name


@pytest.mark.parametrize("name", LOADABLE)
def test_the_shipped_3d_scenario_and_the_bare_urdf_run_on_every_arm(
    name: str, tmp_path: Path, capsys
) -> None:
    """``run panda-wall --urdf ARM`` (the README's one-liner) and ``run --urdf ARM``, 3 trials.

    At 1 kHz with the default gains, no trial fails: the scenario's gains
    travel to every arm (light wrists, 7 joints, 4.9 t, hobby servos, no
    efforts, fingers, placeholders). The bare ``--urdf`` (the generic
    scenario) ends at least 20 % below its first V within the 3 trials
    (bench/bench_any_arm.py runs 8 on any arms).
    """
    urdf = str(ARMS / f"{name}.urdf")
    commands = {
        "panda-wall": ["run", "panda-wall", "--urdf", urdf],
        "generic": ["run", "--urdf", urdf],
    }
    for what, argv in commands.items():
        out = tmp_path / what
        options = ["--trials", "3", "--workers", "1", "--no-plots", "--no-viewer-html"]
        code = main([*argv, *options, "--out", str(out)])
        printed = capsys.readouterr()
        assert code == 0, (what, printed.out[-2000:], printed.err[-2000:])
        summary = json.loads((out / "summary.json").read_text())
        trials = summary["trials"]
        assert [t["status"] for t in trials] == ["ok"] * 3, (what, [t["reason"] for t in trials])
        assert not any(trials[0]["theta"]) and "rate" not in summary["config"].get("controller", {})
        if what == "generic":
            V = np.array([t["V"] for t in trials])
            assert V.min() < 0.8 * V[0], V


def test_light_wrist_adaptation_holds_from_a_perfect_estimate() -> None:
    """UR5e from its true parameters, free space: the scaled Γ⁻¹ leaves the wrist still.

    With one scalar Γ⁻¹ = 1 the adaptation of wrist_3's 1.3e-4 kg·m² spins it
    at > 0.1 rad/s within 0.2 s; scaled per parameter it stays below 1e-3 rad/s.
    """
    speeds = {}
    for label, controller in (("scalar", {"adaptation": 1.0}), ("scaled", {})):
        perfect = {"arm.estimate_scale": 1.0, "arm.estimate_spread": 0.0}
        scenario = generic("ur5e").with_overrides(**perfect)
        data = {**scenario.data, "environment": {"type": "none"}, "controller": controller}
        setup = build(Scenario.from_dict(data))
        rollout = ilc_pin.simulate(
            setup.true_arm, setup.controller(), setup.environment,
            setup.reference.at(setup.theta0), 0.2, setup.q0, task=setup.task,
            record_lyapunov=False, engine="python",
        )  # fmt: skip
        assert not rollout.failed
        speeds[label] = float(np.abs(rollout.dq[:, -1]).max())
    assert speeds["scalar"] > 0.1 and speeds["scaled"] < 1e-3, speeds


def test_scaled_adaptation_puts_every_direction_at_the_chosen_rate() -> None:
    """diag(Γ⁻¹ E[Yᵀ M⁻¹ Y]) ≈ γ on states the scaling never saw (other seed, true M)."""
    arm = load("ur5e")
    setup = build(generic("ur5e"))
    controller = setup.controller()
    gamma, reg = controller.gains.adaptation_rate, controller.reg
    rng = np.random.default_rng(123)
    sensitivity = np.zeros(reg.n_base)
    for _ in range(200):
        q = arm.random_configuration(rng)
        v, vr, ar = rng.normal(size=(3, arm.nv))
        Y = reg.slotine_li_base(q, v, vr, ar)
        sensitivity += np.einsum("ki,ki->i", Y, np.linalg.solve(arm.mass_matrix(q), Y)) / 200
    rates = controller.adaptation * sensitivity
    live = sensitivity > 1e-9 * sensitivity.max()
    assert np.all(rates[live] > 0.5 * gamma) and np.all(rates[live] < 2 * gamma), rates
    spread = controller.adaptation.max() / controller.adaptation.min()
    assert spread > 1e3  # one scalar would have been wrong by this much somewhere


def test_the_sampled_modes_solve_the_generalized_eigenproblem() -> None:
    """``D v = μ M v`` on the UR5e at q0: residual, M-orthonormality, and scipy's eigenvalues."""
    import scipy.linalg

    setup = build(generic("ur5e"))
    controller, M = setup.controller(), setup.true_arm.mass_matrix(setup.q0)
    parts = damping_matrices(controller, setup.q0)
    D = parts["K1"] + parts["null_damping"]
    mu, V = generalized_eigh(D, M)
    assert np.allclose(D @ V, M @ V * mu, atol=1e-10 * np.abs(D).max())
    assert np.allclose(V.T @ M @ V, np.eye(len(mu)), atol=1e-10)
    assert np.allclose(mu, scipy.linalg.eigh(D, M, eigvals_only=True), rtol=1e-10)
    assert np.all(np.diff(mu) >= 0) and mu[-1] > 2 * mu[0] > 0  # ascending; D is not c M


def test_gains_the_rate_cannot_carry_are_refused_and_the_named_rate_holds(tmp_path) -> None:
    """UR5e, K₁ = 1 N·s/m and K_N = 1 N·m·s/rad: μ dt = 7.6 on wrist_3 at 1 kHz.

    The check names the joint and a rate; a simulation agrees both ways: at
    1 kHz the wrist leaves its limits within 0.3 s, at the rate named it holds.
    """
    gains = {"K1": 1.0, "null_damping": 1.0}
    scenario = generic("ur5e").with_overrides(**{f"controller.{k}": v for k, v in gains.items()})
    with pytest.raises(UnstableGains) as info:
        run(scenario, tmp_path / "unstable")
    message = str(info.value)
    assert "wrist_3_joint" in message and "\n" not in message
    assert "[controller] null_damping = 1 acts on" in message and "set it ≤ 0.13" in message
    assert not (tmp_path / "unstable").exists()  # nothing written
    named_rate = float(message.split("run at ≥ ")[1].split(" Hz")[0])
    assert 5000 < named_rate < 10000

    for rate, holds in ((1000.0, False), (1.3 * named_rate, True)):
        data = {
            **scenario.data,
            "environment": {"type": "none"},
            "controller": {**gains, "rate": rate},
        }
        setup = build(Scenario.from_dict(data))
        controller = setup.controller()
        margin = sampled_margin(controller, setup.true_arm, setup.q0)
        assert (margin.mu_dt < 1.0) is holds
        if holds:
            check_sampled_stability(controller, setup.true_arm, setup.q0)  # no error
        rollout = ilc_pin.simulate(
            setup.true_arm, controller, setup.environment, setup.reference.at(setup.theta0),
            0.3, setup.q0, task=setup.task, record_lyapunov=False, engine="python",
        )  # fmt: skip
        assert rollout.failed is not holds, rollout.reason
        if not holds:
            assert "wrist_3_joint" in rollout.reason


def test_a_raw_adaptation_too_fast_for_the_arm_is_refused_and_the_named_value_holds(
    tmp_path: Path,
) -> None:
    """Jaco 2, raw Γ⁻¹ = 10 (panda-wall's old number): ω dt = 0.67 on its last link at 1 kHz.

    The check names the key, its value, the link and a value that holds; a
    simulation agrees both ways (at 10 the arm leaves its limits within 1 s,
    at the value named it runs the second out), and ω is the same with
    Pinocchio's mass matrix in place of the regressors'.
    """
    scenario = generic("jaco2_j2n6s300").with_overrides(**{"controller.adaptation": 10.0})
    with pytest.raises(UnstableGains) as info:
        run(scenario, tmp_path / "unstable")
    message = str(info.value)
    assert "adaptation = 10" in message and "j2n6s300_joint_6" in message, message
    assert "\n" not in message and not (tmp_path / "unstable").exists()
    named = float(message.split("set it ≤ ")[1].split(",")[0])
    assert 0.5 < named < 3.0

    for adaptation, holds in ((10.0, False), (named, True)):
        setup = build(scenario.with_overrides(**{"controller.adaptation": adaptation}))
        controller = setup.controller()
        margin = adaptation_margin(controller, setup.true_arm)
        assert (margin.mu_dt < ADAPTATION_UNSTABLE) is holds
        # ω by hand: the same states, Pinocchio's CRBA for M
        rng = np.random.default_rng(0)
        sensitivity = np.zeros(controller.r)
        for _ in range(SAMPLES):
            q = setup.true_arm.random_configuration(rng)
            v, vr, ar = rng.normal(size=(3, setup.arm.nv))
            Y = controller.reg.slotine_li_base(q, v, vr, ar)
            sensitivity += np.sum(Y * np.linalg.solve(setup.true_arm.mass_matrix(q), Y), axis=0)
        omega = np.sqrt(controller.adaptation * sensitivity / SAMPLES)
        assert relative_error(omega.max() / 1000.0, margin.mu_dt) < 1e-9
        rollout = ilc_pin.simulate(
            setup.true_arm, controller, setup.environment, setup.reference.at(setup.theta0),
            1.0, setup.q0, task=setup.task, record_lyapunov=False,
        )  # fmt: skip
        assert (rollout.status == "ok" and not controller.projected) is holds, rollout.reason


def test_a_run_whose_first_trial_fails_stops_there_and_says_what_to_change(
    tmp_path: Path, capsys
) -> None:
    """A true arm 4× the model's mass on 50 N·m joints cannot hold up: trial 1 fails at θ₀.

    The run stops after that trial instead of spending 8 on the same failure,
    and says why and what to change, in summary.json and on the command line.
    """
    data = generic_scenario("two_link_planar", gravity=(0.0, -9.81, 0.0), trials=8)
    data["arm"]["effort_limit"] = 50.0
    data["plant"] = {"mass_scale": 4.0}
    result = run(Scenario.from_dict(data), tmp_path / "run", workers=1)
    trials = result.summary["trials"]
    assert [t["status"] for t in trials] == ["failed"], trials
    stopped = result.summary["stopped"]
    assert stopped.startswith("trial 1 failed at the untouched reference θ₀"), stopped
    assert "effort_limit" in stopped and trials[0]["reason"] in stopped
    sets = ["arm.gravity=[0, -9.81, 0]", "arm.effort_limit=50", "plant.mass_scale=4"]
    argv = ["run", "--robot", "two_link_planar", "--q0", *map(str, data["arm"]["q0"])]
    argv += ["--out", str(tmp_path / "cli"), "--no-plots"]
    assert main([*argv, "--no-viewer-html", *(f"--set={s}" for s in sets)]) == 1
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert summary["trials_used"] == 1, summary["trials"]
    assert summary["stopped"].startswith("trial 1 failed at the untouched reference θ₀")
    assert f"learning stopped: {summary['stopped']}" in capsys.readouterr().out


def test_missing_effort_limits_are_estimated_and_said() -> None:
    """KR 210's URDF gives effort 0 everywhere: estimates, a warning naming them, an override."""
    with pytest.warns(UserWarning, match="no effort limit for 6 joint"):
        arm = ilc_pin.Arm.from_urdf(ARMS / "kr210_rosi.urdf")
    assert set(arm.estimated_effort) == set(arm.joint_names)
    q = arm.random_configuration(np.random.default_rng(0))
    assert np.all(arm.effort_limit > np.abs(arm.gravity_torque(q)))  # it can hold itself
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        given = ilc_pin.Arm.from_urdf(ARMS / "kr210_rosi.urdf", effort_limit=5000.0)
    assert np.all(given.effort_limit == 5000.0) and not given.estimated_effort


def test_placeholder_effort_limits_warn_and_ratings_do_not() -> None:
    """The Piper's 100 N·m on every joint (its gravity load: 4.3 N·m) is said; ratings are not."""
    with pytest.warns(UserWarning, match="placeholders") as caught:
        ilc_pin.Arm.from_urdf(ARMS / "piper.urdf")
    (message,) = [str(w.message) for w in caught if "placeholders" in str(w.message)]
    joints = ", ".join(f"joint{k}" for k in range(1, 7))
    assert f"every joint ({joints}) has the same round limit 100" in message
    for name in ("ur5e", "fr3", "xarm7", "so100"):  # 1.4–37× their gravity loads, not all alike
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            ilc_pin.Arm.from_urdf(ARMS / f"{name}.urdf")


def test_a_first_build_says_what_it_does_and_happens_once(tmp_path, monkeypatch, caplog) -> None:
    import functools
    import importlib

    from ilc_pin.symbolic.cache import building

    monkeypatch.setenv("ILC_PIN_CACHE", str(tmp_path))
    module = importlib.import_module("ilc_pin.symbolic.regressors")  # not the function
    monkeypatch.setattr(module, "building", functools.partial(building, quiet=0.0))  # say it
    arm = load("so100")
    with caplog.at_level(logging.INFO, logger="ilc_pin.build"):
        first = regressors(arm, backend="compiled")
        said = [r.getMessage() for r in caplog.records]
        caplog.clear()
        again = regressors(load("so100"), backend="compiled")
    assert not first.from_cache and again.from_cache
    assert any(m.startswith("built regressors") and str(tmp_path) in m for m in said), said
    verbs = [m.split()[0] for m in said]  # in the order they happen: the symbolic step first
    assert verbs[0] == "derived" and said[0].startswith("derived the regressors of "), said
    assert not caplog.records  # the second time: nothing to say


def test_generic_scenario_on_a_planar_arm(tmp_path: Path) -> None:
    """Two joints: the planar task, the ball a disc in the arm's plane; 8 trials as above."""
    data = generic_scenario("two_link_planar", gravity=(0.0, -9.81, 0.0), trials=8)
    assert data["arm"]["task"] == "xy" and len(data["environment"]["center"]) == 2
    result = run(Scenario.from_dict(data), tmp_path / "planar", workers=1)
    trials = result.summary["trials"]
    assert [t["status"] for t in trials] == ["ok"] * 8, [t["reason"] for t in trials]
    V = np.array([t["V"] for t in trials])
    assert V.min() < 0.8 * V[0], V


def test_the_bare_urdf_is_designed_for_the_effort_limits_set_on_the_command_line() -> None:
    """``run --urdf ARM --set arm.effort_limit=[...]``: the start is chosen for those limits.

    A UR5e given 30 N·m at its shoulder (it holds up to 59 N·m) needs a start
    that holds within half of 30 N·m (the default start's rule), which the
    start chosen for the URDF's 150 N·m does not; the design had ignored the
    option, and a Doosan M1013 given its real ratings kept a start and a
    572 kg target mass sized for its URDF's 30 N·m.
    """
    from ilc_pin.app.cli import build_parser
    from ilc_pin.app.options import scenario_from_args

    weak = np.array([30.0, 30.0, 15.0, 5.0, 5.0, 5.0])
    urdf = str(ARMS / "ur5e.urdf")
    argv = ["run", "--urdf", urdf, "--set", f"arm.effort_limit={weak.tolist()}"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = scenario_from_args(build_parser().parse_args(argv))
        default = generic_scenario(urdf)
    arm = load("ur5e", effort_limit=weak)
    holding = np.abs(arm.gravity_torque(np.array(scenario.data["arm"]["q0"])))
    assert np.all(holding <= 0.5 * weak + 1e-12), holding / weak
    default_holding = np.abs(arm.gravity_torque(np.array(default["arm"]["q0"])))
    assert np.any(default_holding > 0.5 * weak), default_holding / weak
    assert scenario.data["arm"]["effort_limit"] == weak.tolist()
