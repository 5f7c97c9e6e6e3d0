"""``ilc-pin reproduce``: the paper's five simulation cases, both learners, one report.

For every case and learner it runs the scenario on the chosen plant and
records the best trial's V, its RMS distance from the task, its forces
(the start burst and the peak after it), how far the arm was from its
target impedance, and the trials used; then it checks the paper's qualitative claims one by one
and writes ``report.md``, saying plainly where a claim fails. With
``impedance`` it also learns the target impedance with the reference
(beyond the paper; :mod:`ilc_pin.app.impedance_report`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_text
from ..errors import ConfigError
from ..experiment.results import load_results
from ..experiment.run import run
from ..experiment.scenario import Scenario
from ..learning.outcome import TrialOutcome, best_index
from .impedance_report import JOINT, JOINT_OVERRIDES, impedance_figure, impedance_lines
from .outputs import write_outputs
from .sweep_runs import run_points

CASES = (
    "paper-s1-ks10",
    "paper-s1-ks100",
    "paper-s1-ks500",
    "paper-s2-q100-r1",
    "paper-s2-q1-r100",
)
LEARNERS = ("paper", "trust-region")


@dataclass
class CaseResult:
    """The best trial of one case and learner."""

    case: str
    learner: str
    first_V: float
    adapted_V: float
    best_adapted_V: float
    best_V: float
    rms_distance: float
    start_force: float
    peak_force: float
    impedance_rms: float
    saturated_samples: int
    trials_used: int
    best_trial: int
    impedance: dict[str, list[float]] | None = None

    @property
    def decreased(self) -> bool:
        """The best V on the adapted arm fell below the first V measured on it.

        The first feasible trial runs with the initial estimate (failed trials
        leave it untouched), so on the arm its V belongs to another plant;
        the second feasible trial is the first one on the adapted arm.
        """
        return self.best_adapted_V < self.adapted_V


def reproduce(
    folder: str | Path,
    trials: int | None = None,
    plant: str | None = None,
    on_trial: Callable[[str, int, TrialOutcome], None] | None = None,
    plots: bool = True,
    workers: int = 1,
    on_run: Callable[[str], None] | None = None,
    overrides: dict[str, Any] | None = None,
    impedance: bool = True,
) -> Path:
    """Run every case with both learners and write ``folder/report.md``; returns its path.

    Args:
        folder: Output folder; a case already run there is resumed, not redone.
        trials: Trial budget of every run (default: each scenario's).
        plant: Plant of every run (default: each scenario's).
        on_trial: Called after every trial with the run's label (``workers = 1`` only).
        plots: Write each run's figures.
        workers: Runs at once, in separate processes (see
            :func:`ilc_pin.app.sweep_runs.run_points`).
        on_run: Called with a run's label when it ends (``workers > 1``).
        overrides: ``section.key`` values set in every case (``--set``).
        impedance: Also run every case learning the target impedance with
            the reference (:data:`~ilc_pin.app.impedance_report.JOINT`), and
            write ``impedance.png`` (with ``plots``).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    runs = {
        (case, learner): Scenario.load(case).with_overrides(
            **(overrides or {}),
            **{"learning.learner": learner, "learning.trials": trials, "learning.plant": plant},
        )
        for case in CASES
        for learner in LEARNERS
    }
    if impedance:
        for case in CASES:
            runs[(case, JOINT)] = Scenario.load(case).with_overrides(
                **(overrides or {}),
                **{**JOINT_OVERRIDES, "learning.trials": trials, "learning.plant": plant},
            )
    if workers == 1:
        for (case, learner), scenario in runs.items():
            label = f"{case}/{learner}"

            def callback(i: int, o: TrialOutcome, label: str = label) -> None:
                if on_trial is not None:
                    on_trial(label, i, o)

            out = folder / case / learner
            resume = (out / "summary.json").exists()
            result = run(scenario, out, resume=resume, on_trial=callback, workers=1)
            write_outputs(result, plots=plots)
    else:
        tasks = [
            (key, (scenario.data, str(folder / key[0] / key[1]), plots, True))
            for key, scenario in runs.items()
        ]
        errors = []
        for (case, learner), metrics in run_points(tasks, workers=workers):
            if metrics.get("error") and metrics["error"] != "no trial succeeded":
                errors.append(f"{case}/{learner}: {metrics['error']}")
            if on_run is not None:
                on_run(f"{case}/{learner}")
        if errors:
            raise ConfigError("; ".join(errors))
    outcomes = {key: _outcomes(folder / key[0] / key[1]) for key in runs}
    results = [_summarise(case, learner, outcomes[(case, learner)]) for case, learner in runs]
    text = _markdown(results, trials, plant)
    if impedance:
        best = {(r.case, r.learner): r.best_adapted_V for r in results}
        found = {r.case: r.impedance for r in results if r.learner == JOINT}
        text += "\n".join(["", *impedance_lines(CASES, best, found), ""])
        if plots:
            impedance_figure(folder / "impedance.png", CASES, outcomes)
    path = folder / "report.md"
    write_text(path, text)
    return path


def _outcomes(folder: Path) -> list[TrialOutcome]:
    """The trials of a finished run, read back from its folder."""
    scenario, _, rollouts = load_results(folder)
    return [
        TrialOutcome(
            np.array(r.meta["theta"]), None if r.failed else r.cost(scenario.cost), None, r
        )
        for r in rollouts
    ]


def _summarise(case: str, learner: str, outcomes: list[TrialOutcome]) -> CaseResult:
    nan = float("nan")
    values = [o.value for o in outcomes]
    best = best_index(values)
    if best is None:
        return CaseResult(
            case, learner, nan, nan, nan, nan, nan, nan, nan, nan, 0, len(outcomes), -1
        )
    feasible = [i for i, o in enumerate(outcomes) if o.feasible]
    # the best trial on the adapted arm: after the first feasible one (see CaseResult.decreased)
    adapted = best_index([v if i > feasible[0] else np.inf for i, v in enumerate(values)])
    chosen = best if adapted is None else adapted
    rollout = outcomes[chosen].rollout
    assert rollout is not None
    metrics = rollout.meta["metrics"]
    return CaseResult(
        case,
        learner,
        first_V=values[feasible[0]],
        adapted_V=values[feasible[1]] if len(feasible) > 1 else nan,
        best_adapted_V=values[adapted] if adapted is not None else nan,
        best_V=values[best],
        rms_distance=rollout.rms_distance(),
        start_force=metrics["start_force"],
        peak_force=metrics["peak_force"],
        impedance_rms=metrics["impedance_rms"],
        saturated_samples=metrics["saturated_samples"],
        trials_used=len(outcomes),
        best_trial=chosen,
        impedance=rollout.meta.get("impedance"),
    )


def _claims(results: list[CaseResult]) -> list[str]:
    lines = []
    by = {(r.case, r.learner): r for r in results}
    for learner in LEARNERS:
        rows = [by[(c, learner)] for c in CASES]
        falls = [r.case for r in rows if not r.decreased]
        lines.append(
            f"- **V decreases over trials** ({learner}): "
            + ("holds in all five cases." if not falls else f"FAILS in {', '.join(falls)}.")
        )
        d10, d100, d500 = (by[(c, learner)].rms_distance for c in CASES[:3])
        ordered = d10 < d100 < d500
        lines.append(
            f"- **Stiffer K_s ends farther from the task** ({learner}): RMS distance "
            f"{d10:.4f} (K_s = 10) < {d100:.4f} (100) < {d500:.4f} (500) m: "
            + ("holds." if ordered else "FAILS: the distances are not in that order.")
        )
        q100, r100 = by[("paper-s2-q100-r1", learner)], by[("paper-s2-q1-r100", learner)]
        holds = r100.rms_distance > q100.rms_distance
        lines.append(
            f"- **(Q = 1, R = 100) ends farther than (Q = 100, R = 1)** ({learner}): "
            f"{r100.rms_distance:.4f} vs {q100.rms_distance:.4f} m: "
            + ("holds." if holds else "FAILS.")
        )
    return lines


def _markdown(results: list[CaseResult], trials: int | None, plant: str | None) -> str:
    header = [
        "# ilc-pin: the paper's simulation cases",
        "",
        f"Plant: {plant or 'as in each scenario (arm)'}; trials per run: "
        f"{trials or 'as in each scenario'}. Each row is the best trial of one run. "
        "'first V' is the first feasible trial, run with the controller's initial estimate; "
        "'first adapted V' the next one, the first on the adapted arm; the decrease claim "
        "compares the best adapted V against it. Distance, forces, impedance error and trial "
        "number are those of the best adapted trial: 'start burst' is the largest force "
        "while the force only falls from its value at t = 0, which no reference can change; "
        "'peak force' the largest after it; 'impedance error' the RMS of "
        "M_D ẍ + C_D ẋ + G_D (x − x_r) − f_ext, zero for an arm that obeys its target; "
        "'saturated' the control ticks at a torque limit, the usual reason for that error.",
        "",
        "| case | learner | first V | first adapted V | best adapted V | best V "
        "| RMS distance from task [m] | start burst [N] | peak force [N] "
        "| impedance error [N] | saturated | best adapted trial | trials used |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [
        f"| {r.case} | {r.learner} | {r.first_V:.4f} | {r.adapted_V:.4f} "
        f"| {r.best_adapted_V:.4f} | {r.best_V:.4f} "
        f"| {r.rms_distance:.4f} "
        f"| {r.start_force:.3f} | {r.peak_force:.3f} | {r.impedance_rms:.3f} "
        f"| {r.saturated_samples} | {r.best_trial + 1} | {r.trials_used} |"
        for r in results
    ]
    claims = ["", "## The paper's claims, checked", "", *_claims(results), ""]
    return "\n".join(header + rows + claims)
