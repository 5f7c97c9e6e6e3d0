"""Benchmark: whole learning runs on the stand-in robot in real time, against the simulated run.

``ilc-pin run SCENARIO --realtime`` runs every trial through
``ilc_pin.hardware.run_trial`` on :class:`~ilc_pin.hardware.SimulatedRobot`
(the true plant advanced by the wall clock in its own process). For each
scenario this prints the best V of the simulated run (compiled engine) and of
the real-time run with the same trial budget, their ratio, and the deadline
misses of every real-time trial (the target: under 1 % per trial on this
machine, and the best V within 5 % of the simulated one).

Run: ``python bench/bench_realtime_trials.py [--scenarios panda-wall paper-experiment]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario


def best_and_misses(name: str, realtime: bool, out: Path) -> tuple[float, list[int], float, int]:
    """Best V, deadline misses per trial, wall time [s] and ticks per trial of one run."""
    scenario = Scenario.load(name)
    if realtime:
        scenario = scenario.with_overrides(**{"plant.engine": "realtime"})
    start = time.perf_counter()
    result = run(scenario, out, workers=1)
    seconds = time.perf_counter() - start
    rows = result.summary["trials"]
    misses = [int(row.get("deadline_misses", 0)) for row in rows]
    ticks = int(round(scenario.task_trajectory.duration * scenario.controller.rate)) + 1
    return float(min(row["V"] for row in rows if row["status"] == "ok")), misses, seconds, ticks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["panda-wall", "paper-experiment"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenarios:
            simulated, _, sim_s, _ = best_and_misses(name, False, Path(tmp) / f"{name}-sim")
            real, misses, real_s, ticks = best_and_misses(name, True, Path(tmp) / f"{name}-rt")
            worst = max(misses) / ticks
            print(
                f"{name}: best V {simulated:.4g} simulated ({sim_s:.1f} s), {real:.4g} in real "
                f"time ({real_s:.1f} s): {real / simulated - 1:+.2%}; deadline misses per trial "
                f"{misses} of {ticks} ticks (worst {worst:.2%})"
            )


if __name__ == "__main__":
    main()
