"""References the arm cannot follow are refused before a trial (experiment.feasibility)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ilc_pin.cost import CostParts
from ilc_pin.environments.free import NoEnvironment
from ilc_pin.experiment.feasibility import LIMIT_MARGIN, ReachCheck
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.learning import learn
from ilc_pin.learning.outcome import TrialOutcome
from ilc_pin.learning.paper import PaperLearner
from ilc_pin.learning.prediction import ideal_batch
from ilc_pin.model.posture import reach


@pytest.fixture(scope="module")
def paper_arm():
    setup = build(Scenario.load("paper-s1-ks100"))
    return setup, ReachCheck(setup)


def free_path(setup, theta: np.ndarray) -> np.ndarray:
    """The free-space path of the target impedance, in world coordinates, every 10 ms."""
    thetas = np.asarray(theta, dtype=float)[None, :]
    x, _, _ = ideal_batch(
        setup.impedance, NoEnvironment(2), lambda t: setup.reference.sample(t, thetas),
        400, 0.01, 10, 1e3,
    )  # fmt: skip
    return x[:, 0] + setup.origin


@pytest.mark.parametrize("theta", [[5.0, 3.0], [2.5, 1.5], [1.25, 0.75]])
def test_the_paper_start_and_its_first_back_offs_leave_the_reach(paper_arm, theta) -> None:
    """Refused by inverse kinematics, and by geometry: the path passes farther from the
    shoulder (the base joint, at the world origin) than the two 0.45 m links reach."""
    setup, check = paper_arm
    why = check(np.array(theta))
    assert "leaves the arm's reach" in why
    assert np.linalg.norm(free_path(setup, theta), axis=1).max() > reach(setup.arm) == 0.9


@pytest.mark.parametrize("theta", [[0.625, 0.375], [0.41, 0.30], [0.0, 0.0]])
def test_references_inside_the_workspace_pass(paper_arm, theta) -> None:
    setup, check = paper_arm
    assert check(np.array(theta)) == ""
    assert np.linalg.norm(free_path(setup, theta), axis=1).max() < 0.9


def test_three_trials_from_the_paper_start_all_run_on_the_arm(tmp_path: Path) -> None:
    """θ₀ = [5, 3]: no trial is spent on a reference out of reach; all three trials are ok."""
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 3})
    result = run(scenario, tmp_path / "out", workers=1)
    assert [row["status"] for row in result.summary["trials"]] == ["ok"] * 3
    refused = [o.theta.tolist() for o in result.history.screened]
    assert refused == [[5.0, 3.0], [2.5, 1.5], [1.25, 0.75]]
    assert result.summary["trials"][0]["theta"] == [0.625, 0.375]  # the first back-off inside


def test_a_learner_whose_every_proposal_is_refused_stops_without_a_trial() -> None:
    ran: list[np.ndarray] = []

    def evaluate(theta: np.ndarray) -> TrialOutcome:
        ran.append(theta)
        raise AssertionError("nothing may run")

    history = learn(PaperLearner(np.array([1.0])), evaluate, 10, screen=lambda theta: "no")
    assert not ran and not history.outcomes
    assert len(history.screened) == 40
    assert "were all refused before a trial" in history.stopped


def test_a_partly_refused_proposal_runs_the_rest_and_tells_all_in_order() -> None:
    """The paper law's two candidates: the refused one is told as failed, the other as run."""
    learner = PaperLearner(np.array([1.0]), sigma0=0.5)

    def evaluate(theta: np.ndarray) -> TrialOutcome:
        return TrialOutcome(theta, CostParts(float(theta[0] ** 2), 0.0))

    history = learn(learner, evaluate, 2, screen=lambda theta: "too far" if theta[0] > 1 else "")
    assert [o.theta.tolist() for o in history.outcomes] == [[1.0], [0.5]]
    assert [o.theta.tolist() for o in history.screened] == [[1.5]]
    assert history.screened[0].screened == "too far" and not history.screened[0].feasible


@pytest.mark.parametrize("size", [1, 2, 3, 4])
def test_the_closed_form_determinants_are_numpys(size: int) -> None:
    from ilc_pin.experiment.feasibility import _determinant

    J = np.random.default_rng(size).normal(size=(size, 7))
    assert _determinant(J @ J.T) == pytest.approx(np.linalg.det(J @ J.T), rel=1e-12)


def test_a_path_that_needs_a_joint_near_its_limit_is_refused(paper_arm) -> None:
    """θ = 0: the elbow's largest angle on the path, q_max, lies above its start.

    With the upper limit moved so that the screen's band (the limits less
    LIMIT_MARGIN of the range) ends 0.01 rad below q_max, the path is refused
    although it is inside the limit itself; with the band 0.02 rad above q_max it passes.
    """
    setup, check = paper_arm
    theta = np.zeros(2)
    assert check(theta) == ""
    q, path = np.array(setup.q0), []
    for target in free_path(setup, theta):
        q = check._follow(q, target)[0]
        path.append(q)
    elbow = np.array(path)[:, 1]
    top = elbow.max()
    assert top > setup.q0[1] + 0.05
    model = setup.arm.model
    saved = model.upperPositionLimit.copy()
    lower = model.lowerPositionLimit[1]
    try:
        for band, passes in ((top - 0.01, False), (top + 0.02, True)):
            upper = (band - LIMIT_MARGIN * lower) / (1.0 - LIMIT_MARGIN)  # band = u − M (u − l)
            assert upper > top  # the path itself stays inside the limit
            model.upperPositionLimit[1] = upper
            verdict = ReachCheck(setup)(theta)
            assert (verdict == "") is passes, (upper, top, verdict)
    finally:
        model.upperPositionLimit[:] = saved
