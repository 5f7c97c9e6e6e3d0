"""The paper's Scenario 1 (K_s = 100) from Python: load, learn, look at the result.

Usage:
    python examples/paper_scenario1.py [--trials N] [--plant arm|ideal] [--out DIR]
"""

import argparse

from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario


def main(trials: int = 20, plant: str = "arm", out: str = "results/example-s1") -> float:
    """Run the scenario; returns the best V."""
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.trials": trials, "learning.plant": plant}
    )
    result = run(scenario, out)
    best = result.summary["best"]
    print(f"best V = {best['V']:.4f} at θ = {best['theta']} (trial {best['trial']})")
    print(f"figures and trials in {out}/")
    return best["V"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--plant", default="arm", choices=["arm", "ideal"])
    parser.add_argument("--out", default="results/example-s1")
    args = parser.parse_args()
    main(args.trials, args.plant, args.out)
