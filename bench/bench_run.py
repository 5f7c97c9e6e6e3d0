"""Benchmark: a whole ``ilc-pin run`` against a pure-Python controller-and-plant loop.

Both simulate the 1 ms steps of the paper's 2-link arm under the adaptive
impedance controller (paper-s1-ks100), measured in this run:

* **baseline**: ``bench/baseline.py``'s ``BaselineStep``, the controller tick
  and the RK4 plant step in NumPy with Pinocchio called per tick, the
  yardstick of ``bench_controller.py``. Steps per second over 4 s trials.
* **whole run**: ``ilc-pin run paper-s1-ks100 --trials 20 --workers 1`` as a
  user types it, in a fresh process: start-up, build (cached libraries),
  the learner with its predictions and its reach checks, every trial saved,
  the summary. Steps per second = 20 trials × 4000 steps / wall time.
  Measured through the library's ``run`` (what the CLI calls, without the
  figures and ``viewer.html``), and as the CLI, with them.

Target of the learner issue: the whole run ≥ 10× the baseline's steps per
second. Run: ``python bench/bench_run.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from baseline import BaselineStep
from timing import ilc_pin_command, wall_seconds

from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build

TRIALS = 20
STEPS = 4000  # a 4 s trial at 1 kHz
LIBRARY_RUN = """
import sys
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": %d})
result = run(scenario, sys.argv[1], workers=1)
assert result.summary["best"] is not None
"""


def baseline_steps_per_second(steps: int) -> float:
    """Steps per second of the NumPy + Pinocchio loop on the scenario's arm and field."""
    setup = build(Scenario.load("paper-s1-ks100"))
    loop = BaselineStep(setup.controller(), setup.true_arm, setup.environment)
    reference = setup.reference.at(setup.theta0 * 0.1)
    q, dq = setup.q0.copy(), np.zeros(setup.arm.nv)
    loop.reset(q, dq)
    start = time.perf_counter()
    for k in range(steps):
        q, dq, _ = loop.step(k * 1e-3, q, dq, reference(k * 1e-3))
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    baseline, library, cli = [], [], []
    with tempfile.TemporaryDirectory(prefix="ilc-pin-bench-") as tmp:
        for k in range(args.repeats):
            baseline.append(baseline_steps_per_second(STEPS))
            folder = Path(tmp) / f"library-{k}"
            library.append(wall_seconds([sys.executable, "-c", LIBRARY_RUN % TRIALS, str(folder)]))
            folder = Path(tmp) / f"cli-{k}"
            command = [*ilc_pin_command(), "run", "paper-s1-ks100", "--trials", str(TRIALS)]
            cli.append(wall_seconds([*command, "--workers", "1", "--out", str(folder)]))
    rate = statistics.median(baseline)
    steps = TRIALS * STEPS
    print(f"paper-s1-ks100, {TRIALS} trials × {STEPS} steps, medians of {args.repeats}")
    print(f"  baseline (NumPy + Pinocchio per tick)      {rate:10.0f} steps/s")
    for label, times in (("whole run, library (no figures)", library), ("whole run, CLI", cli)):
        seconds = statistics.median(times)
        print(
            f"  {label:<40} {steps / seconds:10.0f} steps/s  ({seconds:.2f} s)  "
            f"{steps / seconds / rate:5.1f}× the baseline"
        )


if __name__ == "__main__":
    main()
