"""Whole runs on the MuJoCo plant: learning, the results folder, its figures, viewer and resume.

``tests/test_mujoco.py`` checks the engine trial by trial against the
Pinocchio plant; here the learner runs on MuJoCo as a user would with
``--set plant.engine=mujoco``, and everything downstream of the trials reads
MuJoCo rollouts unchanged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from ilc_pin.app.outputs import write_outputs  # noqa: E402
from ilc_pin.experiment.results import load_results  # noqa: E402
from ilc_pin.experiment.run import run  # noqa: E402
from ilc_pin.experiment.scenario import Scenario  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _scenario(name: str, trials: int, engine: str) -> Scenario:
    return Scenario.load(name).with_overrides(**{"learning.trials": trials, "plant.engine": engine})


def test_scenario_1_learns_on_mujoco_to_the_pinocchio_plants_best(tmp_path: Path) -> None:
    trials = 6
    mujoco = run(_scenario("paper-s1-ks100", trials, "mujoco"), tmp_path / "mj", workers=1)
    pinocchio = run(_scenario("paper-s1-ks100", trials, "auto"), tmp_path / "pin", workers=1)
    assert {row["engine"] for row in mujoco.summary["trials"]} == {"mujoco"}
    first = mujoco.summary["trials"][0]["V"]
    best = mujoco.summary["best"]["V"]
    assert best < 0.9 * first  # it learned on MuJoCo
    assert best == pytest.approx(pinocchio.summary["best"]["V"], rel=0.10)


def test_the_panda_learns_to_press_a_mujoco_wall_from_the_sensed_force(tmp_path: Path) -> None:
    result = run(_scenario("panda-wall", 6, "mujoco"), tmp_path / "panda", workers=1)
    rows = result.summary["trials"]
    assert all(row["status"] == "ok" and row["engine"] == "mujoco" for row in rows)
    assert result.summary["best"]["V"] < 0.8 * rows[0]["V"]  # V falls as it learns
    first = result.rollouts[0]
    pressed = np.linalg.norm(first.f_measured, axis=1)
    assert pressed.max() > 1.0  # the wall 5 cm ahead is met: MuJoCo's contact, sensed
    # the controller saw the tool's sensor, which reads MuJoCo's contact force
    assert np.allclose(first.f_measured, first.f_ext, atol=1e-6 * pressed.max())


def test_figures_viewer_and_resume_read_mujoco_rollouts(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    scenario = _scenario("paper-s1-ks100", 3, "mujoco")

    def interrupt_after_two(index: int, outcome) -> None:
        if index == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(scenario, folder, on_trial=interrupt_after_two, workers=1)
    assert load_results(folder)[1]["trials_used"] == 2
    resumed = run(scenario, folder, resume=True, workers=1)
    whole = run(scenario, tmp_path / "whole", workers=1)
    assert [r["V"] for r in resumed.summary["trials"]] == [r["V"] for r in whole.summary["trials"]]
    written = write_outputs(resumed)
    names = {p.name for p in written}
    assert {"trajectories.png", "estimates.png", "viewer.html"} <= names
    assert all(p.stat().st_size > 10_000 for p in written)
    _, summary, rollouts = load_results(folder)
    assert [r.meta["engine"] for r in rollouts] == ["mujoco"] * 3
    assert summary["trials"][2]["engine"] == "mujoco"
