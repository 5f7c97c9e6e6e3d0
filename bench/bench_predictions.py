"""Benchmark: one proposal's predicted trials, compiled against NumPy, in one run.

The trust-region learner predicts 46 trials per proposal (38 candidates,
then 8 around the best; ``ilc_pin/learning/trust_region.py``) in the
environment it learned from its past trials. On paper-s1-ks100 (ideal plant,
2-link arm, 4 s trials predicted every 8 ms, the step ``prediction_period``
chooses there), with a model of 5, 15 and 30
past trials, this prints the median wall time of those 46 predictions:

* compiled: ``predicted_costs`` (the C kernel of ``ilc_pin/learning/prediction.c``);
* NumPy: the same model and integration in NumPy (``integrate_ideal`` with
  the ``LearnedEnvironment``), the implementation before the kernel, timed
  once per size;

and the largest relative difference of their V. Target of the learner
issue: ≤ 0.1 s per proposal, 30× cheaper than before.

Then the same with the impedance learned too (``[learning] impedance =
["G_D", "C_D"]``, 4 coordinates, 77 candidates in the learner's pattern, each with its
own impedance), with a model of 15 trials:

* one batch: ``predicted_costs_of`` (one compiled call, an impedance per trial);
* one call per impedance: ``predicted_costs`` for each candidate on its own,
  as the learner did before a batch could hold several impedances.

Run: ``python bench/bench_predictions.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner, predicted_costs_of
from ilc_pin.learning.patterns import directions
from ilc_pin.learning.prediction import _numpy_batch, predicted_costs, prediction_period
from ilc_pin.learning.surrogate import LearnedEnvironment
from ilc_pin.sim.ideal import divergence_bound


def proposal(center: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The learner's two batches around ``center``: 38 coarse candidates, then 8 fine."""
    coarse = np.vstack(
        [np.zeros(2), 0.5 * radius * np.ones(2) / np.sqrt(2)]
        + [fraction * radius * directions(2, 12) for fraction in (1 / 3, 2 / 3, 1.0)]
    )
    fine = coarse[5] + radius / 6 * directions(2, 8)
    return center + coarse, center + fine


def numpy_costs(setup, thetas: np.ndarray, model: LearnedEnvironment) -> np.ndarray:  # noqa: ANN001
    dt = prediction_period(setup.impedance, model)  # the compiled predictions' step
    steps = int(round(setup.task.duration / dt))
    times = dt * np.arange(steps + 1)

    def reference(t: np.ndarray) -> np.ndarray:
        return setup.reference.sample(t, thetas)

    x_t = setup.task.sample(times)
    bound = divergence_bound(reference(times), x_t)
    x, f, kept = _numpy_batch(setup.impedance, model, reference, steps, dt, 1, bound)
    tracking, force = setup.cost.evaluate_batch(times, x, x_t, f)
    return np.where(kept, tracking + force, np.inf)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    setup = build(Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"}))
    runner = TrialRunner(setup, "ideal")
    rng = np.random.default_rng(0)
    center = np.array([0.4, 0.3])
    rollouts = [runner(center + 0.15 * rng.normal(size=2)).rollout for _ in range(30)]
    predict = predicted_costs_of(setup)
    print("paper-s1-ks100, 46 predicted 4 s trials per proposal, medians [s]")
    print(f"{'past trials':>11}{'samples':>9}{'compiled':>10}{'NumPy':>9}{'ratio':>8}  max |ΔV|/V")
    for count in (5, 15, 30):
        model = LearnedEnvironment.from_rollouts(rollouts[:count])
        coarse, fine = proposal(center, 0.2)
        samples = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            fast = np.concatenate([predict(coarse, model), predict(fine, model)])
            samples.append(time.perf_counter() - start)
        compiled = statistics.median(samples)
        start = time.perf_counter()
        slow = np.concatenate([numpy_costs(setup, coarse, model), numpy_costs(setup, fine, model)])
        numpy_seconds = time.perf_counter() - start
        difference = float(np.max(np.abs(fast - slow) / slow))
        print(
            f"{count:>11}{len(model.f):>9}{compiled:10.3f}{numpy_seconds:9.2f}"
            f"{numpy_seconds / compiled:7.0f}×  {difference:.1e}"
        )

    joint_proposal(args.repeats)


def joint_proposal(repeats: int) -> None:
    """One proposal of the joint learner: a batch of impedances against one call each."""
    setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(
            **{"learning.plant": "ideal", "learning.impedance": ["G_D", "C_D"]}
        )
    )
    assert setup.search is not None
    runner = TrialRunner(setup, "ideal")
    rng = np.random.default_rng(1)
    center = setup.learned_start(np.array([0.4, 0.3]))
    model = LearnedEnvironment.from_rollouts(
        [runner(center + 0.1 * rng.normal(size=4)).rollout for _ in range(15)]
    )
    pattern = directions(4, 12)
    zs = np.vstack(
        [center] + [center + f * 0.4 * pattern for f in (1 / 3, 2 / 3, 1.0)]
        + [center + 0.4 * pattern[0] + 0.4 / 6 * directions(4, 8)]
    )  # fmt: skip
    predict = predicted_costs_of(setup)

    def one_call_each() -> np.ndarray:
        values = []
        for z in zs:
            theta, eta = setup.search.split(z)  # type: ignore[union-attr]
            values.append(predicted_costs(
                setup.search.impedance(eta), model,  # type: ignore[union-attr]
                lambda t, theta=theta: setup.reference.sample(t, theta[None, :]),
                setup.task.sample, setup.cost, setup.task.duration, 1,
                prediction_period(setup.search.impedance(eta), model),  # type: ignore[union-attr]
            )[0])  # fmt: skip
        return np.array(values)

    timings = {}
    for label, how in (("one batch", lambda: predict(zs, model)), ("one call each", one_call_each)):
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            values = how()
            samples.append(time.perf_counter() - start)
        timings[label] = (statistics.median(samples), values)
    (batch, fast), (each, slow) = timings["one batch"], timings["one call each"]
    print(f"\nwith the impedance learned too: {len(zs)} candidates, each its own impedance [s]")
    print(f"{'one batch':>13}{'one call each':>15}{'ratio':>8}  max |ΔV|/V")
    difference = float(np.max(np.abs(fast - slow) / slow))
    print(f"{batch:13.3f}{each:15.3f}{each / batch:7.1f}×  {difference:.1e}")


if __name__ == "__main__":
    main()
