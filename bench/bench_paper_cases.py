"""Benchmark: the paper's five simulation cases × 30 trials on the arm plant, wall time.

Runs ``paper-s1-ks10``, ``paper-s1-ks100``, ``paper-s1-ks500``,
``paper-s2-q100-r1`` and ``paper-s2-q1-r100`` with the trust-region learner,
30 trials each on the arm plant, as ``ilc-pin sweep`` would (each run writes
its results folder, figures and ``viewer.html``), on 1 and on 2 worker
processes, and prints the wall times, their ratio and each run's best V
(which must not depend on the worker count), and the best V after the first
10 trials against it. Targets: ≤ 20 s with 2 workers on a 2-core machine,
with predictions; the best after 10 trials within 1 % of the best after 30;
``--no-predict`` runs the learner on its quadratic model alone
(``[learning] predict = false``), which measures the trials themselves.

Run: ``python bench/bench_paper_cases.py [--trials N] [--no-predict] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from ilc_pin.app.reproduce import CASES
from ilc_pin.app.sweep_runs import run_points
from ilc_pin.experiment.scenario import Scenario


def run_cases(
    folder: Path, trials: int, workers: int, predict: bool
) -> tuple[float, dict[str, float]]:
    """Wall time [s] of the five runs on ``workers`` processes, and each run's best V."""
    tasks = []
    for name in CASES:
        overrides = {"learning.trials": trials, "learning.predict": predict}
        data = Scenario.load(name).with_overrides(**overrides).data
        tasks.append(((name,), (data, str(folder / name), True, True)))
    start = time.perf_counter()
    rows = dict(run_points(tasks, workers=workers))
    seconds = time.perf_counter() - start
    failed = [key for key, row in rows.items() if not row["success"]]
    if failed:
        raise SystemExit(f"runs failed: {failed}: {[rows[k]['error'] for k in failed]}")
    return seconds, {key[0]: float(row["V"]) for key, row in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--no-predict", action="store_true", help="learner without predictions")
    parser.add_argument("--out", help="keep the results here (default: a temporary folder)")
    args = parser.parse_args()
    predict = not args.no_predict
    with tempfile.TemporaryDirectory(prefix="ilc-pin-bench-") as tmp:
        root = Path(args.out or tmp)
        serial, best1 = run_cases(root / "workers-1", args.trials, 1, predict)
        parallel, best2 = run_cases(root / "workers-2", args.trials, 2, predict)
        early = {name: best_after(root / "workers-1" / name, 10) for name in CASES}
    print(
        f"five paper cases × {args.trials} trials, arm plant, figures and viewer.html, "
        f"learner {'with' if predict else 'without'} predictions"
    )
    print(f"{'workers':>8}{'wall s':>9}")
    print(f"{1:>8}{serial:9.1f}")
    print(f"{2:>8}{parallel:9.1f}   ratio {serial / parallel:.2f}×   (target: ≤ 20 s)")
    print(f"{'case':<20}{'best V':>12}  same with 2 workers  {'best of 10':>10}  gap (≤ 1 %)")
    for name in CASES:
        gap = early[name] / best1[name] - 1
        print(
            f"{name:<20}{best1[name]:12.5g}  {str(best1[name] == best2[name]):<19}  "
            f"{early[name]:10.5g}  {gap:+.2%}"
        )


def best_after(folder: Path, trials: int) -> float:
    """The best V among the first ``trials`` trials of the run in ``folder``."""
    rows = json.loads((folder / "summary.json").read_text())["trials"][:trials]
    return min(row["V"] for row in rows if row["V"] is not None)


if __name__ == "__main__":
    main()
