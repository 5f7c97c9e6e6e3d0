"""A Panda pressing on a wall: adaptive impedance control and reference learning on 7 DoF.

The controller starts from half the true inertial parameters (with a 20 %
spread per link), keeps the elbow near its start posture in the null space,
and the learner finds how far into the wall the reference should go to trade
tracking against contact force.

Usage:
    python examples/panda_wall.py [--trials N] [--out DIR]
"""

import argparse

from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario


def main(trials: int = 8, out: str = "results/example-panda-wall") -> float:
    """Run the scenario; returns the best V."""
    scenario = Scenario.load("panda-wall").with_overrides(**{"learning.trials": trials})
    result = run(scenario, out)
    for row in result.summary["trials"]:
        print(f"trial {row['trial']}: {row['status']}, V = {row['V']}, θ = {row['theta']}")
    return result.summary["best"]["V"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--out", default="results/example-panda-wall")
    args = parser.parse_args()
    main(args.trials, args.out)
