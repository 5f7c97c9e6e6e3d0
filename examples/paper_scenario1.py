"""The paper's Scenario 1 (K_s = 100) from Python: load, learn, write the figures.

Each run writes a new folder: results/example-s1, then results/example-s1-2, ...
(--out DIR names one; a folder that already holds a run is refused, and
--overwrite replaces it).

Usage:
    python examples/paper_scenario1.py [--trials N] [--plant arm|ideal] [--out DIR] [--overwrite]
"""

import argparse
import shutil
from pathlib import Path

from ilc_pin.app.outputs import write_outputs
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario


def new_folder(name: str) -> Path:
    """``results/<name>``, or ``results/<name>-2``, ...: the first that does not exist yet."""
    folder, k = Path("results") / name, 2
    while folder.exists():
        folder, k = Path("results") / f"{name}-{k}", k + 1
    return folder


def replace(folder: Path) -> None:
    """Remove ``folder`` if it holds an ilc-pin run (its summary.json), to write it anew."""
    if folder.exists() and not (folder / "summary.json").is_file():
        raise SystemExit(f"{folder} is not a results folder of ilc-pin; not overwriting it")
    shutil.rmtree(folder, ignore_errors=True)


def main(
    trials: int = 20,
    plant: str = "arm",
    out: str | None = None,
    overwrite: bool = False,
    figures: bool = True,
) -> float:
    """Run the scenario into ``out`` (default: a new folder); returns the best V."""
    folder = Path(out) if out else new_folder("example-s1")
    if overwrite:
        replace(folder)
    elif folder.exists() and any(folder.iterdir()):
        raise SystemExit(f"{folder} already holds a run: pass --overwrite to replace it")
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.trials": trials, "learning.plant": plant}
    )
    result = run(scenario, folder)
    written = write_outputs(result, viewer=False) if figures else []
    best = result.summary["best"]
    print(f"best V = {best['V']:.4f} at θ = {best['theta']} (trial {best['trial']})")
    names = ["summary.json", "trials/", *(p.name for p in written)]
    print(f"wrote {folder}/: {', '.join(names)}")
    return best["V"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--plant", default="arm", choices=["arm", "ideal"])
    parser.add_argument("--out", help="the results folder (default: a new one under results/)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it holds a run")
    args = parser.parse_args()
    main(args.trials, args.plant, args.out, args.overwrite)
