"""Bounds before work, scenario and sweep files, workers: every error a user can cause is one line.

Each test is a row of ``docs/reliability.md`` (tables "Scenario and sweep files", "Bounds" and
"Workers"). A refusal must come before anything is built: the tests that check a limit make
loading an arm fail loudly, so a limit checked too late fails the test instead of a machine.
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_sweep import KILLABLE  # 6 runs; the third and fourth take seconds
from worker_tasks import always_die, die_on  # runs that kill their pool process

from ilc_pin.app import sweep_runs, workers
from ilc_pin.app.cli import build_parser, main
from ilc_pin.app.options import parse_sets, scenario_from_args
from ilc_pin.app.sweep import MAX_POINTS, Sweep, SweepPoint
from ilc_pin.app.sweep_runs import read_csv, run_sweep
from ilc_pin.app.workers import WORKER_DIED, check_scheduler
from ilc_pin.errors import ConfigError, IlcPinError, WorkerError
from ilc_pin.experiment import limits, trials
from ilc_pin.experiment import scenario as scenario_module
from ilc_pin.experiment.files import read_toml
from ilc_pin.experiment.generic import generic_scenario
from ilc_pin.experiment.limits import MAX_DEPTH, MAX_FILE_BYTES, MAX_SAMPLES, check_name
from ilc_pin.experiment.scenario import SECTIONS, Scenario, environment_keys, load_scenario
from ilc_pin.experiment.schema import dataclass_keys, signature_keys
from ilc_pin.experiment.setup import build
from ilc_pin.model.arm import Arm

ROOT = Path(__file__).resolve().parent.parent
ARMS = Path(__file__).parent / "data" / "arms"


def _one_line(error: BaseException, *fragments: str) -> str:
    text = str(error)
    assert text and "\n" not in text and "Traceback" not in text, text
    for fragment in fragments:
        assert fragment in text, text
    return text


def _cli_error(capsys, argv: list[str], *fragments: str) -> str:
    """``ilc-pin argv`` exits 2 with one ``ilc-pin: error:`` line holding every fragment."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("ilc-pin: error: "), err
    for fragment in fragments:
        assert fragment in err, err
    return err


@pytest.fixture
def nothing_built(monkeypatch):
    """Loading an arm (the first step of every build) raises: a refusal must come first."""

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("an arm was loaded before the scenario was refused")

    for name in ("from_robot", "from_urdf", "load"):
        monkeypatch.setattr(Arm, name, refuse)


def _paper(**overrides: Any) -> dict:
    data = load_scenario("paper-s1-ks100")
    for dotted, value in overrides.items():
        section, _, key = dotted.partition(".")
        data.setdefault(section, {})[key] = value
    return data


# ------------------------------------------------------------------------------------ bounds


@pytest.mark.parametrize(
    ("overrides", "fragments"),
    [
        (
            {"plant.substeps": 10**9},
            ["[plant] substeps = 1000000000 is above its maximum", "from 1 to 64", "unrolled"],
        ),
        (
            {"plant.substeps": 1e9},
            ["[plant] substeps must be an integer (from 1 to 64), got 1000000000.0",
             "write it as an integer, 1000000000"],
        ),
        ({"learning.substeps": 10**9}, ["[learning] substeps = 1000000000", "from 1 to 64"]),
        ({"learning.trials": 10**9}, ["[learning] trials = 1000000000", "from 1 to 10000"]),
        ({"learning.trials": 5.0}, ["trials must be an integer", "write it as an integer, 5"]),
        ({"learning.trials": 10**400}, ["[learning] trials = 1000", "is above its maximum"]),
        ({"controller.rate": 1e9}, ["[controller] rate = 1e+09 is above", "at most 100000"]),
        (
            {"task_trajectory.duration": 1e9},
            ["duration = 1e+09 s at [controller] rate = 1000 Hz is 1e+12 samples per trial",
             f"maximum of {MAX_SAMPLES}", "shorten the trial or lower the rate"],
        ),
        (
            {"task_trajectory.duration": 1e9, "learning.plant": "ideal"},
            ["on the ideal plant (1 kHz) is 1e+12 samples per trial"],
        ),
        (
            {"learning.plant": "ideal", "learning.substeps": 64, "task_trajectory.duration": 1e3},
            ["[learning] substeps = 64 is 6.4e+07 RK4 steps of the ideal plant per trial",
             "maximum of 10000000", "lower [learning] substeps"],
        ),
        (
            {"controller.rate": 1e5, "task_trajectory.duration": 50.0, "learning.substeps": 4},
            ["2e+07 RK4 steps of the learner's model per trial"],
        ),
        ({"controller.window": 1e6}, ["[controller] window = 1e+06 s", "1e+09 control ticks"]),
        ({"controller.excitation_check_period": 1e9}, ["excitation_check_period", "ticks"]),
        ({"reference.degree": 10**6}, ["[reference] degree = 1000000", "from 2 to 20"]),
        ({"arm.estimate_seed": 2**70}, ["[arm] estimate_seed = ", "from 0 to"]),
        ({"sensor.seed": -1}, ["[sensor] seed must be from 0 to"]),
        ({"cost.Q": 1e308}, ["[cost] Q = 1e+308 is beyond the largest magnitude", "1e+12"]),
        ({"controller.null_damping": [1e308, 1.0]}, ["null_damping = 1e+308"]),
        ({"impedance.G_D": 10**400}, ["[impedance] G_D must be a finite number"]),
        ({"plant.mass_scale": 5e-324}, ["mass_scale must be from 0.001 to 1000"]),
        ({"impedance.M_D": 2.2250738585072014e-308}, ["give rates Ξ, Ω beyond 1e+12 1/s"]),
        ({"arm.estimate_spread": 1.0}, ["estimate_spread = 1 is above its maximum", "< 1"]),
        ({"learning.kappa": 2.0}, ["kappa = 2 is above its maximum", "> 0 and < 2"]),
        ({"arm.q0": [0.0] * 20_000}, ["[arm] q0 has more than 10000 entries"]),
    ],
)  # fmt: skip
def test_every_size_rate_and_count_has_a_maximum_checked_before_anything_is_built(
    nothing_built, overrides: dict, fragments: list[str]
) -> None:
    with pytest.raises(ConfigError) as error:
        Scenario.from_dict(_paper(**overrides))
    _one_line(error.value, *fragments)


def test_a_refused_size_writes_nothing_and_loads_no_arm(nothing_built, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    argv = ["run", "--set", "plant.substeps=1000000000", "--out", str(out)]
    _cli_error(capsys, argv, "[plant] substeps = 1000000000 is above its maximum")
    _cli_error(capsys, ["run", "--set", "controller.rate=1e9", "--out", str(out)], "100000")
    assert not out.exists()


def test_every_maximum_is_in_its_keys_docstring() -> None:
    """The documented maxima are the enforced ones."""
    assert "from 1 to 64" in scenario_module.PlantSection.__doc__
    assert "from 1 to 64" in scenario_module.LearningSection.__doc__
    assert "from 1 to 10000" in scenario_module.LearningSection.__doc__
    assert "from 2 to 20" in scenario_module.BezierSection.__doc__
    assert "10⁷" in scenario_module.TaskTrajectorySection.__doc__
    for limit in ("MAX_SUBSTEPS", "MAX_RATE", "MAX_SAMPLES", "MAX_MODEL_STEPS", "MAX_TRIALS"):
        assert limit in limits.__doc__
    assert "ilc_pin.experiment.limits" in scenario_module.__doc__
    keys = dataclass_keys(scenario_module.PlantSection)
    assert keys["substeps"].limit is not None and keys["substeps"].limit.high == 64
    assert limits.IDEAL_PERIOD == trials.IDEAL_PERIOD  # the footprint's sampling


def test_the_memory_estimate_is_checked_against_the_budget(monkeypatch) -> None:
    scenario = Scenario.load("paper-s1-ks100")
    one, two = (scenario.with_overrides(**{"learning.trials": k}).footprint(2, 6) for k in (1, 2))
    samples = 4001
    assert one.samples == two.samples == samples and not one.lower_bound
    kept = (two.memory - one.memory) / samples  # bytes a kept trial costs per sample
    # the record a trial keeps: measured on the arm plant below
    setup = build(scenario.with_overrides(**{"learning.trials": 1}))
    rollout = trials.TrialRunner(setup, "arm")(setup.theta0).rollout
    measured = sum(v.nbytes for v in vars(rollout).values() if isinstance(v, np.ndarray))
    assert measured / len(rollout.t) <= kept <= 1.5 * measured / len(rollout.t)
    assert scenario.footprint().memory <= scenario.footprint(2, 6).memory  # smallest arm: less
    monkeypatch.setattr(limits, "memory_budget", lambda: 2**20)
    with pytest.raises(ConfigError) as error:
        Scenario.load("paper-s1-ks100")
    _one_line(error.value, "[learning] trials = 20 need at least", "above the budget of 1 MiB",
              "fewer trials")  # fmt: skip
    with pytest.raises(ConfigError) as error:
        scenario.check_size(joints=2, parameters=6)  # the built arm's: no "at least"
    assert "need at least" not in _one_line(error.value, "of memory")


# ----------------------------------------------------------------------------- vector sizes


@pytest.mark.parametrize(
    ("base", "overrides", "fragments"),
    [
        ("paper-s1-ks100", {"sensor.bias": [1.0, 2.0, 3.0]},
         ["[sensor] bias has 3 entries, but the 'xy' task has 2 (x, y)", "give one number or 2"]),
        ("paper-s1-ks100", {"impedance.M_D": [1.0, 1.0, 1.0]},
         ["[impedance] M_D has 3 entries, but the 'xy' task has 2", "or a 2×2 matrix"]),
        ("paper-s1-ks100", {"cost.R": np.eye(3).tolist()}, ["[cost] R is a 3×3 matrix"]),
        ("paper-s1-ks100", {"controller.K1": [1.0]}, ["[controller] K1 has 1 entry, but"]),
        ("paper-s1-ks100", {"reference.theta0": [1.0, 2.0, 3.0]},
         ["[reference] theta0 must have 2 entries for this reference, got 3"]),
        ("paper-s1-ks100", {"task_trajectory.start": [0.0, 0.0, 0.0]},
         ["[task_trajectory] start has 3 entries and end 2, but the 'xy' task has 2"]),
        ("paper-s1-ks100", {"arm.gravity": [0.0, -9.81]},
         ["[arm] gravity must be 3 finite numbers", "got 2 entries"]),
        ("paper-s1-ks100", {"environment.center": [0.0, 0.1, 0.2]},
         ["[environment] center has 3 entries, but the 'xy' task has 2", "give 2"]),
        ("panda-wall", {"impedance.G_D": [1.0, 1.0]}, ["'xyz' task has 3 (x, y, z)"]),
        ("panda-wall", {"arm.task": "pose"},
         ["[task_trajectory] start and end have 3 entries, but the 'pose' task has 6"]),
    ],
)  # fmt: skip
def test_a_vector_of_the_wrong_size_names_the_key_the_size_and_why(
    nothing_built, base: str, overrides: dict, fragments: list[str]
) -> None:
    data = load_scenario(base)
    for dotted, value in overrides.items():
        section, _, key = dotted.partition(".")
        data.setdefault(section, {})[key] = value
    with pytest.raises(ConfigError) as error:
        Scenario.from_dict(data)
    _one_line(error.value, *fragments)


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"arm.q0": [0.1, 0.2, 0.3]}, "[arm] q0 must have 2 entries, one per joint"),
        ({"plant.friction": [0.1, 0.1, 0.1]}, "[plant] friction must be one number or 2"),
    ],
)
def test_sizes_the_arm_fixes_are_checked_when_it_is_built(overrides: dict, fragment: str) -> None:
    scenario = Scenario.from_dict(_paper(**overrides))  # the arm's joints are not known yet
    with pytest.raises(IlcPinError) as error:
        build(scenario)
    _one_line(error.value, fragment)


# ------------------------------------------------------------------- scenario and sweep files


def _toml(data: dict) -> str:
    """Sections of a scenario as TOML (values as JSON, which TOML reads for these types)."""
    tables = [
        "\n".join([f"[{k}]", *(f"{key} = {json.dumps(x)}" for key, x in v.items())])
        for k, v in data.items()
    ]
    return "\n".join(tables) + "\n"


def _deep(depth: int) -> bytes:
    return b"a = " + b"[" * depth + b"]" * depth + b"\n"


@pytest.mark.parametrize(
    ("content", "fragments"),
    [
        (b"name = 'x'\n\xff\xfe = 1\n", ["not UTF-8 text (byte 0xff on line 2)", "save the file"]),
        (b"[arm]\nrobot = \n", ["malformed TOML", "line 2"]),
        (b"[arm\n", ["malformed TOML", "line 1"]),
        (_deep(10_000), [f"nested more than {MAX_DEPTH} levels deep"]),
        (_deep(40), [f"nested more than {MAX_DEPTH} levels deep"]),
        (b"a" + b".a" * 5000 + b" = 1\n", [f"nested more than {MAX_DEPTH} levels deep"]),
        (b"a = " + b"{b = " * 3000 + b"1" + b"}" * 3000 + b"\n", ["nested more than"]),
        (b"name = '../../outside'\n", ["name must be a plain name", "'../../outside'"]),
        (b"[learning]\ndifference = 0\n", ["[learning] difference must be from 1e-08 to 1, got 0"]),
        (b"[learning]\ndifference = nan\n", ["[learning] difference must be a finite number"]),
        (b"[learning]\ntrials = 99999999999999999999999\n", ["[learning] trials = ", "10000"]),
    ],
)
def test_bad_scenario_files_are_one_line(tmp_path: Path, capsys, content: bytes, fragments) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    out = tmp_path / "out"
    _cli_error(capsys, ["run", "--config", str(path), "--out", str(out)], *fragments)
    sweep = tmp_path / "sweep.toml"
    sweep.write_bytes(content.replace(b"name =", b"nom =") if b"name" in content else content)
    assert main(["sweep", str(sweep), "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().startswith("ilc-pin: error: ")
    assert not out.exists()


def test_files_that_are_not_toml_files_are_one_line(tmp_path: Path, capsys) -> None:
    huge = tmp_path / "huge.toml"
    with open(huge, "wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)  # sparse: no 16 MiB written
    cases = {
        str(tmp_path): "is a folder, not a scenario file",
        str(tmp_path / "missing.toml"): "no such scenario file",
        "/dev/null": "is not a regular file",
        str(huge): "is larger than 16 MiB",
        "no-such-scenario": "no scenario named 'no-such-scenario'; shipped scenarios:",
        "x" * 5000 + ".toml": "cannot read it (File name too long)",
    }
    for path, fragment in cases.items():
        _cli_error(capsys, ["run", "--config", path, "--out", str(tmp_path / "o")], fragment)
    with pytest.raises(ConfigError, match="NUL character"):
        load_scenario("a\0b.toml")
    with pytest.raises(ConfigError, match="is larger than"):
        read_toml(huge)
    assert not (tmp_path / "o").exists()


def test_a_scenario_table_nested_too_deeply_is_refused_before_it_is_copied() -> None:
    deep: Any = 1.0
    for _ in range(5000):  # deeper than copy.deepcopy can go
        deep = [deep]
    with pytest.raises(ConfigError) as error:
        Scenario.from_dict(_paper(**{"cost.Q": deep}))
    _one_line(error.value, "nested more than 16 levels deep")
    with pytest.raises(ConfigError, match="nested more than 16"):
        parse_sets(["cost.Q=" + "[" * 5000 + "]" * 5000])


@pytest.mark.parametrize(
    "name",
    ["../x", "a/b", "/abs/path", "a\\b", ".hidden", "..", "x\0y", "a\tb", "a\nb", "x" * 101,
     "", " ", "é", "s/003-k=1/../..", "../003-k=1"],
)  # fmt: skip
def test_a_scenario_name_that_would_leave_results_is_refused(nothing_built, name: str) -> None:
    with pytest.raises(ConfigError) as error:
        Scenario.from_dict({**_paper(), "name": name})
    _one_line(error.value, "name must be a plain name: letters, digits, spaces, '-', '_', '.'")


def test_plain_names_and_sweep_run_names_are_accepted(tmp_path: Path, capsys) -> None:
    for name in ("my run 1.0_a-b", "paper-s1/003-stiffness=100-Q=1e+06", "x" * 100):
        assert Scenario.from_dict({**_paper(), "name": name}).name == name
    with pytest.raises(ConfigError, match="plain name"):
        check_name("s/003-k=1", runs=False)  # a sweep's own name is plain
    args = build_parser().parse_args(["run", "--set", "name=my-run", "--set", "description=d"])
    assert scenario_from_args(args).name == "my-run"
    argv = ["run", "--set", "name=../../etc", "--out", str(tmp_path / "o")]
    _cli_error(capsys, argv, "name must be a plain name", "got '../../etc'")
    own = tmp_path / "my scenario!.toml"  # a default name from a file's stem is made plain
    own.write_text(_toml({k: v for k, v in _paper().items() if isinstance(v, dict)}))
    assert Scenario.load(own).name == "my scenario_"


def test_a_urdf_robot_named_like_a_path_still_runs(tmp_path: Path, monkeypatch, capsys) -> None:
    """A generic scenario's name comes from the URDF: it is made plain, not refused."""
    evil = tmp_path / "evil.urdf"
    urdf = (
        (ARMS / "so100.urdf").read_text().replace('<robot name="so_arm100">', '<robot name="../x">')
    )
    evil.write_text(urdf)
    data = generic_scenario(str(evil))
    assert data["name"] == "_x-ball" and Scenario.from_dict(data).name == "_x-ball"
    monkeypatch.chdir(tmp_path)
    argv = ["run", "--urdf", str(evil), "--plant", "ideal", "--trials", "1", "--no-viewer-html"]
    assert main(argv) in (0, 1), capsys.readouterr().err
    assert (tmp_path / "results" / "_x-ball" / "summary.json").is_file()
    assert not (tmp_path.parent / "x-ball").exists()


def _numeric_keys() -> list[tuple[str, str, bool]]:
    """Every (section, key, takes a list) of the paper scenario whose value holds numbers."""
    found = []
    for section in SECTIONS:
        if section == "environment":
            keys = environment_keys("divergent_field")
        elif section == "reference":
            keys = dataclass_keys(scenario_module.BezierSection)
        elif section == "sensor":
            keys = signature_keys(scenario_module.ForceSensor.__init__)
        else:
            keys = dataclass_keys(SECTIONS[section])
        for name, key in keys.items():
            kind = key.kind.name
            if "number" in kind or "integer" in kind:
                found.append((section, name, kind.startswith("a list")))
    return found


_EDGES = [1e308, -1e308, -0.0, 0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 2**70, -(2**70),
          10**400, 1e12, 1e-12, 0, 1, -1, 2**63, 2**63 - 1]  # fmt: skip


# derandomize: the same examples every run; every one of the 833 (key, edge, entry) cases was
# explored by hand (load, build, controller), all clean
@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    database=None,
    derandomize=True,
)
@given(st.sampled_from(_numeric_keys()), st.sampled_from(_EDGES), st.integers(0, 1))
def test_edge_values_of_every_numeric_key_build_or_raise_one_line(key, edge, index) -> None:
    section, name, listed = key
    data = _paper()
    table = data.setdefault(section, {})
    if listed:
        value = (
            list(table.get(name, [0.0, 0.0])) if isinstance(table.get(name), list) else [0.5] * 2
        )
        value[index % len(value)] = edge
    else:
        value = edge
    table[name] = value
    try:
        setup = build(Scenario.from_dict(data))
        if setup.scenario.learning.plant == "arm":
            setup.controller()
    except IlcPinError as e:
        _one_line(e)


# ---------------------------------------------------------------------------------- sweeps


def _count_scenarios(monkeypatch) -> list[int]:
    """A counter of the scenarios checked (each is a Scenario.from_dict)."""
    calls = [0]
    original = Scenario.from_dict.__func__

    def counted(cls, data):
        calls[0] += 1
        return original(cls, data)

    monkeypatch.setattr(Scenario, "from_dict", classmethod(counted))
    return calls


def test_a_sweep_of_a_million_points_is_refused_before_any_point_is_made(monkeypatch) -> None:
    calls = _count_scenarios(monkeypatch)
    axes = {"cost.Q": {"start": 1.0, "stop": 2.0, "num": 1000}, "cost.R": list(range(1, 1001))}
    with pytest.raises(ConfigError) as error:
        Sweep.from_dict({"name": "big", "base": "paper-s1-ks100", "axes": axes})
    _one_line(error.value, "1000000 points (1000 × 1000)", f"maximum of {MAX_POINTS}",
              "split it into several sweeps")  # fmt: skip
    assert calls[0] == 0

    def no_linspace(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a range was made before its size was checked")

    monkeypatch.setattr(np, "linspace", no_linspace)
    huge = {"cost.Q": {"start": 1.0, "stop": 2.0, "num": 10**12}}
    with pytest.raises(ConfigError) as error:
        Sweep.from_dict({"name": "big", "base": "paper-s1-ks100", "axes": huge})
    _one_line(error.value, "cost.Q: num = 1000000000000 is above the maximum of 100000")


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        ({"name": "../up"}, "the sweep's name must be a plain name"),
        ({"name": "s/001-x"}, "the sweep's name must be a plain name"),
        ({"base": 3}, "a sweep's base must be a string"),
        ({"axes": {"cost.Q": {"start": "a", "stop": 1, "num": 2}}}, "start must be a finite"),
        ({"axes": {"cost.Q": {"start": 1, "stop": 1e400, "num": 2}}}, "stop must be a finite"),
        ({"axes": {"cost.Q": {"start": 1, "stop": 2, "num": 2.0}}}, "num must be a positive"),
        ({"axes": {"cost.Q": {"start": 1, "stop": 2, "num": 2, "step": 1}}}, "unknown ['step']"),
        ({"axes": {"learning.substeps": [1, 10**9]}}, "[learning] substeps = 1000000000"),
    ],
)
def test_bad_sweeps_are_one_line(data: dict, fragment: str) -> None:
    with pytest.raises(ConfigError) as error:
        Sweep.from_dict({"name": "s", "base": "paper-s1-ks100", **data})
    _one_line(error.value, fragment)


def test_a_large_sweep_streams_its_points_and_starts_at_once(monkeypatch, tmp_path) -> None:
    """10⁵ points: a few scenarios are checked when loaded, and run 1 starts straight after."""
    calls = _count_scenarios(monkeypatch)
    axes = {
        "environment.stiffness": {"start": 10.0, "stop": 500.0, "num": 100},
        "cost.R": {"start": 0.1, "stop": 10.0, "num": 1000, "scale": "log"},
    }
    sweep = Sweep.from_dict({"name": "big", "base": "paper-s1-ks100", "axes": axes})
    assert sweep.count == MAX_POINTS and calls[0] <= 10
    ran: list[str] = []

    def fake_run(data: dict, folder: str, plots: bool, viewer: bool) -> dict:
        ran.append(Path(folder).name)
        return {"success": True, "V": 1.0, "trials_used": 1, "error": ""}

    class Enough(Exception):
        pass

    def on_run(row: dict) -> None:
        if len(ran) == 3:
            raise Enough

    monkeypatch.setattr(sweep_runs, "run_point", fake_run)
    before = calls[0]
    with pytest.raises(Enough):
        run_sweep(sweep, tmp_path / "out", workers=1, plots=False, on_run=on_run)
    assert calls[0] == before  # points are made as they run; run_point checks each
    assert ran == [p.label for p in (sweep.point(0), sweep.point(1), sweep.point(2))]
    assert len(read_csv(tmp_path / "out" / "sweep.csv")) == 3


def test_points_are_counted_and_indexed_without_being_made() -> None:
    sweep = Sweep.from_dict(
        {
            "name": "s",
            "base": "paper-s1-ks100",
            "axes": {"environment.stiffness": [10.0, 20.0, 30.0], "seed": [1, 2]},
            "zip": {"cost.Q": [1.0, 2.0], "cost.R": [3.0, 4.0]},
        }
    )
    points = sweep.points()
    assert sweep.count == len(points) == 12
    assert all(sweep.point(p.index) == p for p in points)
    with pytest.raises(ConfigError, match="no point 12"):
        sweep.point(12)
    long = SweepPoint(7, {f"section.key{i}": 1.2345 for i in range(40)})
    other = SweepPoint(7, {f"section.key{i}": 1.2346 for i in range(40)})
    assert len(long.label) <= 100 and long.label != other.label


# --------------------------------------------------------------------------------- workers


@pytest.mark.parametrize(
    ("address", "reason"),
    [
        ("tcp://127.0.0.1:1", "(Connection refused)"),
        ("not a url", "not an address of the form tcp://HOST:PORT"),
        ("tcp://nohost.invalid:8786", "could not connect"),
        ("http://127.0.0.1:8786", "not an address of the form"),
        ("tcp://127.0.0.1:99999", "port 99999 is not from 1 to 65535"),
        ("", "not an address of the form"),
    ],
)
def test_an_unusable_scheduler_is_one_line(tmp_path: Path, capsys, address, reason) -> None:
    start = time.monotonic()
    out = tmp_path / "out"
    argv = ["sweep", "paper-s1", "--backend", "dask", "--scheduler", address, "--out", str(out)]
    _cli_error(capsys, argv, f"could not connect to the Dask scheduler at {address!r}", reason,
               "dask scheduler", "drop --scheduler")  # fmt: skip
    assert not out.exists()  # checked before anything is written
    assert time.monotonic() - start < 10 + 5  # the connect timeout is 5 s
    with pytest.raises(WorkerError):
        check_scheduler(address)


def test_too_many_workers_are_refused_before_anything_is_written(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    argv = ["sweep", "paper-s1", "--workers", "1000", "--out", str(out)]
    _cli_error(capsys, argv, "workers = 1000 is above the maximum of 256 processes")
    assert not out.exists()


def test_a_sweep_that_stops_on_dead_workers_keeps_its_finished_runs(monkeypatch, tmp_path) -> None:
    sweep = Sweep.from_dict({"name": "s", "base": "paper-s1-ks100", "axes": {"cost.Q": [1, 2, 3]}})

    def dying(tasks, backend, workers, scheduler):
        point, _ = next(iter(tasks))
        yield point, {"success": True, "V": 1.0, "trials_used": 1, "error": ""}
        raise WorkerError("worker processes died 3 times in a row with no run to blame")

    monkeypatch.setattr(sweep_runs, "run_points", dying)
    with pytest.raises(WorkerError) as error:
        run_sweep(sweep, tmp_path / "out", plots=False)
    _one_line(error.value, "died 3 times in a row", "the 1 finished runs are kept in",
              "rerunning the sweep does the rest")  # fmt: skip
    assert [r["success"] for r in read_csv(tmp_path / "out" / "sweep.csv")] == ["True"]


def test_sigkill_of_a_worker_fails_only_its_run_and_the_pool_is_replaced() -> None:
    tasks = [(k, (k,)) for k in ("a", "b", "die", "c", "d", "e")]
    results = dict(workers.run_local(iter(tasks), 2, die_on))
    assert results.pop("die") == {"success": False, "error": WORKER_DIED}
    assert results == {k: {"success": True, "key": k} for k in "abcde"}


def test_sigkill_of_every_worker_fails_every_run_but_the_sweep_ends() -> None:
    """Each dying run is blamed and recorded: the pool is replaced and the rest go on."""
    tasks = [(k, (k,)) for k in "abc"]
    results = dict(workers.run_local(iter(tasks), 2, always_die))
    assert results == {k: {"success": False, "error": WORKER_DIED} for k in "abc"}


def test_sigkill_with_no_run_to_blame_stops_with_a_worker_error(monkeypatch) -> None:
    """Pools that die 3 times in a row with no run to blame (say, at start) stop the sweep."""
    monkeypatch.setattr(workers, "_drain", lambda started: {})  # no worker said what it ran
    tasks = [(k, (k,)) for k in "abcdefgh"]
    with pytest.raises(WorkerError) as error:
        list(workers.run_local(iter(tasks), 2, always_die))
    _one_line(error.value, "worker processes died 3 times in a row with no run to blame")


def _children(pid: int) -> list[int]:
    """The pool processes of process ``pid`` (spawned children)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            command = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"spawn_main" in command:
            found.append(int(entry.name))
    return found


def test_sigkill_of_a_pool_process_mid_sweep_records_its_run_and_goes_on(tmp_path: Path) -> None:
    sweep_file = tmp_path / "killable.toml"
    sweep_file.write_text(KILLABLE)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "ilc_pin", "sweep", str(sweep_file), "--out", str(out),
               "--workers", "2", "--no-plots", "--no-viewer-html"]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline:
        runs = out / "runs"
        if runs.is_dir() and len(list(runs.iterdir())) >= 4 and len(_children(process.pid)) == 2:
            break  # both workers are running one of the two long points
        time.sleep(0.05)
    time.sleep(0.3)
    os.kill(_children(process.pid)[0], signal.SIGKILL)
    stdout, stderr = process.communicate(timeout=600)
    assert process.returncode == 1, stderr
    rows = read_csv(out / "sweep.csv")
    assert len(rows) == 6
    assert [r["error"] for r in rows if r["success"] != "True"] == [WORKER_DIED]
    assert "Traceback" not in stderr and "failed: runs/" in stdout
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert "5 of 6 runs already finished" in rerun.stdout
    assert all(r["success"] == "True" for r in read_csv(out / "sweep.csv"))


def test_the_deepcopy_of_a_sweep_definition_is_small() -> None:
    """A sweep keeps its axes, not its points: its definition grows with Σ values, not Π."""
    axes = {"cost.Q": {"start": 1.0, "stop": 2.0, "num": 300}, "cost.R": list(range(1, 301))}
    sweep = Sweep.from_dict({"name": "s", "base": "paper-s1-ks100", "axes": axes})
    assert sweep.count == 90_000 and len(json.dumps(sweep.definition)) < 100_000
    assert math.prod(len(v) for v in sweep.axes.values()) == sweep.count
    assert copy.deepcopy(sweep.definition) == sweep.definition
