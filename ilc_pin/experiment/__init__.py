"""Experiments: scenario files and their schema, what they build, trials, results folders, runs."""

from .results import load_results, read_summary
from .run import RunResult, run
from .scenario import Scenario, load_scenario, scenario_names
from .setup import Setup, build
from .trials import trial_learner

__all__ = [
    "RunResult",
    "Scenario",
    "Setup",
    "build",
    "load_results",
    "load_scenario",
    "read_summary",
    "run",
    "scenario_names",
    "trial_learner",
]
