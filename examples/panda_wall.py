"""A Panda pressing on a wall: adaptive impedance control and reference learning on 7 DoF.

The controller starts from half the true inertial parameters (with a 20 %
spread per link), keeps the elbow near its start posture in the null space,
and the learner finds how far into the wall the reference should go to trade
tracking against contact force. Each run writes a new folder,
results/example-panda-wall, then -2, ... (--out DIR names one).

Usage:
    python examples/panda_wall.py [--trials N] [--out DIR]
"""

import argparse
from pathlib import Path

from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario


def new_folder(name: str) -> Path:
    """``results/<name>``, or ``results/<name>-2``, ...: the first that does not exist yet."""
    folder, k = Path("results") / name, 2
    while folder.exists():
        folder, k = Path("results") / f"{name}-{k}", k + 1
    return folder


def main(trials: int = 8, out: str | None = None) -> float:
    """Run the scenario into ``out`` (default: a new folder); returns the best V."""
    folder = Path(out) if out else new_folder("example-panda-wall")
    if folder.exists() and any(folder.iterdir()):
        raise SystemExit(f"{folder} already holds a run: leave out --out for a new folder")
    scenario = Scenario.load("panda-wall").with_overrides(**{"learning.trials": trials})
    result = run(scenario, folder)
    for row in result.summary["trials"]:
        print(f"trial {row['trial']}: {row['status']}, V = {row['V']}, θ = {row['theta']}")
    print(f"wrote {folder}/: summary.json, trials/")
    return result.summary["best"]["V"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--out", help="the results folder (default: a new one under results/)")
    args = parser.parse_args()
    main(args.trials, args.out)
