"""Trials to 1 % of the grid best: peer optimisers against our learners, on the ideal plant.

For each of the paper's five simulation cases and each start θ₀ = [5, 3] and
θ₀ = [0, 0] (the ten case/start pairs of ``bench/bench_learner.py``), every
optimiser below starts from θ₀ and is counted in ideal-plant trials
(``TrialRunner(setup, "ideal")``): every evaluation of its objective is one
trial, finite-difference probes and initial designs included. It is stopped
as soon as its best V so far is ≤ 1.01 × the grid best of
``bench_learner.grid_best`` (spacing 0.025 on [−1, 1]²), or when the budget
(``--trials``, 60) is spent; the objective wrapper counts the trials and
raises a private exception to stop it. A row's cell is the trial at which
the optimiser first came within 1 %, or ``never`` with its gap to the grid
best after its last trial (and ``stop n`` if it stopped by itself after n
trials, before the budget).

Optimisers:

* ``nelder-mead``: ``scipy.optimize.minimize(method="Nelder-Mead")``, initial
  simplex θ₀, θ₀ + 0.5 e₁, θ₀ + 0.5 e₂ (scipy's default, 5 % of each
  coordinate, is 0.00025 wide at θ₀ = [0, 0]);
* ``bfgs``: ``minimize(method="BFGS")`` with scipy's 2-point finite
  differences (default step); each difference probe is a trial;
* ``cma-es``: ``cma.CMAEvolutionStrategy``, σ₀ = 0.5, default population
  (6 in 2-D), seed 1 (its first population is sampled around θ₀; θ₀ itself is
  not a trial);
* ``bayes-opt``: ``bayes_opt.BayesianOptimization`` maximising −V on
  [−2, 6]², θ₀ probed first, then its default 5 random initial points and
  its default acquisition, random_state 1;
* ``dfo-ls``: DFO-LS (``dfols.solve``), a derivative-free Gauss–Newton
  trust-region solver given the trial's residual vector ρ (``V = |ρ|²``),
  ``rhobeg = 0.5``. **DFO-LS is GPL-3.0**: it is a comparator only, imported
  only here (the optional ``peers`` group, in no other group), never by
  ``ilc_pin``;
* ``trust-region`` and ``paper``: our learners,
  ``learn(make_learner(setup), runner, budget)`` with the wrapped runner.

A failed (infeasible) trial counts as a trial; the peers are given 10 × the
worst finite V seen so far in that run (1e6 if there is none yet), and
DFO-LS a constant residual vector of that squared norm. Our learners are
told the failed outcome itself, as in a real run.

The median of the trials to 1 % over the ten pairs counts ``never`` as
beyond the budget (so it is ``never`` if more than half never got there).

Needs ``pip install -e .[peers]`` (cma, bayesian-optimization, DFO-LS).
Run: ``python bench/bench_peers.py [--trials 60] [--cases paper-s1-ks10 ...]``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import cma
import dfols
import numpy as np
from bayes_opt import BayesianOptimization
from bench_learner import LEARNERS, grid_best
from scipy.optimize import minimize
from tqdm import tqdm

from ilc_pin.app.reproduce import CASES
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner, free_space_residuals, make_learner
from ilc_pin.learning import TrialOutcome, learn

STARTS = ([5.0, 3.0], [0.0, 0.0])
TOLERANCE = 1.01
SEED = 1
STEP = 0.5
"""The θ scale of the peers' first steps (Nelder–Mead simplex, CMA-ES σ₀, DFO-LS rhobeg)."""
BOUNDS = (-2.0, 6.0)
"""Bayesian optimisation's box, each coordinate (both starts are inside)."""


class _Stop(Exception):
    """Raised by the objective: the target is reached or the budget spent."""


class Trials:
    """Ideal-plant trials, counted, with the best V so far; stops the optimiser when due.

    Args:
        runner: One trial at θ.
        target: The V that counts as reached (1.01 × the grid best).
        budget: The most trials.
    """

    def __init__(self, runner: TrialRunner, target: float, budget: int):
        self.runner, self.target, self.budget = runner, target, budget
        self.values: list[float] = []
        self.hit: int | None = None
        self.size: int | None = None  # of ρ

    def outcome(self, theta: np.ndarray) -> TrialOutcome:
        """One trial (raises :class:`_Stop` once it reached the target or spent the budget)."""
        if self.hit is not None or len(self.values) >= self.budget:
            raise _Stop
        result = self.runner(np.asarray(theta, dtype=float))
        self.values.append(result.value)
        if result.value <= self.target:
            self.hit = len(self.values)
        if self.hit is not None or len(self.values) >= self.budget:
            raise _Stop
        return result

    def penalty(self) -> float:
        """What a peer is told for a failed trial: 10 × the worst finite V so far, or 1e6."""
        finite = [v for v in self.values if np.isfinite(v)]
        return 10.0 * max(finite) if finite else 1e6

    def value(self, theta: np.ndarray) -> float:
        """V of one trial (the penalty if it failed)."""
        result = self.outcome(theta)
        return result.value if result.feasible else self.penalty()

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """ρ of one trial (a constant vector with ``|ρ|²`` the penalty if it failed)."""
        result = self.outcome(theta)
        if result.feasible and result.residual is not None:
            self.size = len(result.residual)
            return result.residual
        if self.size is None:  # no trial told it yet: ρ of the free-space model at rest has it
            setup = self.runner.setup
            self.size = len(free_space_residuals(setup)(setup.neutral_theta()))
        return np.full(self.size, np.sqrt(self.penalty() / self.size))

    @property
    def best(self) -> float:
        """The lowest V so far."""
        return min(self.values, default=float("inf"))


def nelder_mead(trials: Trials, theta0: np.ndarray) -> None:
    simplex = np.vstack([theta0, theta0 + STEP * np.eye(len(theta0))])
    options = {"initial_simplex": simplex, "maxfev": 10 * trials.budget}
    minimize(trials.value, theta0, method="Nelder-Mead", options=options)


def bfgs(trials: Trials, theta0: np.ndarray) -> None:
    minimize(trials.value, theta0, method="BFGS", options={"maxiter": 10 * trials.budget})


def cma_es(trials: Trials, theta0: np.ndarray) -> None:
    options = {"seed": SEED, "verbose": -9, "verb_log": 0, "verb_disp": 0}
    strategy = cma.CMAEvolutionStrategy(theta0, STEP, options)
    while not strategy.stop():
        candidates = strategy.ask()
        strategy.tell(candidates, [trials.value(x) for x in candidates])


def bayes_opt(trials: Trials, theta0: np.ndarray) -> None:
    names = [f"t{i}" for i in range(len(theta0))]
    optimizer = BayesianOptimization(
        f=lambda **p: -trials.value(np.array([p[k] for k in names])),
        pbounds={k: BOUNDS for k in names},
        random_state=SEED,
        verbose=0,
    )
    optimizer.probe(dict(zip(names, theta0, strict=True)), lazy=True)
    optimizer.maximize(n_iter=10 * trials.budget)  # init_points: its default, 5


def dfo_ls(trials: Trials, theta0: np.ndarray) -> None:
    dfols.solve(trials.residual, theta0, rhobeg=STEP, maxfun=10 * trials.budget, do_logging=False)


def ours(learner: str) -> Callable[[Trials, np.ndarray], None]:
    def run(trials: Trials, theta0: np.ndarray) -> None:
        setup = build(trials.runner.setup.scenario.with_overrides(**LEARNERS[learner]))
        learn(make_learner(setup), trials.outcome, trials.budget)

    return run


OPTIMISERS: dict[str, Callable[[Trials, np.ndarray], None]] = {
    "nelder-mead": nelder_mead,
    "bfgs": bfgs,
    "cma-es": cma_es,
    "bayes-opt": bayes_opt,
    "dfo-ls": dfo_ls,
    "trust-region": ours("trust-region"),
    "paper": ours("paper"),
}


@dataclass
class Result:
    """One optimiser on one case/start pair."""

    hit: int | None
    gap: float
    used: int
    stopped: bool  # it stopped by itself before the budget and the target
    seconds: float

    def cell(self) -> str:
        if self.hit is not None:
            return f"{self.hit}"
        stop = f", stop {self.used}" if self.stopped else ""
        return f"never ({self.gap:+.2%}{stop})"


def run_one(name: str, theta0: list[float], optimiser: str, best: float, budget: int) -> Result:
    scenario = Scenario.load(name).with_overrides(
        **{"learning.plant": "ideal", "reference.theta0": theta0}
    )
    trials = Trials(TrialRunner(build(scenario), "ideal"), TOLERANCE * best, budget)
    start = time.perf_counter()
    stopped = True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            OPTIMISERS[optimiser](trials, np.array(theta0, dtype=float))
    except _Stop:
        stopped = False
    seconds = time.perf_counter() - start
    stopped = stopped and trials.hit is None and len(trials.values) < budget
    gap = trials.best / best - 1
    return Result(trials.hit, gap, len(trials.values), stopped, seconds)


def median_cell(results: list[Result]) -> str:
    hits = [r.hit if r.hit is not None else np.inf for r in results]
    median = float(np.median(hits))
    reached = sum(r.hit is not None for r in results)
    text = "never" if not np.isfinite(median) else f"{median:g}"
    return f"{text} ({reached}/{len(results)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=60, help="trial budget per pair")
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES, metavar="CASE")
    args = parser.parse_args()

    wall = time.perf_counter()
    rows: list[tuple[str, list[Result]]] = []
    grids: dict[str, tuple[float, np.ndarray, float]] = {}
    progress = tqdm(total=len(args.cases) * (1 + len(STARTS) * len(OPTIMISERS)), unit="run")
    for name in args.cases:
        progress.set_postfix_str(f"{name} grid")
        start = time.perf_counter()
        best, theta = grid_best(name)
        grids[name] = (best, theta, time.perf_counter() - start)
        progress.update()
        for theta0 in STARTS:
            results = []
            for optimiser in OPTIMISERS:
                progress.set_postfix_str(f"{name} {theta0} {optimiser}")
                results.append(run_one(name, theta0, optimiser, best, args.trials))
                progress.update()
            rows.append((f"{name} {theta0}", results))
    progress.close()

    labels = [label for label, _ in rows] + ["median (reached)"]
    table = [[r.cell() for r in results] for _, results in rows]
    columns = list(zip(*[results for _, results in rows], strict=True))
    table.append([median_cell(list(c)) for c in columns])
    widths = [max(len(o), *(len(row[j]) for row in table)) for j, o in enumerate(OPTIMISERS)]
    first = max(len(s) for s in labels)

    print(
        f"Trials to V ≤ {TOLERANCE} × grid best on the ideal plant, budget {args.trials} "
        "(never: gap to the grid best after the budget)"
    )
    print(
        f"{'case θ₀':<{first}}  "
        + "  ".join(f"{o:>{w}}" for o, w in zip(OPTIMISERS, widths, strict=True))
    )
    for label, cells in zip(labels, table, strict=True):
        print(
            f"{label:<{first}}  "
            + "  ".join(f"{c:>{w}}" for c, w in zip(cells, widths, strict=True))
        )
    print()
    for name, (best, theta, seconds) in grids.items():
        print(f"grid best {name}: V = {best:.5f} at θ = {theta} ({seconds:.0f} s)")
    seconds = [sum(r.seconds for r in c) for c in columns]
    print(
        "wall time per optimiser, all pairs: "
        + ", ".join(f"{o} {s:.0f} s" for o, s in zip(OPTIMISERS, seconds, strict=True))
    )
    print(f"total wall time: {time.perf_counter() - wall:.0f} s")


if __name__ == "__main__":
    main()
