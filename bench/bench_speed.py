"""Benchmark: what a run's outputs, a MuJoCo run and the start-up cost, side by side in one run.

Three ratios and a time, each the median of ``--repeats`` rounds (9) whose
commands run one after another (so a busy machine slows them alike); the
outputs' ratio also per round, least to most, for how much the machine moved:

* **outputs**: ``ilc-pin run paper-s1-ks100 --trials 20 --workers 1`` as a
  user types it (the figures and ``viewer.html``), with ``--no-viewer-html``,
  and with ``--no-plots --no-viewer-html``; the ratio of each to the last.
  Target: the default ≤ 1.3× the run without outputs.
* **MuJoCo**: ``ilc-pin run panda-wall --trials 8`` with
  ``--set plant.engine=mujoco`` against ``plant.engine=compiled`` (the
  Pinocchio plant), whole commands with warm caches (one of each first,
  not counted), without outputs. Target: ≤ 1.25×.
* **start-up**: ``ilc-pin --help`` and ``ilc-pin --version`` [s]. Target: ≤ 0.3 s.

Then, once, in a fresh process, **where the outputs' time goes**: the imports
of the figures and of the viewer, each figure, the page, of that run; and the
README's speed rows, from these numbers.

Run: ``python bench/bench_speed.py [--repeats N] [--profile-only]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from timing import ilc_pin_command, wall_seconds

TRIALS = 20
OUTPUTS = {
    "figures and viewer.html (default)": [],
    "figures only": ["--no-viewer-html"],
    "no outputs": ["--no-plots", "--no-viewer-html"],
}
ENGINES = ("mujoco", "compiled")
PROFILE = """
import sys, time
start = time.perf_counter()
from ilc_pin.experiment.results import load_results
from ilc_pin.experiment.run import RunResult
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": %d})
from ilc_pin.experiment.run import run
result = run(scenario, sys.argv[1], resume=True, workers=1)
marks = [("the run read back (not an output)", time.perf_counter() - start)]
def mark(label, t0):
    marks.append((label, time.perf_counter() - t0))
t0 = time.perf_counter(); import ilc_pin.app.figures; mark("import the figures (matplotlib)", t0)
t0 = time.perf_counter(); import ilc_pin.app.viewer; mark("import the viewer (meshcat, coal)", t0)
from ilc_pin.app.figures import FIGURES, write_figures
for name in FIGURES:
    t0 = time.perf_counter()
    write_figures(result.folder, result.setup, result.history, only=[name])
    mark(name, t0)
t0 = time.perf_counter()
ilc_pin.app.viewer.write_html(result.setup, result.rollouts, result.folder / "viewer.html")
mark("viewer.html", t0)
for name in ("learning.png", "force.png"):
    t0 = time.perf_counter()
    write_figures(result.folder, result.setup, result.history, only=[name])
    mark(name + ", again (warm)", t0)
for label, seconds in marks:
    print(f"{label}\\t{seconds:.3f}")
"""


def run_seconds(tmp: Path, scenario: str, trials: int, extra: list[str]) -> float:
    folder = tmp / "run"
    shutil.rmtree(folder, ignore_errors=True)
    args = [*ilc_pin_command(), "run", scenario, "--trials", str(trials), "--workers", "1"]
    return wall_seconds([*args, "--out", str(folder), *extra])


def profile(tmp: Path) -> list[tuple[str, float]]:
    """Seconds of each part of the outputs, in a fresh process, of a finished run."""
    folder = tmp / "profiled"
    shutil.rmtree(folder, ignore_errors=True)
    no_outputs = ["--no-plots", "--no-viewer-html", "--out", str(folder)]
    args = [*ilc_pin_command(), "run", "paper-s1-ks100", "--trials", str(TRIALS), "--workers", "1"]
    subprocess.run([*args, *no_outputs], check=True, capture_output=True)
    out = subprocess.run(
        [sys.executable, "-c", PROFILE % TRIALS, str(folder)],
        check=True, capture_output=True, text=True,
    ).stdout  # fmt: skip
    return [(label, float(s)) for label, s in (line.split("\t") for line in out.splitlines())]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--profile-only", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="ilc-pin-bench-") as name:
        tmp = Path(name)
        parts = profile(tmp)
        print("where a run's outputs go, one fresh process (paper-s1-ks100, 20 trials) [s]:")
        for label, seconds in parts:
            print(f"  {label:<40} {seconds:6.3f}")
        if args.profile_only:
            return
        outputs: dict[str, list[float]] = {k: [] for k in OUTPUTS}
        mujoco: dict[str, list[float]] = {k: [] for k in ENGINES}
        startup: dict[str, list[float]] = {"--help": [], "--version": []}
        for engine in ENGINES:  # warm caches: the loops compiled, the arm built
            run_seconds(tmp, "panda-wall", 1, ["--no-plots", "--no-viewer-html",
                                               "--set", f"plant.engine={engine}"])  # fmt: skip
        for _ in range(args.repeats):
            for label, extra in OUTPUTS.items():
                outputs[label].append(run_seconds(tmp, "paper-s1-ks100", TRIALS, extra))
            for engine in ENGINES:
                extra = ["--no-plots", "--no-viewer-html", "--set", f"plant.engine={engine}"]
                mujoco[engine].append(run_seconds(tmp, "panda-wall", 8, extra))
            for flag in startup:
                startup[flag].append(wall_seconds([*ilc_pin_command(), flag]))
    median = {k: statistics.median(v) for k, v in {**outputs, **mujoco}.items()}
    base = median["no outputs"]
    print(f"\nmedians of {args.repeats} rounds, each command after the other:")
    print(f"ilc-pin run paper-s1-ks100 --trials {TRIALS} --workers 1")
    for label in OUTPUTS:
        rounds = [a / b for a, b in zip(outputs[label], outputs["no outputs"], strict=True)]
        print(
            f"  {label:<36} {median[label]:6.2f} s  {median[label] / base:5.2f}×  (target ≤ 1.3×; "
            f"rounds {min(rounds):.2f}–{max(rounds):.2f}×)"
        )
    ratio = median["mujoco"] / median["compiled"]
    print("ilc-pin run panda-wall --trials 8 --workers 1 --no-plots --no-viewer-html")
    print(f"  plant.engine=mujoco                  {median['mujoco']:6.2f} s  {ratio:5.2f}×  "
          "(target ≤ 1.25×)")  # fmt: skip
    print(f"  plant.engine=compiled                {median['compiled']:6.2f} s  1.00×")
    for flag, times in startup.items():
        print(f"ilc-pin {flag:<29} {statistics.median(times):6.3f} s  (target ≤ 0.3 s)")
    default = median["figures and viewer.html (default)"]
    print(f"\nREADME rows (| what | 2-link | ur5 | Panda |), load average {load()}:")
    print(f"| `ilc-pin run`, {TRIALS} trials: all outputs / none (`bench/bench_speed.py`) | "
          f"{default:.1f} s / {base:.1f} s = {default / base:.2f}× | – | – |")  # fmt: skip
    print(f"| `ilc-pin run`, 8 trials: MuJoCo / Pinocchio plant (`bench/bench_speed.py`) | – | – | "
          f"{median['mujoco']:.1f} s / {median['compiled']:.1f} s = {ratio:.2f}× |")  # fmt: skip
    help_s, version_s = (statistics.median(startup[k]) for k in ("--help", "--version"))
    print(f"| `ilc-pin --help` / `--version` (`bench/bench_speed.py`) | "
          f"{help_s:.2f} s / {version_s:.2f} s | – | – |")  # fmt: skip


def load() -> str:
    """The machine's load average over the last 15 minutes (others' work slows every command)."""
    return f"{os.getloadavg()[2]:.1f}" if hasattr(os, "getloadavg") else "?"


if __name__ == "__main__":
    main()
