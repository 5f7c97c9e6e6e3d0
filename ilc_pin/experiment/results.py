"""Results folders: ``summary.json`` and ``trials/NNN.npz``, written trial by trial, read checked.

Results folder::

    summary.json        config, versions, every trial's V and parts, θ, status, best
    trials/NNN.npz      each trial's Rollout

(the app layer adds figures and ``viewer.html``). The summary is rewritten
atomically after every trial, so a killed run keeps every finished trial.
A folder written in another results format is refused rather than misread.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from ..atomic import write_json
from ..errors import ResultsError
from ..learning.outcome import TrialOutcome, best_index
from ..sim.rollout import Rollout
from ..version import __version__
from .scenario import Scenario

RESULTS_FORMAT = 2
"""Version of the results folder layout, bumped whenever an older reader would misread it."""


def versions() -> dict[str, str]:
    """Versions of ilc-pin and the libraries it stands on."""
    return {
        "ilc_pin": __version__,
        "pinocchio": pin.__version__,
        "casadi": ca.CasadiMeta.version(),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def trial_path(folder: Path, index: int) -> Path:
    """Where trial ``index`` (from 0) of a results folder is saved."""
    return folder / "trials" / f"{index:03d}.npz"


def load_results(folder: str | Path) -> tuple[Scenario, dict, list[Rollout]]:
    """Read a results folder: its scenario, ``summary.json`` and every saved trial.

    Raises:
        ResultsError: The folder holds no run of this version.
    """
    folder = Path(folder)
    summary = read_summary(folder)
    scenario = Scenario.from_dict(summary["config"])
    rollouts = [Rollout.load(p) for p in sorted((folder / "trials").glob("*.npz"))]
    return scenario, summary, rollouts


def read_summary(folder: str | Path) -> dict:
    """``summary.json`` of a results folder, refused unless this version can read the folder.

    Raises:
        ResultsError: No summary, an unreadable one, or one of another results format.
    """
    path = Path(folder) / "summary.json"
    if not path.is_file():
        raise ResultsError(
            f"{folder}: not a results folder (no summary.json); make one with ilc-pin run"
        )
    try:
        summary = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsError(f"{path}: not a readable summary ({e}); rerun into a new folder") from e
    found = summary.get("format") if isinstance(summary, dict) else None
    if found != RESULTS_FORMAT:
        made_by = summary.get("versions", {}).get("ilc_pin", "?") if found is not None else "?"
        raise ResultsError(
            f"{folder} was written in results format {found} (ilc-pin {made_by}); this "
            f"ilc-pin {__version__} reads format {RESULTS_FORMAT} only. Rerun the scenario "
            "into a new folder: its trials cannot be read safely"
        )
    return summary


def write_summary(
    path: Path, scenario: Scenario, outcomes: list[TrialOutcome], finished: bool = False
) -> dict:
    """Write ``summary.json`` for the trials so far; returns it."""
    values = [o.value for o in outcomes]
    trials = []
    for i, o in enumerate(outcomes):
        so_far = best_index(values[: i + 1])
        trials.append(
            {
                "trial": i,
                "theta": [float(v) for v in o.theta],
                "status": o.rollout.status if o.rollout is not None else "failed",
                "reason": o.rollout.reason if o.rollout is not None else "",
                "saturated_samples": int(o.rollout.saturated.sum()) if o.rollout else 0,
                "sensor_faults": int(o.rollout.sensor_fault.sum()) if o.rollout else 0,
                "V": o.value if o.feasible else None,
                "tracking": o.cost.tracking if o.cost else None,
                "force": o.cost.force if o.cost else None,
                "best_V_so_far": values[so_far] if so_far is not None else None,
            }
        )
    best = best_index(values)
    summary = {
        "format": RESULTS_FORMAT,
        "scenario": scenario.name,
        "config": scenario.data,
        "versions": versions(),
        "finished": finished,
        "trials_used": len(outcomes),
        "trials": trials,
        "best": None
        if best is None
        else {"trial": best, "theta": trials[best]["theta"], "V": outcomes[best].value},
    }
    write_json(path, summary)
    return summary
