"""What ``ilc-pin run`` prints: the refusals where they happened, a legend, the engine once."""

from __future__ import annotations

import numpy as np

from ilc_pin.app.run_report import LEGEND, trial_table, with_refusals
from ilc_pin.cost import CostParts
from ilc_pin.learning.learner import Learner
from ilc_pin.learning.loop import learn
from ilc_pin.learning.outcome import TrialOutcome


class Walk(Learner):
    """Proposes θ = 4, 2, 1, 0.5, ... one at a time: halves after every proposal."""

    def __init__(self) -> None:
        super().__init__(np.array([4.0]))
        self.next = 4.0

    def propose(self) -> np.ndarray:
        return np.array([[self.next]])

    def _update(self, outcomes: list[TrialOutcome]) -> None:
        self.next /= 2


def _history():
    """θ > 1.5 are refused before a trial: 4 and 2 come before trial 1, none after."""
    return learn(
        Walk(),
        lambda theta: TrialOutcome(theta, CostParts(float(theta[0]) ** 2, 0.0)),
        3,
        screen=lambda theta: "too far" if theta[0] > 1.5 else "",
    )


def test_refusals_are_placed_before_the_trials_that_followed_them() -> None:
    history = _history()
    assert [o.theta[0] for o in history.screened] == [4.0, 2.0]
    assert history.screened_after == [0, 0]
    assert [o.theta[0] for o in history.outcomes] == [1.0, 0.5, 0.25]
    table = ["header", "trial 1", "trial 2", "trial 3"]
    lines = with_refusals(table, history)
    assert lines[0] == "header" and lines[3:] == table[1:]
    assert "θ = [4.0000]: too far" in lines[1] and "θ = [2.0000]: too far" in lines[2]


def test_a_refusal_between_trials_stays_between_them() -> None:
    """The screen refuses θ = 0.5 only: it sits between trial 1 (θ = 1) and trial 2 (0.25)."""
    history = learn(
        Walk(),
        lambda theta: TrialOutcome(theta, CostParts(1.0, 0.0)),
        2,
        screen=lambda theta: "refused" if theta[0] in (4.0, 2.0, 0.5) else "",
    )
    lines = with_refusals(["header", "trial 1", "trial 2"], history)
    assert [line.split(":")[-1].strip() if "not run" in line else line for line in lines] == [
        "header",
        "refused",
        "refused",
        "trial 1",
        "refused",
        "trial 2",
    ]


def test_the_legend_names_every_column_of_the_table() -> None:
    row = {
        "trial": 1,
        "status": "ok",
        "V": 1.0,
        "tracking": 0.5,
        "force": 0.5,
        "peak_force": 0.1,
        "impedance_rms": 0.01,
        "saturated_samples": 0,
        "theta": [0.0],
        "predicted": {"V": 1.0, "peak_force": 0.1},
        "max_force": 0.2,
    }
    header = trial_table({"trials": [row]})[0]
    legend = " ".join(LEGEND)
    for column in ("V", "pred.", "tracking", "force", "peak", "imp.", "saturated"):
        assert column in header and column in legend, column
