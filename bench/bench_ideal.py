"""Benchmark: one ideal-plant trial, compiled against NumPy, in one run.

The ideal plant (eq. 6 integrated with the true environment) runs every
trial of ``[learning] plant = "ideal"``: ``ilc-pin reproduce``, the learner
benchmarks and the learner's tests. On paper-s1-ks100 (a 4 s trial at 1 kHz,
4 RK4 steps per sample) from θ = [0.6, 0.4], this prints the median wall time
of one whole trial (``ideal_rollout``: reference, integration, record):

* compiled: the C trial of ``ilc_pin/sim/ideal_compiled.py``;
* NumPy: ``integrate_ideal``'s loop, the implementation before it;

their ratio, and the largest difference of the two paths and of V.

Run: ``python bench/bench_ideal.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import numpy as np
from timing import median_iqr

import ilc_pin.sim.ideal as ideal
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import IDEAL_PERIOD, ideal_rollout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"})
    setup = build(scenario)
    theta = np.array([0.6, 0.4])

    def trial():  # noqa: ANN202
        return ideal_rollout(setup, setup.environment, theta, IDEAL_PERIOD)

    def timed(repeats: int) -> tuple[float, float, object]:
        rollout = trial()  # warm: builds the library once
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            rollout = trial()
            samples.append(time.perf_counter() - start)
        median, iqr = median_iqr(samples)
        return median, iqr, rollout

    fast, fast_iqr, compiled = timed(args.repeats)
    with mock.patch.object(ideal, "_compiled", lambda environment, m: None):
        slow, slow_iqr, numpy = timed(max(3, args.repeats // 3))
    gap = float(np.abs(compiled.x - numpy.x).max())
    values = [r.cost(setup.cost).total for r in (compiled, numpy)]
    print(f"paper-s1-ks100, one ideal trial of {len(compiled.t)} samples, θ = {theta.tolist()}")
    print(f"  compiled      {1e3 * fast:8.2f} ms  (IQR {1e3 * fast_iqr:.2f})")
    print(f"  NumPy         {1e3 * slow:8.2f} ms  (IQR {1e3 * slow_iqr:.2f})")
    print(f"  ratio         {slow / fast:8.1f}×")
    print(f"  max |Δx| = {gap:.1e} m, V {values[0]:.12g} against {values[1]:.12g}")


if __name__ == "__main__":
    main()
