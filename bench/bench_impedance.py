"""Learning the target impedance with the reference, against the reference alone, in one run.

For each of the paper's five simulation cases:

* the reference-only optimum on the ideal plant: the best V of a grid over
  θ (:func:`bench_learner.grid_best`), refined by Nelder–Mead on the same
  exact ideal-plant integration;
* 30 ideal-plant trials of the trust-region learner on the reference alone
  and with ``[learning] impedance = ["G_D", "C_D"]``: best V, and the change
  against the reference-only optimum;
* the same two on the arm plant (30 trials), the best after the first
  trial (which runs with the controller's initial estimate).

Target: with 30 ideal-plant trials, the joint learner's best V at or below
the reference-only optimum in all five cases, and at least 5 % below it for
K_s = 10 and for Q = 100, R = 1. Run: ``python bench/bench_impedance.py``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_learner import grid_best
from scipy.optimize import minimize

from ilc_pin.app.reproduce import CASES
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.learning.prediction import predicted_costs

TRIALS = 30
TARGETS = {"paper-s1-ks10": -5.0, "paper-s2-q100-r1": -5.0}
"""The change [%] against the reference-only optimum the joint learner must reach at least."""


def reference_optimum(name: str) -> float:
    """The lowest V over θ on the ideal plant: the grid's best, refined."""
    setup = build(Scenario.load(name).with_overrides(**{"learning.plant": "ideal"}))
    _, theta = grid_best(name)

    def value(candidate: np.ndarray) -> float:
        batch = candidate[None, :]
        return float(
            predicted_costs(
                setup.impedance, setup.environment,
                lambda times: setup.reference.sample(times, batch),
                setup.task.sample, setup.cost, setup.task.duration, 1, dt=1e-3,
            )[0]
        )  # fmt: skip

    refined = minimize(value, theta, method="Nelder-Mead", options={"xatol": 1e-5, "fatol": 1e-9})
    return float(min(refined.fun, value(theta)))


def best_v(name: str, plant: str, impedance: bool, folder: Path) -> tuple[float, dict | None]:
    """Best V of a 30-trial run, and the impedance it found (None on the reference alone).

    On the arm, the best after the first feasible trial: that one runs with the
    controller's initial estimate, so its V belongs to another plant.
    """
    overrides = {"learning.plant": plant, "learning.trials": TRIALS}
    if impedance:
        overrides["learning.impedance"] = ["G_D", "C_D"]
    result = run(Scenario.load(name).with_overrides(**overrides), folder, workers=1)
    rows = [r for r in result.summary["trials"] if r["V"] is not None]
    if plant == "arm":  # the first runs with the initial estimate: another plant
        rows = rows[1:]
    row = min(rows, key=lambda r: r["V"])
    return float(row["V"]), row.get("impedance")


def main() -> int:
    out = Path(tempfile.mkdtemp(prefix="bench-impedance-"))
    print(f"{TRIALS} trials per run; change against the reference-only optimum (ideal plant)")
    header = (
        f"{'case':<18} {'plant':<6} {'ref. optimum':>12} {'ref. only':>10} {'with G_D, C_D':>14} "
        f"{'change':>8}  {'G_D, C_D found':<18} target"
    )
    print(header)
    met = True
    start = time.perf_counter()
    for name in CASES:
        optimum = reference_optimum(name)
        for plant in ("ideal", "arm"):
            alone, _ = best_v(name, plant, False, out / name / plant / "alone")
            joint, found = best_v(name, plant, True, out / name / plant / "joint")
            baseline = optimum if plant == "ideal" else alone
            change = 100.0 * (joint / baseline - 1.0)
            values = ", ".join(f"{found[k][0]:.3g}" for k in ("G_D", "C_D")) if found else ""
            verdict = ""
            if plant == "ideal":
                ok = change <= TARGETS.get(name, 0.0)
                met &= ok
                verdict = f"{'met' if ok else 'MISSED'} (≤ {TARGETS.get(name, 0.0):+.0f} %)"
            shown = f"{optimum:.5g}" if plant == "ideal" else "–"
            print(
                f"{name:<18} {plant:<6} {shown:>12} {alone:>10.5g} {joint:>14.5g} "
                f"{change:>+7.2f}%  {values:<18} {verdict}"
            )
    print(f"(arm rows: change against the reference-only run; {time.perf_counter() - start:.0f} s)")
    print("target " + ("met" if met else "MISSED"))
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
