"""Reliability: clear errors for bad input, nothing lost on failure, noise and model error survived.

Each test is one row of ``docs/reliability.md``.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ilc_pin.app.cli import main
from ilc_pin.environments import ForceSensor
from ilc_pin.errors import IlcPinError, ResultsError
from ilc_pin.experiment.results import RESULTS_FORMAT, load_results
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario, load_scenario, scenario_names
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner
from ilc_pin.learning import TrustRegionLearner, learn
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.rollout import Rollout
from ilc_pin.symbolic.regressors import regressors

ROOT = Path(__file__).resolve().parent.parent


def _one_line_error(capsys, argv: list[str], *fragments: str) -> str:
    """``ilc-pin argv`` fails with exit code 2 and one readable line naming the problem."""
    capsys.readouterr()  # what the test printed before (a first build's note) is not the command's
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith("ilc-pin: error: ") and "\n" not in err and "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    return err


# ------------------------------------------------------------------ arms


def test_cli_bad_arms_are_one_line_each(tmp_path: Path, capsys) -> None:
    broken = tmp_path / "broken.urdf"
    broken.write_text('<robot name="r">\n  <link name="a">\n</robot>\n')
    _one_line_error(capsys, ["info", str(broken)], "broken.urdf:3", "mismatched tag")
    _one_line_error(capsys, ["info", str(tmp_path / "none.urdf")], "no such URDF file")
    _one_line_error(
        capsys, ["info", "two_link_planar", "--ee-frame", "tool"], "valid frames:", "ee"
    )
    _one_line_error(capsys, ["info", "pandda"], "did you mean 'panda'", "available:")
    for command in ("run", "sweep paper-s1", "reproduce"):
        with pytest.raises(SystemExit) as exit_code:  # argparse's usage line and one error line
            main([*command.split(), "--workers", "0"])
        assert exit_code.value.code == 2
        assert "argument --workers: must be at least 1, got 0" in capsys.readouterr().err
    _one_line_error(
        capsys,
        ["info", "two_link_planar", "--ee-frame", "ee", "--task", "pose"],
        "task 'pose' has 6 dimensions",
        "has only 2 joints",
    )


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    with pytest.raises(IlcPinError, match="no such URDF file"):
        main(["--debug", "info", str(tmp_path / "none.urdf")])


# ----------------------------------------------------------------- gains


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"impedance.C_D": 0.1}, "real"),
        ({"impedance.M_D": -0.1}, "M_D must be symmetric positive definite"),
        ({"cost.Q": -1.0}, "Q must be symmetric positive definite"),
        ({"cost.R": [[1.0, 2.0], [2.0, 1.0]]}, "R must be symmetric positive definite"),
        ({"controller.adaptation": -1.0}, "adaptation (Γ⁻¹) must be positive"),
        ({"controller.K1": 0.0}, "K1 must be positive definite"),
        ({"reference.degree": 3}, "theta0 must have 4 entries"),
        ({"reference.degree": 1}, "degree"),
        ({"controller.rate": 1.0}, "fewer than 10 control ticks"),
        ({"plant.friction": [0.1, 0.1, 0.1]}, "friction must be one number or 2 numbers"),
    ],
)
def test_bad_gains_are_refused_before_any_trial(overrides: dict, fragment: str) -> None:
    """Each is refused when the scenario is read (a value of one section) or built (values that
    do not fit each other), before a trial runs."""
    with pytest.raises(IlcPinError) as error:
        build(Scenario.load("paper-s1-ks100").with_overrides(**overrides))
    assert fragment in str(error.value)


# -------------------------------------------------------- scenario files


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda d: d["environment"].update(stifness=100.0), "did you mean 'stiffness'"),
        (lambda d: d.update(enviroment={}), "did you mean [environment]"),
        (lambda d: d["environment"].update(stiffness="stiff"), "stiffness must be a finite"),
        (lambda d: d["learning"].update(trials=2.5), "trials must be an integer"),
        (lambda d: d["arm"].update(q0="up"), "q0 must be a list of finite numbers"),
        (lambda d: d["cost"].update(Q=[[1.0, 0.0]]), "Q must be a finite number, a list"),
        (lambda d: d["task_trajectory"].pop("duration"), "[task_trajectory] needs 'duration'"),
        (lambda d: d.pop("reference"), "no [reference] section"),
        (lambda d: d.update(arm=[1, 2]), "[arm] must be a table"),
        # found by the fuzzers below
        (lambda d: d["environment"].update(center=0), "center must be a list of finite numbers"),
        (lambda d: d["arm"].update(gravity=[0.0, -9.81, 0.0, 1.0]), "gravity must be 3 finite"),
        (lambda d: d["impedance"].update(M_D=[1e-214, 0.3]), "M_D is nearly singular"),
    ],
)
def test_bad_scenario_files_name_the_key(tmp_path: Path, capsys, edit, fragment: str) -> None:
    data = load_scenario("paper-s1-ks100")
    edit(data)
    path = tmp_path / "bad.toml"
    path.write_text(_toml(data))
    _one_line_error(
        capsys, ["run", "--config", str(path), "--out", str(tmp_path / "out")], fragment
    )
    assert not (tmp_path / "out").exists()  # refused before anything was written


def _toml(data: dict) -> str:
    """A scenario dictionary as TOML (values as JSON, which TOML reads for these types)."""
    top = [f"{k} = {json.dumps(v)}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [
        "\n".join([f"[{k}]", *(f"{key} = {json.dumps(x)}" for key, x in v.items())])
        for k, v in data.items()
        if isinstance(v, dict)
    ]
    return "\n".join(top + tables) + "\n"


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.lists(st.floats(-10, 10), max_size=4),
    st.lists(st.lists(st.floats(-10, 10), min_size=1, max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@st.composite
def _mutated_scenarios(draw) -> dict:
    """A shipped scenario with a few keys replaced, removed or added at random."""
    data = copy.deepcopy(load_scenario(draw(st.sampled_from(scenario_names()))))
    for _ in range(draw(st.integers(1, 3))):
        section = draw(st.sampled_from(sorted(k for k, v in data.items() if isinstance(v, dict))))
        table = data[section]
        action = draw(st.sampled_from(["replace", "remove", "add", "drop-section"]))
        if action == "drop-section":
            data.pop(section)
        elif action == "add":
            table[draw(st.text(min_size=1, max_size=8))] = draw(_VALUES)
        elif table:
            key = draw(st.sampled_from(sorted(table)))
            if action == "remove":
                table.pop(key)
            else:
                table[key] = draw(_VALUES)
        if not any(isinstance(v, dict) for v in data.values()):
            break
    return data


# derandomize: the same examples on every run, so CI is reproducible; new seeds were
# explored by hand (3000 build examples and 250 CLI examples, all clean)
@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    database=None,
    derandomize=True,
)
@given(_mutated_scenarios())
def test_fuzzed_scenarios_load_or_raise_a_clear_error(data: dict) -> None:
    """Zero unhandled exceptions: a mutated scenario builds, or raises an IlcPinError."""
    try:
        setup = build(Scenario.from_dict(data))
        if setup.scenario.learning.plant == "arm":
            setup.controller()
    except IlcPinError as e:
        assert str(e)


@settings(max_examples=8, deadline=None, database=None, derandomize=True)
@given(_mutated_scenarios())
def test_fuzzed_scenarios_through_the_cli(tmp_path_factory, data: dict) -> None:
    """The CLI answers a mutated scenario file with a run or one line, never a traceback."""
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / "s.toml"
    try:
        path.write_text(_toml(data))
    except (TypeError, ValueError):
        return  # not expressible as TOML (None values): the TOML parser guards that door
    argv = ["run", "--config", str(path), "--trials", "1", "--plant", "ideal"]
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "ilc_pin",
            *argv,
            "--out",
            str(folder / "out"),
            "--no-viewer-html",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode in (0, 1, 2), result.stderr
    assert "Traceback" not in result.stderr
    if result.returncode == 2:
        assert result.stderr.startswith("ilc-pin: error: ")


# --------------------------------------------------------------- runtime


def _trial(setup, controller, theta, duration: float, **options) -> Rollout:
    """One arm-plant trial of ``setup`` at θ with ``controller``."""
    return simulate(
        setup.arm,
        controller,
        setup.environment,
        setup.reference.at(theta),
        duration,
        setup.q0,
        task=setup.task,
        **options,
    )


class _DropoutSensor(ForceSensor):
    """A sensor that returns NaN for ticks in ``bad`` (a range of tick indices)."""

    def __init__(self, bad: range):
        super().__init__()
        self.bad = bad
        self.count = 0

    def reset(self) -> None:
        super().reset()
        self.count = 0

    def measure(self, f: np.ndarray) -> np.ndarray:
        k, self.count = self.count, self.count + 1
        return np.full_like(f, np.nan) if k in self.bad else super().measure(f)


def test_non_finite_force_samples_are_flagged_and_the_trial_is_degraded() -> None:
    setup = build(Scenario.load("paper-s1-ks100"))
    controller = setup.controller()
    before = controller.psi.copy()
    theta = setup.neutral_theta()
    rollout = _trial(setup, controller, theta, 4.0, sensor=_DropoutSensor(range(1500, 1520)))
    assert rollout.status == "degraded" and rollout.failed
    assert np.flatnonzero(rollout.sensor_fault).tolist() == list(range(1500, 1520))
    assert "20 faulty samples, not finite or of 1e6 N or more (first at t = 1.500 s)" in (
        rollout.reason
    )
    assert np.all(np.isfinite(rollout.tau)) and len(rollout.t) == 4001  # ran to its end
    # the torque stayed a feedback: the path is close to a clean run's
    clean = _trial(setup, setup.controller(), theta, 4.0)
    assert np.abs(rollout.x - clean.x).max() < 5e-3
    # nothing of a trial that does not count leaks into the estimate
    assert np.array_equal(controller.psi, before)
    runner = TrialRunner(setup, "arm")
    assert not runner.outcome(theta, rollout).feasible


def test_an_absurd_force_sample_is_a_sensor_fault_as_a_nan_is() -> None:
    """One tick of 1e200 N (finite) overflowed the estimate: every later torque sat at the limits.

    Now it is held as a NaN sample is, by the compiled step and the reference tick alike.
    """
    setup = build(Scenario.load("panda-wall"))
    q0, n, m = setup.q0, setup.arm.nv, setup.arm.task_dim
    x_r = setup.arm.task_position(q0) - setup.origin  # held where it starts (task coordinates)
    taus = {}
    for label, sample in (("nan", np.nan), ("absurd", 1e200), ("limit", 1e6)):
        stepped, ticked = setup.controller(), setup.controller()
        stepped.start(q0, np.zeros(n), None)
        ticked.reset(q0, np.zeros(n), 0.0)
        out_step, out_tick = [], []
        for k in range(200):
            f = np.full(m, sample if k == 100 else 0.0)
            out_step.append(stepped.step(q0, np.zeros(n), f, x_r=x_r))
            out_tick.append(ticked.tick(k * ticked.dt, q0, np.zeros(n), f, x_r))
        assert np.all(np.isfinite(stepped.psi)) and np.all(np.isfinite(ticked.psi)), label
        taus[label] = (np.array(out_step), np.array(out_tick))
    for k in (0, 1):
        assert np.array_equal(taus["nan"][k], taus["absurd"][k])
        assert np.array_equal(taus["nan"][k], taus["limit"][k])
    assert np.all(np.abs(taus["nan"][0][-1]) < 0.5 * setup.arm.effort_limit)  # at no limit
    assert np.allclose(taus["nan"][0], taus["nan"][1], rtol=1e-9, atol=1e-9)


def test_saturation_is_counted_in_the_summary(tmp_path: Path) -> None:
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.trials": 1, "arm.estimate_scale": 3.0, "controller.K1": 40.0}
    )
    setup = build(scenario)
    setup.arm.model.effortLimit[:] = 2.0  # a weak arm: 2 N·m per joint
    controller = setup.controller()
    rollout = _trial(setup, controller, setup.theta0, 4.0)
    assert rollout.saturated.any() and np.abs(rollout.tau).max() <= 2.0 + 1e-12
    from ilc_pin.experiment.results import write_summary

    summary = write_summary(
        tmp_path / "summary.json",
        scenario,
        [TrialRunner(setup, "arm").outcome(setup.theta0, rollout)],
    )
    assert summary["trials"][0]["saturated_samples"] == int(rollout.saturated.sum()) > 0


def test_out_of_reach_reference_fails_the_trial_and_the_learner_backs_off() -> None:
    """The paper's θ₀ = [5, 3] is far out of reach: trials that do not count, then back-off."""
    setup = build(Scenario.load("paper-s1-ks100"))
    runner = TrialRunner(setup, "arm")
    assert runner.controller is not None
    before = runner.controller.psi.copy()
    neutral = setup.neutral_theta()
    history = learn(TrustRegionLearner(setup.theta0, neutral=neutral), runner, 6)
    bad = [o for o in history.outcomes if not o.feasible]
    good = next(i for i, o in enumerate(history.outcomes) if o.feasible)
    assert good >= 1 and len(bad) >= good  # it took some back-off to find a feasible θ
    for outcome in history.outcomes[:good]:
        assert outcome.rollout is not None and outcome.rollout.status in ("failed", "degraded")
        reason = outcome.rollout.reason
        assert any(k in reason for k in ("diverged", "left its limits", "singular configuration"))
    distances = [np.linalg.norm(o.theta - neutral) for o in history.outcomes[: good + 1]]
    assert all(b < a for a, b in zip(distances, distances[1:], strict=False))  # towards the task
    # only feasible trials adapted the estimate
    assert not np.array_equal(runner.controller.psi, before)
    unbounded = build(
        Scenario.load("paper-s1-ks100").with_overrides(**{"controller.estimate_radius": 1e12})
    )
    failed = TrialRunner(unbounded, "arm")(unbounded.theta0)
    assert failed.rollout is not None and failed.rollout.status == "failed"
    assert "left its limits" in failed.rollout.reason and len(failed.rollout.t) < 4001


def test_diverging_adaptation_stays_in_its_bound() -> None:
    """A huge adaptation gain on a noisy force, with effort limits the torque never reaches (on a
    clipped tick the estimate does not adapt, and the default limits left it inside its bound)."""
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(
            **{
                "controller.adaptation": 1e4,
                "sensor.noise_std": 2.0,
                "sensor.seed": 1,
                "arm.effort_limit": 1e5,
                "controller.estimate_radius": 1.0,
            }
        )  # fmt: skip
    )
    controller = setup.controller()
    rollout = _trial(setup, controller, setup.neutral_theta(), 2.0, sensor=setup.sensor)
    psi0 = controller.psi_initial
    assert not rollout.saturated.any()
    assert rollout.meta["projected"] > 0 and rollout.status == "degraded"
    assert "the adaptation diverged" in rollout.reason
    assert np.all(np.isfinite(rollout.x)) and np.all(np.isfinite(rollout.tau))
    assert np.linalg.norm(rollout.psi - psi0, axis=1).max() <= controller.estimate_radius * (
        1 + 1e-9
    )


def test_projection_never_moves_the_estimate_away_from_a_truth_inside() -> None:
    """Non-expansive in the Γ metric: |P(Ψ̂) − Ψ|_Γ ≤ |Ψ̂ − Ψ|_Γ for Ψ in the set."""
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(
            **{
                "controller.adaptation": [1.0, 2.0, 5.0, 0.5, 3.0, 1.5],
                "controller.estimate_radius": 0.5,
            }
        )
    )
    controller = setup.controller()
    gamma = 1.0 / controller.adaptation
    rng = np.random.default_rng(0)
    psi0 = controller.psi_initial
    for _ in range(200):
        truth = psi0 + rng.uniform(-1, 1, psi0.size) * 0.1
        estimate = psi0 + rng.normal(size=psi0.size) * rng.uniform(0.1, 5.0)
        projected = controller.project(estimate)
        norm = lambda d: float(np.sqrt(d @ (gamma * d)))  # noqa: E731
        assert norm(projected - truth) <= norm(estimate - truth) + 1e-12
        d = projected - psi0
        assert norm(d) / np.sqrt(gamma.mean()) <= 0.5 + 1e-12


# ------------------------------------------------------------------ data


def test_results_of_another_format_are_refused(tmp_path: Path, capsys) -> None:
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.trials": 1, "learning.plant": "ideal"}
    )
    folder = tmp_path / "old"
    run(scenario, folder)
    summary = json.loads((folder / "summary.json").read_text())
    summary["format"] = RESULTS_FORMAT - 1
    (folder / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ResultsError, match=f"results format {RESULTS_FORMAT - 1}"):
        load_results(folder)
    _one_line_error(capsys, ["run", "--resume", str(folder)], "Rerun the scenario")
    _one_line_error(capsys, ["view", str(folder), "--html", str(tmp_path / "v.html")], "format")
    (folder / "trials" / "001.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(IlcPinError, match="not a rollout file"):
        Rollout.load(folder / "trials" / "001.npz")


def test_sigkill_at_random_moments_keeps_every_finished_trial(tmp_path: Path) -> None:
    """Two SIGKILLs at random moments: every file left is whole; resume ends as an unbroken run.

    The moments are drawn within the wall time of an unbroken run (20 % to
    95 % of it), so that they fall among the trials, whatever the machine;
    the runs write no figures, which would take half of that time.
    """
    data = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 8}).data
    config = tmp_path / "s.toml"
    config.write_text(_toml(data))
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    base = [sys.executable, "-m", "ilc_pin", "run", "--no-viewer-html", "--no-plots"]
    clock = time.perf_counter()
    subprocess.run(
        [*base, "--config", str(config), "--out", str(whole)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    unbroken = time.perf_counter() - clock
    rng = np.random.default_rng(int(time.time()))
    command = [*base, "--config", str(config), "--out", str(broken)]
    for _ in range(2):
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        delay = float(rng.uniform(0.2, 0.95) * unbroken)
        time.sleep(delay)
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=60)
        if (broken / "summary.json").is_file():
            partial = json.loads((broken / "summary.json").read_text())
            files = sorted((broken / "trials").glob("*.npz"))
            for f in files:
                Rollout.load(f)  # whole, or it would not be there
            assert len(files) in (partial["trials_used"], partial["trials_used"] + 1), delay
        command = (
            [*base, "--resume", str(broken)] if (broken / "summary.json").is_file() else command
        )
        if (broken / "summary.json").is_file() and partial["finished"]:
            break
    subprocess.run(command, check=True, capture_output=True, timeout=600)
    a = json.loads((whole / "summary.json").read_text())
    b = json.loads((broken / "summary.json").read_text())

    def rows(summary: dict) -> list[dict]:  # a zip file records when it was written: no hashes
        return [{k: v for k, v in r.items() if k != "file_sha256"} for r in summary["trials"]]

    assert b["finished"] and rows(a) == rows(b) and a["best"] == b["best"]


# ------------------------------------------------------------ robustness


ROBUST_TRIALS = 8
PERTURBATIONS = {  # [sensor] noise_std [N], [plant] mass_scale, [plant] friction [N·m·s/rad]
    "clean": (0.0, 1.0, 0.0),
    "force-noise-0.1N": (0.1, 1.0, 0.0),
    "masses+10%": (0.0, 1.1, 0.0),
    "friction-0.05": (0.0, 1.0, 0.05),
}


@pytest.fixture(scope="module")
def robustness(tmp_path_factory) -> dict[str, float]:
    """Best V of paper-s1-ks100 on the arm under each perturbation: one sweep, two workers."""
    from ilc_pin.app.sweep import Sweep
    from ilc_pin.app.sweep_runs import run_sweep

    noise, mass, friction = (list(v) for v in zip(*PERTURBATIONS.values(), strict=True))
    sweep = Sweep.from_dict(
        {
            "name": "robustness",
            "base": "paper-s1-ks100",
            "set": {
                "learning.trials": ROBUST_TRIALS,
                "reference.theta0": [0.6, 0.4],  # in reach: every trial counts
                "sensor.seed": 3,
            },
            "zip": {
                "sensor.noise_std": noise,
                "plant.mass_scale": mass,
                "plant.friction": friction,
            },
        }
    )
    out = tmp_path_factory.mktemp("robustness")
    result = run_sweep(sweep, out, workers=2, plots=False, viewer=False)
    assert not result.failed
    return {name: row["V"] for name, row in zip(PERTURBATIONS, result.rows, strict=True)}


@pytest.mark.parametrize("perturbation", [k for k in PERTURBATIONS if k != "clean"])
def test_learned_V_survives_noise_and_model_error(robustness: dict, perturbation: str) -> None:
    clean, V = robustness["clean"], robustness[perturbation]
    assert abs(V / clean - 1) < 0.05, (perturbation, V, clean)


def test_first_trial_from_a_zero_estimate_stays_within_limits() -> None:
    """Gravity on, Ψ̂₀ = 0, the reference that reproduces the task: a safe first trial."""
    from ilc_pin.control.controller import AdaptiveImpedanceController

    setup = build(Scenario.load("paper-s1-ks100"))
    assert np.linalg.norm(setup.arm.gravity) > 9  # in the plane of motion
    r = regressors(setup.arm).n_base
    controller = AdaptiveImpedanceController(
        setup.arm, setup.impedance, np.zeros(r), setup.gains, origin=setup.origin
    )
    rollout = _trial(setup, controller, setup.neutral_theta(), 4.0)
    assert rollout.status == "ok", rollout.reason
    assert np.all(rollout.q >= setup.arm.lower_limit) and np.all(rollout.q <= setup.arm.upper_limit)
    assert np.all(np.abs(rollout.tau) <= setup.arm.effort_limit + 1e-12)
    # the adaptation's first kick (before Ψ̂ has learnt gravity) touches the limit briefly
    assert rollout.saturated.sum() <= 0.005 * len(rollout.t)
    assert not rollout.saturated[rollout.t > 0.1].any()
