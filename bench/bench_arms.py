"""Benchmark: a new arm from a cold cache to a learned reference, on public URDFs of real arms.

For every arm in ``tests/data/arms`` that loads (or those named), each with
its own empty cache, prints

* what the first use costs: loading the URDF, the regressors and the
  controller tick (``build`` + ``controller()``), and compiling the closed
  loop;
* one 4 s trial of its generic scenario (``ilc_pin.experiment.generic``)
  at 1 kHz: the compiled engine once built (median of 3) against the
  NumPy + CasADi reference engine in the same run (``engine="python"``),
  their ratio, and after how many trials the compile has paid for itself;
* the sampled-loop margin ``μ dt`` of the default gains at ``q0`` (< 1:
  no ringing; the check refuses > 2);
* a learning run of 8 trials: the statuses and the fall of the best cost
  ``1 − min V / V₁``.

Run: ``python bench/bench_arms.py [ARM ...] [--trials 8]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from ilc_pin.control.stability import sampled_margin
from ilc_pin.experiment.generic import generic_scenario
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.sim.compiled_step import compiled_loop
from ilc_pin.sim.engines import simulate

ARMS = Path(__file__).resolve().parent.parent / "tests" / "data" / "arms"


def trial_seconds(setup, controller, engine: str) -> float:  # noqa: ANN001
    start = time.perf_counter()
    rollout = simulate(
        setup.true_arm, controller, setup.environment, setup.reference.at(setup.theta0),
        setup.task.duration, setup.q0, task=setup.task, record_lyapunov=False, engine=engine,
    )  # fmt: skip
    assert not rollout.failed, rollout.reason
    return time.perf_counter() - start


def measure(name: str, trials: int) -> dict[str, float | str]:
    os.environ["ILC_PIN_CACHE"] = tempfile.mkdtemp(prefix=f"ilc-pin-{name}-")
    row: dict[str, float | str] = {}
    start = time.perf_counter()
    scenario = Scenario.from_dict(generic_scenario(str(ARMS / f"{name}.urdf"), trials=trials))
    setup = build(scenario)
    controller = setup.controller()
    row["build s"] = time.perf_counter() - start
    start = time.perf_counter()
    compiled_loop(controller, setup.true_arm, setup.environment, 1)
    row["compile s"] = time.perf_counter() - start
    row["n"] = setup.true_arm.nv
    compiled = [trial_seconds(setup, setup.controller(), "compiled") for _ in range(3)]
    python = trial_seconds(setup, setup.controller(), "python")
    row["trial ms"] = 1e3 * statistics.median(compiled)
    row["python ms"] = 1e3 * python
    row["ratio"] = python / statistics.median(compiled)
    row["pays off"] = row["compile s"] / (python - statistics.median(compiled))
    row["mu dt"] = sampled_margin(controller, setup.true_arm, setup.q0).mu_dt
    start = time.perf_counter()
    result = run(scenario, tempfile.mkdtemp() + "/run", workers=1)
    row["learn s"] = time.perf_counter() - start
    statuses = [t["status"] for t in result.summary["trials"]]
    V = [t["V"] for t in result.summary["trials"] if t["V"] is not None]
    row["ok"] = f"{statuses.count('ok')}/{len(statuses)}"
    row["V fall"] = 1 - min(V) / V[0]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    manifest = tomllib.loads((ARMS / "arms.toml").read_text())
    loadable = [name for name, entry in manifest.items() if "refused" not in entry]
    parser.add_argument("arms", nargs="*", default=loadable, help="arms of tests/data/arms")
    parser.add_argument("--trials", type=int, default=8)
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # estimated efforts: said by the loader, known here
    columns = ["n", "build s", "compile s", "trial ms", "python ms", "ratio", "pays off", "mu dt"]
    columns += ["learn s", "ok", "V fall"]
    print(f"{'arm':<16}" + "".join(f"{c:>11}" for c in columns))
    rows = {}
    for name in args.arms:
        rows[name] = row = measure(name, args.trials)
        cells = [
            f"{row[c]:>11.3g}" if isinstance(row[c], float) else f"{row[c]:>11}" for c in columns
        ]
        print(f"{name:<16}" + "".join(cells), flush=True)
    for c in ("build s", "compile s", "trial ms", "ratio", "pays off", "mu dt", "V fall"):
        values = [float(r[c]) for r in rows.values()]
        low, high = min(values), max(values)
        print(f"median {c:<10} {statistics.median(values):.3g}  (range {low:.3g}–{high:.3g})")


if __name__ == "__main__":
    main()
