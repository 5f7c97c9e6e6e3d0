"""Scenario runs: results folders, the CLI, and resuming a killed run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ilc_pin.app.cli import main
from ilc_pin.app.outputs import write_outputs
from ilc_pin.errors import ConfigError, ResultsError
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario, scenario_names
from ilc_pin.experiment.setup import build
from ilc_pin.sim.rollout import Rollout

PAPER_CASES = [
    "paper-s1-ks10",
    "paper-s1-ks100",
    "paper-s1-ks500",
    "paper-s2-q100-r1",
    "paper-s2-q1-r100",
]


def test_shipped_scenarios_load_and_build() -> None:
    assert set(scenario_names()) == {*PAPER_CASES, "paper-experiment", "panda-wall"}
    for name in scenario_names():
        setup = build(Scenario.load(name))
        assert setup.reference.n_params == len(setup.theta0)
    s1 = build(Scenario.load("paper-s1-ks100"))
    assert np.allclose(s1.theta0, [5, 3]) and np.allclose(s1.neutral_theta(), 0, atol=1e-12)
    assert np.allclose(s1.impedance.Xi, 3 * np.eye(2)) and np.allclose(
        s1.impedance.Omega, 2 * np.eye(2)
    )
    q100 = build(Scenario.load("paper-s2-q100-r1"))
    assert q100.cost.Q == 100.0 and q100.cost.R == 1.0


def test_bad_scenarios_are_explained(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no scenario named 'nope'.*paper-s1-ks100"):
        Scenario.load("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text('[learning]\nlerner = "paper"\n')
    with pytest.raises(ConfigError, match=r"unknown key 'lerner'; did you mean 'learner'\?"):
        Scenario.load(bad)
    bad.write_text("[learning\n")
    with pytest.raises(ConfigError, match="malformed TOML"):
        Scenario.load(bad)
    with pytest.raises(
        ConfigError, match=r"learner must be one of 'paper', 'trust-region', got 'sgd'"
    ):
        Scenario.load("paper-s1-ks100").with_overrides(**{"learning.learner": "sgd"})
    with pytest.raises(ConfigError, match=r"got 'trust_region'; did you mean 'trust-region'\?"):
        Scenario.load("paper-s1-ks100").with_overrides(**{"learning.learner": "trust_region"})


def test_run_writes_results_folder(tmp_path: Path) -> None:
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.plant": "ideal", "learning.trials": 4}
    )
    result = run(scenario, tmp_path / "out")
    write_outputs(result)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["finished"] and summary["trials_used"] == 4
    assert summary["config"]["environment"]["stiffness"] == 100.0
    assert {"ilc_pin", "pinocchio", "casadi"} <= set(summary["versions"])
    files = sorted((tmp_path / "out" / "trials").glob("*.npz"))
    assert len(files) == 4
    first = Rollout.load(files[0])
    assert first.meta["theta"] == [5.0, 3.0] and first.plant == "ideal"
    V = [row["V"] for row in summary["trials"]]
    assert V[0] == pytest.approx(first.cost(build(scenario).cost).total)
    assert summary["best"]["V"] == min(V)
    for name in ("trajectories.png", "force.png", "learning.png"):
        assert (tmp_path / "out" / name).stat().st_size > 10_000
    assert result.history.best_so_far[-1] == min(V)
    with pytest.raises(ResultsError, match="already holds a run"):
        run(scenario, tmp_path / "out")


def test_cli_scenarios_and_run(tmp_path: Path, capsys) -> None:
    assert main(["scenarios"]) == 0
    assert "paper-s1-ks500" in capsys.readouterr().out
    code = main(
        [
            "run",
            "paper-s1-ks10",
            "--plant",
            "ideal",
            "--trials",
            "3",
            "--learner",
            "paper",
            "--out",
            str(tmp_path / "cli"),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0 and "best: trial" in out and "paper learner, 3 trials" in out


def test_reproduce_writes_a_report_that_checks_the_claims(tmp_path: Path) -> None:
    from ilc_pin.app.reproduce import reproduce

    path = reproduce(tmp_path / "repro", trials=3, plant="ideal", plots=False, workers=2)
    text, beyond = path.read_text().split("## Learning the target impedance")
    serial = reproduce(tmp_path / "serial", trials=3, plant="ideal", plots=False, impedance=False)
    ten = "\n".join(line for line in text.splitlines() if "+impedance" not in line)
    assert serial.read_text().strip() == ten.strip()  # the same ten runs, one at a time
    assert text.count("| paper-s") == 15  # five cases × two learners, and with the impedance
    assert text.count("| trust-region+impedance |") == 5 and beyond.count("| paper-s") == 5

    def rows(part: str) -> list[list[str]]:
        return [[c.strip() for c in line.split("|")] for line in part.splitlines()
                if line.startswith("| paper-s")]  # fmt: skip

    best = {(cells[1], cells[2]): float(cells[5]) for cells in rows(text)}  # best adapted V
    for cells in rows(beyond):  # case | V alone | V with the impedance | change
        alone, joint = float(cells[2]), float(cells[3])
        assert alone == pytest.approx(best[(cells[1], "trust-region")], abs=1e-4)
        assert joint == pytest.approx(best[(cells[1], "trust-region+impedance")], abs=1e-4)
        change = float(cells[4].rstrip(" %"))
        # the change is printed to 0.05 %, from the V before they were rounded to 5e-5
        rounding = 0.05 + 100 * 5e-5 * (1 / alone + joint / alone**2)
        assert change == pytest.approx(100 * (joint / alone - 1), abs=rounding + 1e-9)
    for claim in (
        "V decreases over trials",
        "Stiffer K_s ends farther",
        "(Q = 1, R = 100) ends farther",
    ):
        assert text.count(claim) == 2
        assert all(
            ("holds" in line or "FAILS" in line) for line in text.splitlines() if claim in line
        )
    # the initial force burst K_s (r₀ − |c|) is θ-independent: the report names it apart
    centre = np.array([-0.1, 0.25])
    burst = 100.0 * (0.3 - np.linalg.norm(centre))
    assert f"| {burst:.3f} |" in text


def test_parallel_trials_give_the_serial_run(tmp_path: Path, monkeypatch) -> None:
    """The two trials of one proposal on 2 processes: the same summary, trial for trial, as 1.

    The paper's law proposes both signs of its learning rate at once.
    """
    import ilc_pin.experiment.trials as runner_module

    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.trials": 7, "reference.theta0": [0.6, 0.4], "learning.learner": "paper"}
    )
    pools: list[int] = []
    original = runner_module.TrialPool.__init__

    def counting(self, scenario, plant, workers) -> None:  # noqa: ANN001
        pools.append(workers)
        original(self, scenario, plant, workers)

    monkeypatch.setattr(runner_module.TrialPool, "__init__", counting)
    serial = run(scenario, tmp_path / "serial", workers=1)
    assert pools == []
    parallel = run(scenario, tmp_path / "parallel", workers=2)
    assert pools == [2]  # the law's two candidates went to the pool
    sizes = {len(o.rollout.t) for o in parallel.history.outcomes if o.rollout is not None}
    assert sizes == {4001}
    assert serial.summary["trials"] == parallel.summary["trials"]
    assert serial.summary["best"] == parallel.summary["best"]
    # trials 1 and 2 (from 0) are the two candidates of one proposal: they start from the
    # same estimate, which trial 0 left; trial 2 does not start from what trial 1 left
    trials = [Rollout.load(p) for p in sorted((tmp_path / "parallel" / "trials").glob("*.npz"))]
    assert trials[1].meta["theta"] != trials[2].meta["theta"]
    np.testing.assert_array_equal(trials[1].psi[0], trials[0].psi[-1])
    np.testing.assert_array_equal(trials[2].psi[0], trials[0].psi[-1])
    assert not np.array_equal(trials[2].psi[0], trials[1].psi[-1])


def test_the_plant_engine_is_chosen_by_the_scenario_and_recorded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 1})
    python = run(base.with_overrides(**{"plant.engine": "python"}), tmp_path / "py", workers=1)
    compiled = run(base.with_overrides(**{"plant.engine": "compiled"}), tmp_path / "c", workers=1)
    assert python.summary["trials"][0]["engine"] == "python"
    assert compiled.summary["trials"][0]["engine"].startswith("compiled")
    # two engines, one plant: the same trial to the reference engine's tolerance
    assert python.summary["trials"][0]["V"] == pytest.approx(
        compiled.summary["trials"][0]["V"], rel=1e-9
    )
    with pytest.raises(ConfigError, match="did you mean 'python'"):
        base.with_overrides(**{"plant.engine": "pyton"})
    from ilc_pin.sim.engines import ENGINES

    monkeypatch.delitem(ENGINES, "mujoco", raising=False)  # as on a machine without MuJoCo
    with pytest.raises(ConfigError, match=r"needs MuJoCo: pip install 'ilc-pin\[mujoco\]'"):
        base.with_overrides(**{"plant.engine": "mujoco"})
