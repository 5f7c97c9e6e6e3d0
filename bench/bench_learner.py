"""Trial efficiency of the learners against a dense grid search, on the ideal plant.

For each of the paper's five simulation cases: the best V of a grid over θ
(spacing 0.025 on [−1, 1]², the same plant and sampling the learners see),
then the best V each learner reaches within 10 trials from θ₀ = [5, 3] and
from θ₀ = [0, 0], as a gap to the grid best, and the trial at which it first
came within 1 %. The target of issue 4 is a gap ≤ 1 % for every row of the
trust-region learner. ``tr-quadratic`` is the same learner with
``[learning] predict = false`` (a quadratic model of V instead of predicted
trials), the baseline of the predicted steps.
"""

from __future__ import annotations

import time

import numpy as np

from ilc_pin.app.reproduce import CASES
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner, make_learner
from ilc_pin.learning import learn
from ilc_pin.learning.prediction import predicted_costs

TRIALS = 10
LEARNERS = {
    "paper": {"learning.learner": "paper"},
    "trust-region": {"learning.learner": "trust-region"},
    "tr-quadratic": {"learning.learner": "trust-region", "learning.predict": False},
}


def grid_best(name: str, spacing: float = 0.025, chunk: int = 600) -> tuple[float, np.ndarray]:
    """Lowest V over the grid, and its θ, on the ideal plant at the trials' sampling (1 ms)."""
    setup = build(Scenario.load(name).with_overrides(**{"learning.plant": "ideal"}))
    axis = np.arange(-1.0, 1.0 + 1e-9, spacing)
    thetas = np.array(np.meshgrid(axis, axis, indexing="ij")).reshape(2, -1).T
    values = []
    for start in range(0, len(thetas), chunk):
        batch = thetas[start : start + chunk]
        values.append(
            predicted_costs(
                setup.impedance,
                setup.environment,
                lambda times, b=batch: setup.reference.sample(times, b),
                setup.task.sample,
                setup.cost,
                setup.task.duration,
                len(batch),
                dt=1e-3,
            )
        )
    V = np.concatenate(values)
    k = int(np.argmin(V))
    return float(V[k]), thetas[k]


def learner_run(name: str, learner: str, theta0: list[float]) -> np.ndarray:
    """Best V so far after each trial."""
    scenario = Scenario.load(name).with_overrides(
        **{"learning.plant": "ideal", "reference.theta0": theta0, **LEARNERS[learner]}
    )
    setup = build(scenario)
    history = learn(make_learner(setup), TrialRunner(setup, "ideal"), TRIALS)
    return history.best_so_far


def main() -> None:
    print(
        f"{'case':<18} {'grid best V':>12} {'at θ':>16}  {'learner':<12} "
        f"{'from [5, 3]':<20} from [0, 0]"
    )
    for name in CASES:
        start = time.perf_counter()
        best, theta = grid_best(name)
        grid_seconds = time.perf_counter() - start
        for row, learner in enumerate(LEARNERS):
            cells = []
            for theta0 in ([5.0, 3.0], [0.0, 0.0]):
                so_far = learner_run(name, learner, theta0)
                gap = so_far[-1] / best - 1
                hits = np.flatnonzero(so_far <= 1.01 * best)
                hit = f"trial {hits[0] + 1}" if hits.size else "never"
                cells.append(f"{gap:+7.2%} ({hit:>8})")
            label = f"{name:<18} {best:>12.5f} {np.array2string(theta, precision=3):>16}"
            print(f"{label if row == 0 else ' ' * 48}  {learner:<12} " + "  ".join(cells))
        print(f"{'':<18} (grid of {81 * 81} θ in {grid_seconds:.0f} s)")


if __name__ == "__main__":
    main()
