"""Benchmark: does learning lower V on any arm? The generic scenario and panda-wall, per arm.

For every arm in ``tests/data/arms`` that loads (or the URDF files and
vendored names given), runs

* ``generic``: ``ilc-pin run --urdf ARM`` (the scenario of
  :mod:`ilc_pin.experiment.generic`), 8 trials; target: the best V at least
  20 % below trial 1's;
* ``panda-wall``: ``ilc-pin run panda-wall --urdf ARM``, 8 trials; target:
  at least 10 % below;

both with at most one failed or degraded trial after the first, and prints
per arm and scenario the first V, the best V, the drop ``1 − best / first``,
the failed/degraded trials after the first, the largest share of a trial's
ticks its torque spent clipped at the effort limits (a trial past
:data:`~ilc_pin.sim.checks.SATURATED_SHARE` is degraded), and whether both
targets hold.
A run refused before its first trial is shown with its one-line reason.
Each arm compiles its own code once (about 10 s with gcc; the cache keeps
it for the next run).

Run: ``python bench/bench_any_arm.py [ARM ...] [--trials 8] [--only generic|panda-wall]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from ilc_pin.app.options import scenario_from_args
from ilc_pin.errors import IlcPinError
from ilc_pin.experiment.run import run

ARMS = Path(__file__).resolve().parent.parent / "tests" / "data" / "arms"
TARGETS = {"generic": 0.20, "panda-wall": 0.10}
"""The drop of the best V below trial 1's each scenario must reach."""
ALLOWED_BAD = 1
"""Failed or degraded trials allowed after the first."""


def urdf_of(arm: str) -> str:
    """A vendored arm's URDF, or the path given."""
    return arm if arm.endswith(".urdf") else str(ARMS / f"{arm}.urdf")


def measure(arm: str, scenario: str, trials: int) -> dict:
    """First V, best V, drop and bad trials after the first of one run (or why it was refused)."""
    args = SimpleNamespace(
        urdf=urdf_of(arm), robot=None, config=None,
        scenario=None if scenario == "generic" else scenario,
        ee_frame=None, task=None, q0=None, lock=None, package_dir=None,
        trials=trials, learner=None, plant=None, set=None, realtime=False,
    )  # fmt: skip
    start = time.perf_counter()
    try:
        result = run(scenario_from_args(args), tempfile.mkdtemp() + "/run", workers=1)
    except IlcPinError as error:
        return {"error": str(error).splitlines()[0], "seconds": time.perf_counter() - start}
    rows = result.summary["trials"]
    V = [row["V"] for row in rows]
    first = V[0]
    best = min((v for v in V if v is not None), default=None)
    bad = sum(row["status"] != "ok" for row in rows[1:])
    clipped = max(r.saturated.mean() for r in result.rollouts if r is not None and len(r.t))
    drop = None if first is None or best is None else 1.0 - best / first
    ok = drop is not None and drop >= TARGETS[scenario] and bad <= ALLOWED_BAD
    return {
        "first": first, "best": best, "drop": drop, "bad": bad, "trials": len(rows), "ok": ok,
        "clipped": float(clipped),
        "seconds": time.perf_counter() - start,
    }  # fmt: skip


def cell(value: float | None, form: str) -> str:
    width = int(form.split(".")[0])  # "9.3f": 9 characters
    return "—".rjust(width) if value is None else format(value, form)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    manifest = tomllib.loads((ARMS / "arms.toml").read_text())
    loadable = [name for name, entry in manifest.items() if "refused" not in entry]
    parser.add_argument("arms", nargs="*", default=loadable, help="vendored names or URDF files")
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--only", choices=sorted(TARGETS), help="one scenario only")
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # estimated efforts and the like: said by the loader
    scenarios = [args.only] if args.only else list(TARGETS)
    print(f"{'arm':<22}{'scenario':<12}{'first V':>9}{'best V':>9}{'drop':>8}{'bad':>5}  "
          f"{'clipped':>8}  {'target':<8}{'s':>5}")  # fmt: skip
    missed = []
    for arm in args.arms:
        for scenario in scenarios:
            row = measure(arm, scenario, args.trials)
            name = Path(arm).stem
            if "error" in row:
                missed.append((name, scenario))
                print(f"{name:<22}{scenario:<12}refused: {row['error']}", flush=True)
                continue
            verdict = "met" if row["ok"] else "MISSED"
            if not row["ok"]:
                missed.append((name, scenario))
            print(
                f"{name:<22}{scenario:<12}{cell(row['first'], '9.3f')}{cell(row['best'], '9.3f')}"
                f"{cell(row['drop'], '8.1%')}{row['bad']:>5}{row['clipped']:>8.1%}  {verdict:<8}"
                f"{row['seconds']:>5.0f}",
                flush=True,
            )
    print(f"targets: drop ≥ {TARGETS} with ≤ {ALLOWED_BAD} failed/degraded after trial 1; "
          f"missed: {missed or 'none'}")  # fmt: skip


if __name__ == "__main__":
    main()
